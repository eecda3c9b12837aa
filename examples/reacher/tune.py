"""Tuning runs for docs/reacher_hygipo.md (tuning seeds only: 100, 101).

    python examples/reacher/tune.py --tag NAME --seed 100 --real gym|model [options]

Trains with examples/reacher/reacher.py's train() and appends one JSON line to
examples/reacher/tuning/results.jsonl: the settings, the test terminal distance [m] at
0/20/40/100/200 episodes (the learner's test set, 20 episodes per evaluation), the final
policy's Gymnasium return and final distance on 50 fixed Reacher-v5 episodes (seeds 10000…)
and, for --real model, the same on the model from the task's start.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import hygipo  # noqa: E402
import reacher  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tag", required=True)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--real", choices=["gym", "model"], default="gym")
    ap.add_argument("--updates", type=int, default=50)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--hidden", default="32,32")
    ap.add_argument("--gear", type=float, default=180.0)
    ap.add_argument("--armature", type=float, default=1.0)
    ap.add_argument("--damping", type=float, default=0.0)
    ap.add_argument("--tip-scale", type=float, default=1.0)
    ap.add_argument("--rate-scale", type=float, default=1.0)
    ap.add_argument("--action-scale", type=float, default=1.0)
    ap.add_argument("--w-tip", type=float, default=10.0)
    ap.add_argument("--w-act", type=float, default=1.0)
    ap.add_argument("--w-term", type=float, default=10.0)
    ap.add_argument("--learner", default='{"start_correction": false, "output_regularization": 0.1, "step_regularization": 0.1}')
    ap.add_argument("--test-count", type=int, default=20)
    ap.add_argument("--out-root", default="/tmp/rtune_runs")
    a = ap.parse_args()
    sc = reacher.Scales(tip=a.tip_scale, rate=a.rate_scale, action=a.action_scale)
    hidden = tuple(int(v) for v in a.hidden.split(","))
    learner = json.loads(a.learner)
    real = None
    if a.real == "model":  # the perfect model: f_R = f_A
        real = hygipo.model_system(reacher.nominal_model(a.gear, a.armature, a.damping, scales=sc))
    out = os.path.join(a.out_root, f"{a.tag}_s{a.seed}")
    if os.path.exists(out):
        import shutil
        shutil.rmtree(out)
    t0 = time.time()
    r = reacher.train(out, updates=a.updates, batch_size=a.batch, seed=a.seed, test_count=a.test_count,
                      gear=a.gear, armature=a.armature, damping=a.damping, learner=learner, quiet=True,
                      scales=sc, weights={"running_tip_weight": a.w_tip, "running_action_weight": a.w_act,
                                          "terminal_tip_weight": a.w_term}, hidden=hidden, real=real)
    wall = time.time() - t0
    ev = r["summary"]["evaluations"]
    curve = {str(e["samples"]): e["terminal_distance"]["mean"] / sc.tip for e in ev
             if e["samples"] in (0, 20, 40, 100, 200)}
    full_curve = [[e["samples"], e["terminal_distance"]["mean"] / sc.tip, e["test_cost"]["mean"]] for e in ev]
    layers = [10, *hidden, 2]
    theta = r["final_policies"][0]
    ctrl = lambda x, ref: reacher.mlp_forward(theta, layers, x, ref[4:6])  # noqa: E731
    g_ret, g_dist, _, _ = reacher.gym_evaluate(ctrl, scales=sc)
    row = {"tag": a.tag, "seed": a.seed, "real": a.real, "updates": a.updates, "batch": a.batch,
           "hidden": hidden, "gear": a.gear, "damping": a.damping, "scales": [sc.tip, sc.rate, sc.action],
           "weights": [a.w_tip, a.w_act, a.w_term], "learner": learner, "distance_curve": curve, "curve_samples_distance_testcost": full_curve,
           "test_cost_first_last": [ev[0]["test_cost"]["mean"], ev[-1]["test_cost"]["mean"]],
           "gym_return": g_ret, "gym_distance": g_dist, "wall_s": round(wall, 1)}
    m = r["metrics"][0][1:]
    row["accepted"] = sum(1 for x in m if x["accepted"] == "1")
    row["mean_step_norm"] = float(np.mean([float(x["step_norm_inf"] or 0) for x in m]))
    outcomes = [o for x in m for o in x["attempt_outcomes"].split(">") if o]
    row["outcomes"] = {k: outcomes.count(k) for k in set(outcomes)}
    if a.real == "model":
        mod = reacher.nominal_model(a.gear, a.armature, a.damping, scales=sc)
        m_ret, m_dist, _, _ = reacher.model_evaluate(ctrl, mod, scales=sc)
        row["model_return"], row["model_distance"] = m_ret, m_dist
    os.makedirs(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tuning"), exist_ok=True)
    with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tuning", "results.jsonl"), "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps({k: row[k] for k in ("tag", "seed", "distance_curve", "gym_return", "gym_distance",
                                          "accepted", "mean_step_norm", "outcomes", "wall_s")}
                     | ({"model_return": row["model_return"], "model_distance": row["model_distance"]}
                        if a.real == "model" else {})))


if __name__ == "__main__":
    main()
