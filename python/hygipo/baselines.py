"""Baselines of Table I beside HyGIPO and PPO (issue 12; docs/baselines.md).

    python -m hygipo.baselines classical --out DIR [--trials 5] [--gains 0.5,1,2,...]
    python -m hygipo.baselines nominal-only --out DIR [--updates 100] [--trials 5]

- **classical**: the clipped proportional velocity law v = clip(k (p_ref − p), ±v_max) (v_max =
  the command limit, 2 m/s) through the same onboard velocity controller. k is chosen on f_A
  (nominal mass and inertia) as the gain of the grid with the lowest mean cost J over
  ``--tune-waypoints`` waypoints (``--criterion terminal_distance``: the lowest mean terminal
  distance) of the tuning stream (``Simulator.test_waypoints(tune_seed)``,
  tune_seed 1000 by default: no trial uses it), then flown on f_R to trial s's 50 test
  waypoints, s = seed … seed + trials − 1. No f_R rollout informs k: 0 real samples.
- **nominal-only**: the HyGIPO policy optimized on f_A alone, i.e. ``hygipo train`` with the real
  system set to the nominal model (``--set real.mass_scale=1 --set real.inertia_scale=1``), for
  ``--updates`` updates of 4 nominal rollouts each; each trial's final policy is then flown on
  the true f_R (mass ×1.2, inertia ×0.8) to the trial's 50 test waypoints. 0 real samples.

Both write ``result.json`` (per-trial means over the test waypoints and their mean ± population
std across trials) into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from . import BatchSimulator, Simulator, load_policy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEFAULT_CONFIG = os.path.join(ROOT, "configs", "paper_sim.json")
DEFAULT_GAINS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 10.0)
REAL_SCALES = (1.2, 0.8)  # f_R of the benchmark (spec §2)
NOMINAL_SCALES = (1.0, 1.0)  # f_A


def p_law_rollouts(k: float, waypoints: np.ndarray, mass_scale: float, inertia_scale: float,
                   config: str = DEFAULT_CONFIG) -> dict:
    """Flies v = clip(k (p_ref − p), ±v_max) to each waypoint (all at once, one C++ batch).

    Returns the cost J, the terminal distance per waypoint and the states (n × (N+1) × 18)."""
    wps = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
    n = len(wps)
    sim = BatchSimulator(n, config)
    vmax = Simulator(1.0, 1.0, config).command_limit
    for i, wp in enumerate(wps):
        sim.reset(i, wp, mass_scale, inertia_scale)
    states, cost = [sim.states().copy()], np.zeros(n)
    for _ in range(sim.horizon):
        p = sim.states()[:, :3]
        v = np.clip(k * (wps - p), -vmax, vmax)
        rewards, done = sim.step(v)
        cost -= np.asarray(rewards)
        states.append(sim.states().copy())
        if np.all(done):
            break
    states = np.stack(states, axis=1)
    dist = np.linalg.norm(states[:, -1, :3] - wps, axis=1)
    return {"cost": cost, "terminal_distance": dist, "states": states}


def _across(per_trial: list[float]) -> dict:
    a = np.asarray(per_trial)
    return {"mean": float(a.mean()), "std": float(a.std())}  # population std (spec §6)


def classical(out: str, trials: int = 5, seed: int = 0, gains=DEFAULT_GAINS,
              tune_seed: int = 1000, tune_waypoints: int = 50,
              config: str = DEFAULT_CONFIG, criterion: str = "cost") -> dict:
    if criterion not in ("cost", "terminal_distance"):
        raise ValueError("criterion must be cost or terminal_distance")
    t0 = time.time()
    probe = Simulator(1.0, 1.0, config)
    tune_wps = probe.test_waypoints(tune_seed, tune_waypoints)
    if any(tune_seed == seed + t for t in range(trials)):
        raise ValueError("the tuning waypoint stream must not be a trial's test stream")
    tuning = []
    for k in gains:
        r = p_law_rollouts(k, tune_wps, *NOMINAL_SCALES, config)
        tuning.append({"k": float(k), "cost": float(r["cost"].mean()),
                       "terminal_distance": float(r["terminal_distance"].mean())})
    best = min(tuning, key=lambda t: t[criterion])
    per_trial = []
    for t in range(trials):
        s = seed + t
        r = p_law_rollouts(best["k"], probe.test_waypoints(s, 50), *REAL_SCALES, config)
        per_trial.append({"trial_seed": s, "terminal_distance": float(r["terminal_distance"].mean()),
                          "terminal_distance_std": float(r["terminal_distance"].std()),
                          "cost": float(r["cost"].mean())})
    result = {"method": "classical", "law": "v = clip(k (p_ref - p), +-v_max)",
              "k": best["k"], "tuned_on": "f_A (mass x1, inertia x1)", "criterion": criterion,
              "tuning_waypoints": {"stream_seed": tune_seed, "count": tune_waypoints},
              "tuning": tuning, "real_samples": 0, "per_trial": per_trial,
              "terminal_distance": _across([p["terminal_distance"] for p in per_trial]),
              "cost": _across([p["cost"] for p in per_trial]),
              "wall_seconds": time.time() - t0}
    _write(out, result)
    return result


def nominal_only(out: str, updates: int = 100, trials: int = 5, seed: int = 0,
                 config: str = DEFAULT_CONFIG, threads: int = 2,
                 extra_overrides: tuple[str, ...] = ()) -> dict:
    from . import train
    t0 = time.time()
    run_dir = os.path.join(out, "train")
    overrides = ["real.mass_scale=1", "real.inertia_scale=1", *extra_overrides]
    if os.path.exists(os.path.join(run_dir, "summary.json")):
        with open(os.path.join(run_dir, "summary.json")) as f:
            summary = json.load(f)
    elif os.path.exists(os.path.join(run_dir, "run.json")):  # interrupted: continue it
        summary = train(resume=run_dir, threads=threads)["summary"]
    else:
        if os.path.isdir(run_dir):
            os.rmdir(run_dir)  # an empty leftover only; train refuses a non-empty one
        summary = train(config, run_dir, seed=seed, trials=trials, updates=updates,
                        threads=threads, overrides=overrides)["summary"]
    real = Simulator(*REAL_SCALES, config)
    per_trial = []
    for t in range(summary["trials"]):
        s = summary["seeds"][t] if "seeds" in summary else seed + t
        theta = load_policy(os.path.join(run_dir, f"trial_{t}", "final_policy.json"))
        ev = real.evaluate(theta, real.test_waypoints(s, 50))
        d, c = np.asarray(ev["terminal_distance"]), np.asarray(ev["cost"])
        per_trial.append({"trial_seed": int(s), "terminal_distance": float(d.mean()),
                          "terminal_distance_std": float(d.std()), "cost": float(c.mean())})
    nominal_curve = [{"nominal_rollouts": e["samples"],
                      "terminal_distance_on_f_A": e["terminal_distance"]}
                     for e in summary["evaluations"]]
    result = {"method": "nominal-only", "trained_on": "f_A (real system = nominal model)",
              "overrides": overrides, "updates": updates,
              "nominal_rollouts_per_trial": list(summary["final_samples"]),
              "real_samples": 0, "per_trial": per_trial,
              "terminal_distance": _across([p["terminal_distance"] for p in per_trial]),
              "cost": _across([p["cost"] for p in per_trial]),
              "f_A_test_curve": nominal_curve, "wall_seconds": time.time() - t0}
    _write(out, result)
    return result


def _write(out: str, result: dict) -> None:
    os.makedirs(out, exist_ok=True)
    tmp = os.path.join(out, "result.json.tmp")
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1)
    os.replace(tmp, os.path.join(out, "result.json"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("classical", help="clipped P velocity law, k tuned on f_A, flown on f_R")
    c.add_argument("--out", required=True)
    c.add_argument("--trials", type=int, default=5)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--gains", default=",".join(str(g) for g in DEFAULT_GAINS))
    c.add_argument("--tune-seed", type=int, default=1000)
    c.add_argument("--tune-waypoints", type=int, default=50)
    c.add_argument("--config", default=DEFAULT_CONFIG)
    c.add_argument("--criterion", default="cost", choices=["cost", "terminal_distance"],
                   help="what k minimizes on f_A: the task cost J (default) or the mean "
                        "terminal distance")
    n = sub.add_parser("nominal-only", help="HyGIPO on f_A alone, final policy flown on f_R")
    n.add_argument("--out", required=True)
    n.add_argument("--updates", type=int, default=100)
    n.add_argument("--trials", type=int, default=5)
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--threads", type=int, default=2)
    n.add_argument("--config", default=DEFAULT_CONFIG)
    n.add_argument("--set", action="append", default=[], help="extra config override")
    a = p.parse_args(argv)
    if a.cmd == "classical":
        gains = [float(g) for g in a.gains.split(",")]
        r = classical(a.out, a.trials, a.seed, gains, a.tune_seed, a.tune_waypoints, a.config,
                      a.criterion)
        print(f"[classical] k = {r['k']} (on f_A); f_R terminal distance "
              f"{r['terminal_distance']['mean']:.3f} ± {r['terminal_distance']['std']:.3f} m")
    else:
        r = nominal_only(a.out, a.updates, a.trials, a.seed, a.config, a.threads, tuple(a.set))
        print(f"[nominal-only] {max(r['nominal_rollouts_per_trial'])} nominal rollouts per trial; f_R "
              f"terminal distance {r['terminal_distance']['mean']:.3f} ± "
              f"{r['terminal_distance']['std']:.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
