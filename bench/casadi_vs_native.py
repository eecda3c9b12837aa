"""Per-update cost of the quadcopter benchmark with f_A as CasADi-generated code
(hygipo.quadcopter_casadi through hygipo.casadi_model) against the native templated C++ model
with forward-mode AD (issue 11 item 4).

Runs the same `--updates` updates of a config through hygipo.train_system with each nominal
model (same seed, real system, policy, learner) for each thread count, and reports the median
over updates of the metrics.csv timing columns; also times single f_A calls (step and
linearize) from Python. Usage:

    PYTHONPATH=python python bench/casadi_vs_native.py --config configs/paper_sim.json \
        --updates 5 --threads 1 2 [--f-a-calls build/f_a_calls]

(build/f_a_calls: the compile command is in docs/benchmarks.md.)
"""
from __future__ import annotations

import argparse
import glob
import os
import statistics
import subprocess
import tempfile
import time

import numpy as np

import hygipo
from hygipo import quadcopter_casadi as qc

COLUMNS = ["update_seconds", "linearization_seconds", "lifted_seconds", "qp_build_seconds",
           "qp_solve_seconds", "check_seconds", "rollout_seconds"]


def call_seconds(model, calls: int, seed: int = 0) -> dict:
    """Mean wall time of one step / linearize call at hover-like states (µs, from Python)."""
    rng = np.random.default_rng(seed)
    xs = []
    for _ in range(64):
        x = np.zeros(18)
        x[:3] = rng.uniform(0, 1, 3)
        x[3:12] = np.eye(3).ravel()
        x[12:] = rng.uniform(-0.5, 0.5, 6)
        xs.append(x)
    us = [rng.uniform(-1, 1, 3) for _ in range(64)]
    out = {}
    for what in ("step", "linearize"):
        fn = getattr(model, what)
        t0 = time.perf_counter()
        for k in range(calls):
            fn(xs[k % 64], us[k % 64])
        out[what + "_us"] = 1e6 * (time.perf_counter() - t0) / calls
    return out


def run(model, problem, updates: int, threads: int, out: str) -> dict:
    """One training run; its per-update timing rows (updates ≥ 1), final θ and test distance."""
    task, kwargs = qc.benchmark_training(problem)
    kwargs.update(updates=updates, threads=threads)
    r = hygipo.train_system(model, problem["policy"], problem["real"], task, out, **kwargs)
    rows = [m for m in r["metrics"][0] if int(m["update"]) >= 1]
    return {"rows": rows, "theta": r["final_policies"][0],
            "distance": r["summary"]["evaluations"][-1]["terminal_distance"]["mean"]}


def medians(runs: list) -> dict:
    """Median of each timing column over all updates of all repeats."""
    rows = [m for r in runs for m in r["rows"]]
    return {c: statistics.median(float(m[c]) for m in rows) for c in COLUMNS if c in rows[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/paper_sim.json")
    ap.add_argument("--updates", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs per model and thread count, alternating the models")
    ap.add_argument("--flags", nargs="+", default=["-O2"],
                    help="compiler flags of the generated code (casadi_model flags)")
    ap.add_argument("--calls", type=int, default=20000, help="single-call timing repetitions")
    ap.add_argument("--f-a-calls", default="",
                    help="a build of bench/f_a_calls.cpp: also time single calls in C++")
    a = ap.parse_args()
    problem = hygipo.quadcopter_problem(a.config)
    with tempfile.TemporaryDirectory() as tmp:
        gen = qc.quadcopter_model(problem["params"], build_dir=os.path.join(tmp, "build"),
                                  flags=tuple(a.flags))
        models = {"native": problem["nominal"], "casadi": gen}
        print(f"config {a.config}, {a.updates} updates, generated code flags {' '.join(a.flags)}")
        for name, model in models.items():
            c = call_seconds(model, a.calls)
            print(f"  {name:7s} one call from Python: step {c['step_us']:.2f} µs, "
                  f"linearize {c['linearize_us']:.2f} µs")
        if a.f_a_calls:
            lib = glob.glob(os.path.join(tmp, "build", "quad_fa-*", "libquad_fa.so"))[0]
            r = subprocess.run([a.f_a_calls, lib, "quad_fa", str(a.calls)], check=True,
                               capture_output=True, text=True)
            print("  in C++ (best of 5 × --calls):\n" + "".join("    " + l + "\n" for l in r.stdout.splitlines()[:2]), end="")
        for threads in a.threads:
            # Alternate the models, so that a change of the machine's load hits both alike.
            res = {name: [] for name in models}
            for rep in range(a.repeats):
                for name, model in models.items():
                    res[name].append(run(model, problem, a.updates, threads,
                                         os.path.join(tmp, f"{name}_{threads}_{rep}")))
            n, c = res["native"][0], res["casadi"][0]
            print(f"threads {threads}: final θ max |native − CasADi| = "
                  f"{np.abs(n['theta'] - c['theta']).max():.3e}; test distance "
                  f"{n['distance']:.6f} / {c['distance']:.6f} m")
            n, c = medians(res["native"]), medians(res["casadi"])
            print(f"  {'median over ' + str(a.repeats * a.updates) + ' updates (s)':26s} "
                  f"{'native':>9s} {'casadi':>9s} {'ratio':>7s}")
            for col in COLUMNS:
                if col in n:
                    ratio = c[col] / n[col] if n[col] > 0 else float("nan")
                    print(f"  {col:26s} {n[col]:9.4f} {c[col]:9.4f} {ratio:7.2f}")

if __name__ == "__main__":
    main()
