"""Bring your own system (docs/your_system.md): a nominal model, a real system, a task and an
MLP policy defined in Python, trained by the C++ learner with the CLI's checkpoints, metrics,
resume and plots.

- Nominal model f_A: ``casadi_model(f)`` for a CasADi ``Function`` (x, u) → x_next; its
  Jacobians are taken by CasADi and the model runs as generated, compiled C code (no Python per
  step). ``python_model(step, linearize, n, m)`` for prototyping (called under the GIL, one
  thread).
- Real system f_R: a callable ``rollout(policy, x0, ref, horizon[, seed]) → (states, inputs)``
  with states of shape (horizon + 1, n) and inputs (horizon, m); ``GymnasiumSystem`` for a
  Gymnasium environment with a state accessor; ``external_process(command, policy)`` for the
  hygipo-rollout protocol (docs/protocol.md); ``model_system(model)`` for a simulated one.
  Inputs are the policy's raw outputs u_t = policy(x_t, ref), before any clamp the system
  applies. Raise ``RolloutFailed`` for a rollout the system could not deliver (counted, not
  learned from); any other exception stops training (the state of the last update is saved).
- ``Task``: horizon, start state, diagonal weights (cost (12) of the paper: running weight on
  x_1 … x_{N−1}, terminal weight on x_N, both against the reference), optional box bounds,
  and the reference samplers (a box, a function of a seed, or a list).
- ``train_system(...)``: runs the trials; returns the summary, the metrics and final θ's.
"""
from __future__ import annotations

import csv
import hashlib
import inspect
import json
import os
import subprocess
import tempfile
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from . import _core
from ._core import InputError, MlpPolicy

__all__ = ["RolloutFailed", "casadi_model", "python_model", "model_system", "external_process",
           "GymnasiumSystem", "Task", "mlp_policy", "train_system"]


class RolloutFailed(Exception):
    """Raised by a real system for a rollout it could not deliver (hardware fault, timeout)."""


# ---------------------------------------------------------------------------------------------
# Nominal models

def _cache_dir() -> str:
    base = os.environ.get("HYGIPO_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "hygipo")
    return os.path.join(base, "models")


def casadi_model(f, *, name: str = "hygipo_model", build_dir: str | None = None,
                 compiler: str = "cc", flags: Sequence[str] = ("-O2",)) -> "_core.GeneratedModel":
    """f_A from a CasADi Function f(x, u) → x_next (x: n×1, u: m×1, x_next: n×1).

    Writes C code for x_next and (x_next, ∂f/∂x, ∂f/∂u) with CasADi's code generator, compiles
    it into a shared library (cached by the code's hash under ``build_dir`` or
    ``$HYGIPO_CACHE``/``~/.cache/hygipo/models``) and loads it into the C++ learner.
    """
    import casadi as cs

    if not isinstance(f, cs.Function):
        raise InputError(f"casadi_model: expected a casadi.Function, got {type(f).__name__}")
    if f.n_in() != 2 or f.n_out() != 1:
        raise InputError(f"casadi_model: {f.name()} has {f.n_in()} inputs and {f.n_out()} outputs; "
                         "expected f(x, u) -> x_next")
    n, m = f.size1_in(0), f.size1_in(1)
    for what, shape in (("input x", f.size_in(0)), ("input u", f.size_in(1)), ("output", f.size_out(0))):
        if shape[1] != 1:
            raise InputError(f"casadi_model: {what} of {f.name()} is {shape[0]}×{shape[1]}; use column vectors")
    if f.size1_out(0) != n:
        raise InputError(f"casadi_model: {f.name()} maps {n} states to {f.size1_out(0)}; x_next needs {n}")
    if not name.isidentifier():
        raise InputError(f"casadi_model: name {name!r} must be a C identifier")
    # An SX function is inlined into SX outputs (one flat straight-line C function each, with
    # the Jacobians' shared subexpressions; for the quadcopter ~2× faster than calling f and its
    # Jacobian function from an MX wrapper); any other function is called from MX.
    sym = cs.SX if f.is_a("SXFunction") else cs.MX
    x, u = sym.sym("x", n), sym.sym("u", m)
    y = f(x, u)
    step = cs.Function(name + "_step", [x, u], [cs.densify(y)])
    lin = cs.Function(name + "_lin", [x, u],
                      [cs.densify(y), cs.densify(cs.jacobian(y, x)), cs.densify(cs.jacobian(y, u))])
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            gen = cs.CodeGenerator(name + ".c", {"with_header": False, "casadi_int": "long long int",
                                                 "casadi_real": "double"})
            gen.add(step)
            gen.add(lin)
            gen.generate()
        finally:
            os.chdir(cwd)
        with open(os.path.join(tmp, name + ".c")) as fh:
            source = fh.read()
    digest = hashlib.sha256((source + " ".join(flags) + compiler).encode()).hexdigest()[:16]
    out_dir = os.path.join(build_dir or _cache_dir(), f"{name}-{digest}")
    library = os.path.join(out_dir, f"lib{name}.so")
    if not os.path.exists(library):
        os.makedirs(out_dir, exist_ok=True)
        c_file = os.path.join(out_dir, name + ".c")
        with open(c_file, "w") as fh:
            fh.write(source)
        tmp_lib = library + f".{os.getpid()}.tmp"
        cmd = [compiler, *flags, "-fPIC", "-shared", c_file, "-o", tmp_lib, "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise InputError(f"casadi_model: compiling the generated code failed ({' '.join(cmd)}):\n"
                             + r.stderr[-2000:])
        os.replace(tmp_lib, library)
    return _core.GeneratedModel(library, name, n, m)


def python_model(step: Callable, linearize: Callable, state_dim: int, input_dim: int):
    """f_A as Python functions: step(x, u) → x_next, linearize(x, u) → (x_next, A, B).

    For prototyping: every call goes through Python, and training runs on one thread.
    """
    return _core.PythonModel(int(state_dim), int(input_dim), step, linearize)


def model_system(model, divergence_bound: float = 1e6):
    """A simulated real system that rolls the policy out on ``model`` (e.g. another
    ``casadi_model`` with the true parameters)."""
    return _core.ModelRealSystem(model, float(divergence_bound))


def external_process(command: Sequence[str], policy: MlpPolicy, timeout_seconds: float = 60.0,
                     **options):
    """A real system behind a process speaking the hygipo-rollout protocol (docs/protocol.md).

    ``options``: the config's ``real.*`` process settings by name (docs/formats.md):
    ``startup_timeout_seconds``, ``working_directory``, ``max_restarts``, ``shutdown_seconds``,
    ``processes``."""
    return _core.ExternalSystem(list(command), float(timeout_seconds), policy, **options)


# ---------------------------------------------------------------------------------------------
# Real systems in Python

def _wants_seed(fn: Callable) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 5 or any(p.kind == p.VAR_POSITIONAL for p in params)


def _python_system(rollout: Callable, n: int, m: int):
    if not callable(rollout):
        raise InputError(f"real system: expected a callable rollout(policy, x0, ref, horizon), got "
                         f"{type(rollout).__name__}")
    with_seed = _wants_seed(rollout)

    def call(policy, x0, ref, horizon, seed):
        args = (policy, np.array(x0), np.array(ref), int(horizon))
        return rollout(*args, int(seed)) if with_seed else rollout(*args)

    return _core.PythonRealSystem(n, m, call, RolloutFailed)


class GymnasiumSystem:
    """A Gymnasium environment as the real system.

    ``get_state(env) → x`` reads the state the learner sees (n entries; e.g. joint angles and
    velocities from ``env.unwrapped.data``). ``reset(env, x0, ref, seed)`` starts an episode
    (default: ``env.reset(seed=seed)``; set the target from ``ref`` there if the environment
    has one). ``to_action(u)`` maps the policy output to the env's action (default: identity;
    the env's own clipping then applies). Each rollout's Gymnasium return is appended to
    ``episodes`` (seed, return, steps) for reporting.
    """

    def __init__(self, env, get_state: Callable, state_dim: int, input_dim: int, *,
                 reset: Callable | None = None, to_action: Callable | None = None):
        self.env, self.get_state = env, get_state
        self.state_dim, self.input_dim = int(state_dim), int(input_dim)
        self.reset = reset or (lambda e, x0, ref, seed: e.reset(seed=seed))
        self.to_action = to_action or (lambda u: u)
        self.episodes: list[dict[str, Any]] = []

    def _state(self) -> np.ndarray:
        x = np.asarray(self.get_state(self.env), dtype=np.float64)
        if x.shape != (self.state_dim,):
            raise InputError(f"GymnasiumSystem: get_state(env) returned shape {x.shape}, expected "
                             f"({self.state_dim},)")
        return x

    def __call__(self, policy, x0, ref, horizon, seed):
        self.reset(self.env, x0, ref, int(seed % (2**32)))
        states, inputs, ret = [self._state()], [], 0.0
        for t in range(horizon):
            u = np.asarray(policy(states[-1], ref), dtype=np.float64)
            _obs, reward, terminated, truncated, _info = self.env.step(self.to_action(u))
            ret += float(reward)
            inputs.append(u)
            states.append(self._state())
            if (terminated or truncated) and t + 1 < horizon:
                raise RolloutFailed(f"the episode ended after {t + 1} of {horizon} steps")
        self.episodes.append({"seed": int(seed), "return": ret, "steps": horizon})
        return np.array(states), np.array(inputs)


def _real_system(real, n: int, m: int):
    if isinstance(real, _core.RealSystem):
        return real
    if isinstance(real, GymnasiumSystem):
        if (real.state_dim, real.input_dim) != (n, m):
            raise InputError(f"GymnasiumSystem has {real.state_dim} states and {real.input_dim} inputs; "
                             f"the nominal model {n} and {m}")
    return _python_system(real, n, m)


# ---------------------------------------------------------------------------------------------
# Task and policy

def _sampler(spec, n: int, what: str, spread=None):
    if spec is None:
        return None
    if isinstance(spec, _core.ReferenceSampler):
        return spec
    if isinstance(spec, tuple) and len(spec) == 2:
        lo, hi = (np.asarray(v, dtype=np.float64) for v in spec)
        if lo.shape != (n,) or hi.shape != (n,):
            raise InputError(f"{what}: a box (lower, upper) needs two arrays of {n} entries")
        return _core.BoxReferenceSampler(lo, hi)
    if callable(spec):
        points = [np.asarray(p, dtype=np.float64) for p in (spread or [])]
        if any(p.shape != (n,) for p in points):
            raise InputError(f"task.reference_spread: every reference needs {n} entries")
        return _core.PythonReferenceSampler(
            n, lambda seed: np.asarray(spec(int(seed)), dtype=np.float64), points)
    raise InputError(f"{what}: expected a (lower, upper) box, a function of a seed, or a sampler")


@dataclass
class Task:
    """The learning task. Weights are diagonals (n entries); bounds are optional (None: none).

    ``training_references``/``test_references``: a box ``(lower, upper)`` of reference states,
    a function ``seed → reference`` (n entries), or a ``_core`` sampler. Test references are
    drawn once per trial from the test sampler (default: the training one).
    """
    horizon: int
    initial_state: Sequence[float]
    running_weight: Sequence[float]
    terminal_weight: Sequence[float]
    training_references: Any
    test_references: Any = None
    state_lower: Sequence[float] | None = None
    state_upper: Sequence[float] | None = None
    input_lower: Sequence[float] | None = None
    input_upper: Sequence[float] | None = None
    reference_spread: Sequence[Sequence[float]] | None = None


def mlp_policy(state_dim: int, input_dim: int, hidden: Sequence[int] = (32, 32),
               reference_inputs: Sequence[int] = ()) -> MlpPolicy:
    """A tanh MLP u = h([x, ref[reference_inputs]]; θ) with the given hidden sizes."""
    layers = [int(state_dim) + len(reference_inputs), *[int(h) for h in hidden], int(input_dim)]
    return MlpPolicy(layers, int(state_dim), int(state_dim), [int(i) for i in reference_inputs])


def _vec(v, n: int, what: str):
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (n,):
        raise InputError(f"task.{what} has shape {a.shape}, expected ({n},)")
    return a


def train_system(nominal, policy: MlpPolicy, real, task: Task, out: str, *,
                 learner: Mapping[str, Any] | None = None, updates: int = 25, batch_size: int = 4,
                 sample_budget: int = 0, test_count: int = 50, max_consecutive_failures: int = 6, seed: int = 0,
                 trials: int = 1, threads: int = 2, state_names: Sequence[str] = (),
                 input_names: Sequence[str] = (), step_seconds: float = 1.0,
                 description: Mapping[str, Any] | None = None, resume: bool = False,
                 quiet: bool = True, plots: bool = False,
                 on_evaluation: Callable[[int, int, float], None] | None = None,
                 export_qp: str | None = None) -> dict[str, Any]:
    """Trains ``policy`` on ``real`` with the nominal model ``nominal`` (see the module doc).

    ``learner``: LearnerSettings as in docs/formats.md, e.g. ``{"trust_region":
    {"initial_radius": 0.05}, "step_regularization": 1.0}``. ``out`` is a new (or empty)
    directory, or an existing run with ``resume=True`` (the problem must be the same; a
    difference is refused naming the keys). Returns ``{"out", "summary", "metrics",
    "final_policies"}``. ``export_qp``: a directory that receives every update QP
    (bench/peer_qp.py solves them with other solvers). ``sample_budget``: real rollouts a trial
    may spend (batches and realized checks; 0: none, ``updates`` updates are run; with a budget
    ``updates`` is the most, docs/formats.md ``experiment.sample_budget``).
    """
    n, m = nominal.state_dim, nominal.input_dim
    if not isinstance(policy, MlpPolicy):
        raise InputError("train_system: policy must be an MlpPolicy (hygipo.mlp_policy(...))")
    train_refs = _sampler(task.training_references, n, "task.training_references",
                          task.reference_spread)
    if train_refs is None:
        raise InputError("task.training_references is required")
    test_refs = _sampler(task.test_references, n, "task.test_references") or train_refs
    result = _core.train_system(
        nominal, policy, _real_system(real, n, m), horizon=int(task.horizon),
        initial_state=_vec(task.initial_state, n, "initial_state"),
        running_weight=_vec(task.running_weight, n, "running_weight"),
        terminal_weight=_vec(task.terminal_weight, n, "terminal_weight"),
        state_lower=_vec(task.state_lower, n, "state_lower"),
        state_upper=_vec(task.state_upper, n, "state_upper"),
        input_lower=_vec(task.input_lower, m, "input_lower"),
        input_upper=_vec(task.input_upper, m, "input_upper"),
        training_references=train_refs, test_references=test_refs,
        learner_json=json.dumps(dict(learner or {})), updates=int(updates),
        batch_size=int(batch_size), sample_budget=int(sample_budget), test_count=int(test_count),
        max_consecutive_failures=int(max_consecutive_failures), seed=int(seed), trials=int(trials),
        threads=int(threads), state_names=list(state_names), input_names=list(input_names),
        step_seconds=float(step_seconds), description_json=json.dumps(dict(description or {})),
        out=str(out), resume=bool(resume), quiet=bool(quiet), on_evaluation=on_evaluation,
        export_qp=str(export_qp or ""))
    summary = json.loads(result["summary_json"])
    if plots:
        from . import _plot_run
        _plot_run(str(out))
    metrics, policies = [], []
    for t in range(summary["trials"]):
        tdir = os.path.join(str(out), f"trial_{t}")
        with open(os.path.join(tdir, "metrics.csv"), newline="") as fh:
            metrics.append(list(csv.DictReader(fh)))
        with open(os.path.join(tdir, "final_policy.json")) as fh:
            policies.append(np.asarray(json.load(fh)["theta"], dtype=np.float64))
    return {"out": str(out), "summary": summary, "metrics": metrics, "final_policies": policies,
            "threads": result["threads"]}
