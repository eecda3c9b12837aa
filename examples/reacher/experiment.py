"""HyGIPO on Reacher-v5 versus real episodes: Gymnasium's return and the final fingertip
distance of the test episodes at every evaluation point, over several seeds.

    .venv/bin/python examples/reacher/experiment.py --out docs/data/reacher/hygipo --seeds 0,1,2

Training episodes are the samples (reacher.BATCH_SIZE per update; the default number of
updates gives 200 episodes); every evaluation flies `--test-count`
further episodes to the trial's fixed test targets, which are not counted as samples (the
paper's protocol). Writes OUT/seed_<s>/ (the run directory) and OUT/results.json.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import reacher  # noqa: E402


def per_evaluation_returns(episodes, updates, batch_size, test_count):
    """Mean Gymnasium return of each evaluation's test episodes, from the rollout order
    (evaluation 0, then per update: its batch, then its evaluation)."""
    out, i = [], 0
    for u in range(updates + 1):
        if u > 0:
            i += batch_size
        out.append(float(np.mean([e["return"] for e in episodes[i:i + test_count]])))
        i += test_count
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--updates", type=int, default=200 // reacher.BATCH_SIZE)
    ap.add_argument("--batch", type=int, default=reacher.BATCH_SIZE)
    ap.add_argument("--test-count", type=int, default=50)
    ap.add_argument("--gear", type=float, default=180.0)
    ap.add_argument("--armature", type=float, default=1.0)
    ap.add_argument("--damping", type=float, default=0.0)
    a = ap.parse_args()
    sc = reacher.SCALES
    results = {"command": " ".join(sys.argv), "gear": a.gear, "armature": a.armature,
               "damping": a.damping, "updates": a.updates, "batch_size": a.batch,
               "test_count": a.test_count, "learner": reacher.LEARNER, "weights": reacher.WEIGHTS,
               "scales": {"tip": sc.tip, "rate": sc.rate, "action": sc.action}, "seeds": {}}
    for s in [int(v) for v in a.seeds.split(",")]:
        t0 = time.time()
        r = reacher.train(os.path.join(a.out, f"seed_{s}"), updates=a.updates, seed=s,
                          batch_size=a.batch, test_count=a.test_count, gear=a.gear,
                          armature=a.armature, damping=a.damping, quiet=True)
        ev = r["summary"]["evaluations"]
        results["seeds"][str(s)] = {
            "episodes": [e["samples"] for e in ev],
            "terminal_distance": [e["terminal_distance"]["mean"] / sc.tip for e in ev],  # [m]
            "return": per_evaluation_returns(r["episodes"], len(ev) - 1, a.batch, a.test_count),
            "wall_seconds": time.time() - t0}
        layers = [10, 32, 32, 2]
        theta = r["final_policies"][0]
        g_ret, g_dist, _, _ = reacher.gym_evaluate(
            lambda x, ref: reacher.mlp_forward(theta, layers, x, ref[4:6]))
        results["seeds"][str(s)]["final_gym_eval"] = {"episodes": 50, "seeds": "10000..10049",
                                                      "return": g_ret, "final_distance": g_dist}
        d = results["seeds"][str(s)]["terminal_distance"]
        print(f"seed {s}: distance {d[0]:.4f} -> {d[-1]:.4f} m, return "
              f"{results['seeds'][str(s)]['return'][0]:.2f} -> {results['seeds'][str(s)]['return'][-1]:.2f}",
              flush=True)
    with open(os.path.join(a.out, "results.json"), "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
