"""Table I and Fig. 3 of the PPO comparison from the runs' results.

    python -m hygipo.report --ppo runs/ppo --hygipo-summary docs/data/paper_sim_summary.json \
        --hygipo-policy docs/data/hygipo_trial0_final_policy.json --out docs

prints the Markdown table (terminal distance mean ± std across seeds of the per-seed means,
population std, per method and budget, the paper's values beside) and writes
docs/img/ppo_test_trajectories.png (15 test waypoints of trial 0).
"""
from __future__ import annotations

import argparse
import glob
import json
import os

import numpy as np

PAPER = {"HyGIPO": {100: 0.20}, "Robust PPO": {100: 0.91, 1000: 0.56, 10000: 0.22},
         "Ideal PPO": {100: 0.97, 1000: 0.48, 10000: 0.27}}
BUDGETS = (100, 1000, 10000)


def collect(ppo_dir: str) -> dict:
    """{method: {budget: [per-seed mean terminal distance]}} and the actual step counts."""
    table: dict = {"Robust PPO": {}, "Ideal PPO": {}}
    for path in sorted(glob.glob(os.path.join(ppo_dir, "*_seed*", "progress.json"))):
        with open(path) as f:
            p = json.load(f)
        name = "Robust PPO" if p["variant"] == "robust" else "Ideal PPO"
        for s in p["snapshots"]:
            table[name].setdefault(s["samples"], []).append(
                (p["seed"], s["terminal_distance"]["mean"], s["timesteps"]))
    return table


def markdown(table: dict, hygipo_summary: dict) -> str:
    lines = ["| method | 100 samples | 1000 samples | 10000 samples |", "|---|---|---|---|"]
    h = hygipo_summary["final_terminal_distance"]
    lines.append(f"| HyGIPO (hygipo, {hygipo_summary['trials']} trials) | {h['mean']:.3f} ± {h['std']:.3f} | – | – |")
    lines.append("| HyGIPO (paper) | 0.20 ± 0.07 | – | – |")
    for name in ("Robust PPO", "Ideal PPO"):
        cells = []
        for b in BUDGETS:
            runs = table[name].get(b, [])
            if not runs:
                cells.append("not run yet")
                continue
            d = np.array([r[1] for r in runs])
            cells.append(f"{d.mean():.3f} ± {d.std():.3f} ({len(runs)} seeds)")
        lines.append(f"| {name} (hygipo) | " + " | ".join(cells) + " |")
        lines.append(f"| {name} (paper) | " + " | ".join(f"{PAPER[name][b]:.2f}" for b in BUDGETS) + " |")
    return "\n".join(lines)


def figure(ppo_dir: str, hygipo_policy: str, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from stable_baselines3 import PPO

    from . import Simulator, load_policy
    from .envs import QuadWaypointEnv

    sim = Simulator()
    waypoints = sim.test_waypoints(0, 50)[:15]
    panels = [("HyGIPO, 100 samples", None)]
    for variant, label in (("robust", "Robust PPO"), ("ideal", "Ideal PPO")):
        for b in (1000, 10000):
            z = os.path.join(ppo_dir, f"{variant}_seed0", f"model_{b}.zip")
            if os.path.exists(z):
                panels.append((f"{label}, {b} samples", z))
    fig = plt.figure(figsize=(4.2 * len(panels), 4.2))
    theta = load_policy(hygipo_policy)
    for k, (title, model_path) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        model = PPO.load(model_path, device="cpu") if model_path else None
        env = QuadWaypointEnv()
        for i, wp in enumerate(waypoints):
            if model is None:
                states, _ = sim.rollout(theta, wp)
            else:
                obs, info = env.reset(seed=0, options={"waypoint": wp})
                states, done = [info["state"]], False
                while not done:
                    a, _ = model.predict(obs, deterministic=True)
                    obs, _, te, tr, info = env.step(a)
                    states.append(info["state"])
                    done = te or tr
                states = np.array(states)
            color = f"C{i % 10}"
            ax.plot(states[:, 0], states[:, 1], states[:, 2], color=color, lw=0.9)
            ax.scatter(*wp, color=color, s=12)
        ax.scatter(0, 0, 0.1, color="k", marker="x", s=30)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Table I and Fig. 3 of the PPO comparison")
    p.add_argument("--ppo", required=True)
    p.add_argument("--hygipo-summary", required=True)
    p.add_argument("--hygipo-policy", required=True)
    p.add_argument("--out", required=True, help="docs directory (the figure goes to img/)")
    a = p.parse_args(argv)
    with open(a.hygipo_summary) as f:
        summary = json.load(f)
    table = collect(a.ppo)
    print(markdown(table, summary))
    steps = {name: {b: sorted({r[2] for r in runs}) for b, runs in t.items()} for name, t in table.items()}
    print("\nPPO environment steps per budget:", json.dumps(steps))
    os.makedirs(os.path.join(a.out, "img"), exist_ok=True)
    figure(a.ppo, a.hygipo_policy, os.path.join(a.out, "img", "ppo_test_trajectories.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
