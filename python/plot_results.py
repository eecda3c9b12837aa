#!/usr/bin/env python3
"""Plots of a `hygipo train` run directory.

learning_curves.png  -- Fig. 2 style: learning cost, test cost and test terminal distance
                        against samples, mean +/- std (population) over trials.
cost_per_iteration.png -- Fig. 6 style: the measured batch cost before each update and
                        the test cost after it, against the iteration, one line per trial.
test_trajectories.png -- Fig. 3 / Fig. 7 style: the final policy of trial 0 on its first 15
                        test waypoints, in 3-D.
Usage: plot_results.py RUN_DIR
"""
import csv
import json
import glob
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import warnings  # noqa: E402

warnings.filterwarnings("ignore", category=RuntimeWarning)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def column(rows, key):
    out = []
    for r in rows:
        v = r.get(key, "")
        out.append(float(v) if v not in ("", None) else np.nan)
    return np.array(out)


def summary_info(run_dir):
    """(number of test waypoints, paper reference distance, its label) from summary.json."""
    try:
        with open(os.path.join(run_dir, "summary.json")) as f:
            s = json.load(f)
    except (OSError, ValueError):
        return 50, 0.20, "paper, 100 samples (0.20 m)"
    n = s.get("protocol", {}).get("test_waypoints", 50)
    ref = s.get("paper_reference")
    if ref is None:  # a user's own system (hygipo.train_system): no paper number to show
        return n, None, ""
    if "hardware_terminal_distance" in ref:
        v = ref["hardware_terminal_distance"]["mean"]
        return n, v, f"paper, hardware ({v:.2f} m)"
    return n, 0.20, "paper, 100 samples (0.20 m)"


def _finish_axes(ax, xlabel, ylabel, log=True):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def _save(fig, run_dir, name):
    fig.tight_layout()
    out = os.path.join(run_dir, name)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def learning_curves(run_dir, trials):
    n_test, ref_value, ref_label = summary_info(run_dir)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    specs = [("learning_cost", "learning cost J (batch, pre-update)", True),
             ("test_cost", f"test cost J ({n_test} waypoints)", True),
             ("terminal_distance_mean", "test terminal distance [m]", True)]
    n = min(len(t) for t in trials)
    samples = column(trials[0][:n], "samples")
    for ax, (key, label, log) in zip(axes, specs):
        data = np.array([column(t[:n], key) for t in trials])
        mean, std = np.nanmean(data, axis=0), np.nanstd(data, axis=0)
        ok = ~np.isnan(mean)
        ax.plot(samples[ok], mean[ok], color="C0", label=f"HyGIPO (mean of {len(trials)} trials)")
        ax.fill_between(samples[ok], (mean - std)[ok], (mean + std)[ok], color="C0", alpha=0.25,
                        label="± std")
        if key == "terminal_distance_mean" and ref_value is not None:
            ax.axhline(ref_value, color="C3", ls="--", lw=1, label=ref_label)
        _finish_axes(ax, "samples (real rollouts)", label, log)
    return _save(fig, run_dir, "learning_curves.png")


def cost_per_iteration(run_dir, trials):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in [(axes[0], "learning_cost", "measured batch cost J of θ_i"),
                           (axes[1], "test_cost", "test cost J of θ_i (test waypoints)")]:
        for k, t in enumerate(trials):
            it = column(t, "update")
            y = column(t, key)
            if key == "learning_cost":  # the batch of update i is flown with θ_{i-1}
                it = it - 1
            ok = ~np.isnan(y)
            ax.plot(it[ok], y[ok], marker="o", ms=3, lw=1, color=f"C{k % 10}", label=f"trial {k}")
        _finish_axes(ax, "iteration (policy θ_i)", label)
    return _save(fig, run_dir, "cost_per_iteration.png")


def test_trajectories(run_dir):
    tdir = os.path.join(run_dir, "trial_0")
    rows = read_csv(os.path.join(tdir, "test_trajectories.csv"))
    wps = read_csv(os.path.join(tdir, "test_waypoints.csv"))
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    idx = column(rows, "waypoint_index").astype(int)
    for k in sorted(set(idx)):
        sel = [r for r, i in zip(rows, idx) if i == k]
        p = np.array([[float(r["px"]), float(r["py"]), float(r["pz"])] for r in sel])
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=f"C{k % 10}", lw=1)
        w = wps[k]
        ax.scatter([float(w["x"])], [float(w["y"])], [float(w["z"])], color=f"C{k % 10}", s=20)
        ax.scatter([p[0, 0]], [p[0, 1]], [p[0, 2]], color="k", marker="x", s=40)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"trial 0, final policy: {len(set(idx))} test waypoints (dots), start (cross)")
    return _save(fig, run_dir, "test_trajectories.png")


def plot_run(run_dir):
    """Writes the plots of a run directory; returns 0, or 2 when it holds no metrics."""
    paths = sorted(glob.glob(os.path.join(run_dir, "trial_*", "metrics.csv")),
                   key=lambda p: int(p.split("trial_")[-1].split(os.sep)[0]))
    if not paths:
        print(f"plot_results.py: no trial_*/metrics.csv in {run_dir}", file=sys.stderr)
        return 2
    trials = [read_csv(p) for p in paths]
    print("wrote", learning_curves(run_dir, trials))
    print("wrote", cost_per_iteration(run_dir, trials))
    # The 3-D flight plot needs the quadcopter's position columns and waypoint file.
    tdir = os.path.join(run_dir, "trial_0")
    try:
        with open(os.path.join(tdir, "test_trajectories.csv")) as f:
            header = f.readline().strip().split(",")
    except OSError:
        header = []
    if {"px", "py", "pz"} <= set(header) and os.path.exists(os.path.join(tdir, "test_waypoints.csv")):
        print("wrote", test_trajectories(run_dir))
    return 0


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    return plot_run(sys.argv[1])


if __name__ == "__main__":
    sys.exit(main())
