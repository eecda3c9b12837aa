"""hygipo: sample-efficient policy learning with hybrid gradients (Python interface).

The C++ library does the work; this package exposes it:

- ``Simulator`` — the quadcopter benchmark system (f_R by default: mass ×1.2, inertia ×0.8),
  rollouts of a policy, the test protocol's waypoints and metrics;
- ``train(config, ...)`` — the HyGIPO trainer, the same code path as ``hygipo train``;
- ``load_policy`` / ``save_policy`` — the hygipo-policy JSON format;
- ``train_system`` and ``casadi_model``, ``python_model``, ``GymnasiumSystem``, ``Task``,
  ``mlp_policy`` — your own system (docs/your_system.md, hygipo/system.py);
- Gymnasium environment ``hygipo/QuadWaypoint-v0`` (registered on import) and a natively
  vectorized SB3 ``VecEnv`` (``hygipo.envs``).
"""
from __future__ import annotations

import csv
import json
import os
import tempfile
from typing import Any, Mapping, Sequence

import numpy as np

from ._core import (BatchSimulator, InputError, Simulator, load_policy as _load_policy,
                    quadcopter_problem, run_train)

from .system import (GymnasiumSystem, RolloutFailed, Task, casadi_model, external_process,
                     mlp_policy, model_system, python_model, train_system)

__all__ = ["Simulator", "BatchSimulator", "InputError", "train", "load_policy", "save_policy",
           "GymnasiumSystem", "RolloutFailed", "Task", "casadi_model", "external_process",
           "mlp_policy", "model_system", "python_model", "train_system", "quadcopter_problem"]


def load_policy(path: str) -> np.ndarray:
    """θ (1859 float64 values, PyTorch state_dict order) from a hygipo-policy JSON file."""
    theta, _layers = _load_policy(path)
    return np.asarray(theta)


def save_policy(path: str, theta: np.ndarray, config: str = "") -> None:
    """Writes θ as a hygipo-policy JSON file (network shape from the config; default: spec)."""
    Simulator(1.0, 1.0, config).save_policy(path, np.asarray(theta, dtype=np.float64))


def _read_metrics(path: str) -> list[dict[str, Any]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def train(config: str | Mapping[str, Any] = "", out: str | None = None, *, seed: int | None = None,
          trials: int | None = None, updates: int | None = None, threads: int = 2,
          overrides: Sequence[str] = (), quiet: bool = True, plots: bool = False,
          resume: str | None = None, concurrent_trials: int = 0) -> dict[str, Any]:
    """Runs the HyGIPO experiment exactly as ``hygipo train`` does and returns its results.

    ``config`` is a config file path or a dict with the same keys (``configs/paper_sim.json``).
    ``out`` is the (new) output directory; a temporary one is used when it is None. Returns
    ``{"out": dir, "summary": summary.json, "metrics": [per-trial metrics rows],
    "final_policies": [θ per trial]}``. Bad input raises ``hygipo.InputError`` (a ValueError).
    ``concurrent_trials`` is ``--concurrent-trials`` (0: automatic; changes timings only).
    """
    tmp_config = None
    if resume is None:
        if isinstance(config, Mapping):
            fd, tmp_config = tempfile.mkstemp(suffix=".json", prefix="hygipo_config_")
            with os.fdopen(fd, "w") as f:
                json.dump(config, f)
            config_path = tmp_config
        else:
            config_path = str(config)
        if out is None:
            out = os.path.join(tempfile.mkdtemp(prefix="hygipo_train_"), "run")
    try:
        rc = run_train(config=config_path if resume is None else "", out=out or "",
                       resume=resume or "", seed=-1 if seed is None else int(seed),
                       threads=int(threads), trials=int(trials or 0),
                       updates=-1 if updates is None else int(updates), overrides=list(overrides),
                       quiet=quiet, no_plots=True, concurrent_trials=int(concurrent_trials))
    finally:
        if tmp_config:
            os.remove(tmp_config)
    out_dir = resume or out
    if rc != 0:
        raise RuntimeError(f"hygipo train stopped with code {rc}; state is in {out_dir}")
    if plots:
        _plot_run(out_dir)
    with open(os.path.join(out_dir, "summary.json")) as f:
        summary = json.load(f)
    metrics, policies = [], []
    for t in range(summary["trials"]):
        tdir = os.path.join(out_dir, f"trial_{t}")
        metrics.append(_read_metrics(os.path.join(tdir, "metrics.csv")))
        policies.append(load_policy(os.path.join(tdir, "final_policy.json")))
    return {"out": out_dir, "summary": summary, "metrics": metrics, "final_policies": policies}


def _plot_run(run_dir: str) -> None:
    """The CLI's plots, drawn in this interpreter (python/plot_results.py)."""
    import importlib.util
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "plot_results.py")
    spec = importlib.util.spec_from_file_location("hygipo_plot_results", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.plot_run(run_dir)


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # the core works without gymnasium
        return
    if "hygipo/QuadWaypoint-v0" not in gymnasium.registry:
        gymnasium.register(id="hygipo/QuadWaypoint-v0", entry_point="hygipo.envs:QuadWaypointEnv")


_register()
