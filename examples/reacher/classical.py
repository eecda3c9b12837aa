"""A classical reference for docs/reacher_hygipo.md: joint-space PD to the inverse-kinematics
solution, a = clip(Kp·wrap(q* − q) − Kd·q̇, ±a_max), gains tuned on the NOMINAL model only
(the example's default: gear 180, armature 1, no damping), then flown on Reacher-v5.

    python examples/reacher/classical.py [--gear 180 --damping 0]

IK: the elbow angle from the law of cosines (clipped to the reachable annulus), of the two
solutions the one nearer the current elbow angle; the shoulder error wrapped to (−π, π].
Tuning: the Gymnasium-style return −Σ(|tip − g| + |a|²) on the model from the task's start,
over targets of seeds 20000… (not the evaluation's 10000…); evaluation as reacher.gym_evaluate.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import reacher  # noqa: E402
from reacher import L0, L1  # noqa: E402


def ik(g, q1_now):
    r2 = float(g[0] ** 2 + g[1] ** 2)
    c = np.clip((r2 - L0**2 - L1**2) / (2 * L0 * L1), -1.0, 1.0)
    best = None
    for q1 in (np.arccos(c), -np.arccos(c)):
        q0 = np.arctan2(g[1], g[0]) - np.arctan2(L1 * np.sin(q1), L0 + L1 * np.cos(q1))
        if best is None or abs(q1 - q1_now) < abs(best[1] - q1_now):
            best = (q0, q1)
    return np.array(best)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def pd(kp, kd, amax):
    def ctrl(x, ref):
        qs = ik(ref[4:6], x[1])
        e = np.array([wrap(qs[0] - x[0]), qs[1] - x[1]])
        return np.clip(kp * e - kd * x[2:4], -amax, amax)
    return ctrl


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gear", type=float, default=180.0)
    ap.add_argument("--damping", type=float, default=0.0)
    ap.add_argument("--episodes", type=int, default=50)
    a = ap.parse_args()
    phys = reacher.Scales()  # the controller works in physical units (u = a, rates in rad/s, m)
    model = reacher.nominal_model(a.gear, 1.0, a.damping, scales=phys)
    best = None
    for kp, kd, amax in itertools.product([0.02, 0.05, 0.1, 0.2, 0.5, 1.0],
                                          [0.002, 0.005, 0.01, 0.02, 0.05, 0.1],
                                          [0.2, 0.5, 1.0]):
        ret, dist, _, _ = reacher.model_evaluate(pd(kp, kd, amax), model, episodes=30, seed0=20_000,
                                              scales=phys)
        if best is None or ret > best[0]:
            best = (ret, dist, kp, kd, amax)
    ret_m, dist_m, kp, kd, amax = best
    g_ret, g_dist, _, _ = reacher.gym_evaluate(pd(kp, kd, amax), episodes=a.episodes, scales=phys)
    row = {"controller": "joint PD to IK", "tuned_on": {"gear": a.gear, "damping": a.damping},
           "kp": kp, "kd": kd, "a_max": amax, "model_return": ret_m, "model_distance": dist_m,
           "gym_return": g_ret, "gym_distance": g_dist, "gym_episodes": a.episodes}
    print(json.dumps(row))
    os.makedirs(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tuning"), exist_ok=True)
    with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tuning", "classical.jsonl"), "a") as f:
        f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
