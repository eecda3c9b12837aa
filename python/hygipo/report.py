"""Table I, Fig. 3 and the learning curves of the comparison from the runs' results.

    python -m hygipo.report --ppo docs/data/ppo --hygipo-summary docs/data/paper_sim_summary.json \\
        --hygipo-policy docs/data/hygipo_trial0_final_policy.json --out docs \\
        [--ppo-tuned DIR] [--perfect-summary S] [--classical R] [--nominal-only R]
    python -m hygipo.report --tuning docs/data/sweeps/tuning_v2   # the PPO tuning table

prints the Markdown Table I (terminal distance, mean ± population std across seeds/trials of
the per-seed means over HyGIPO trial s's 50 test waypoints on f_R; the paper's values beside)
and the ratios of HyGIPO to the strongest baseline at each budget, and writes
docs/img/ppo_test_trajectories.png (Fig. 3 style: 15 test waypoints of trial 0) and
docs/img/learning_curves_all.png (terminal distance vs real samples, log axes, every method;
HyGIPO trials and PPO seeds as mean ± std bands).

PPO runs are found recursively (``**/progress.json``) under --ppo (faithful) and --ppo-tuned.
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
VARIANT_NAME = {"robust": "Robust PPO", "ideal": "Ideal PPO"}


def collect(ppo_dir: str | None, seeds: tuple[int, ...] | None = None) -> dict:
    """{method: {budget: [(seed, per-seed mean terminal distance, steps)]}} of the PPO runs
    under ppo_dir (any depth); ``seeds`` keeps only those seeds."""
    table: dict = {"Robust PPO": {}, "Ideal PPO": {}}
    if not ppo_dir:
        return table
    paths = sorted(glob.glob(os.path.join(ppo_dir, "**", "progress.json"), recursive=True))
    for path in paths:
        with open(path) as f:
            p = json.load(f)
        if seeds is not None and p["seed"] not in seeds:
            continue
        name = VARIANT_NAME[p["variant"]]
        for s in p["snapshots"]:
            table[name].setdefault(s["samples"], []).append(
                (p["seed"], s["terminal_distance"]["mean"], s["timesteps"]))
    return table


def run_dirs(ppo_dir: str | None, variant: str, seed: int) -> str | None:
    if not ppo_dir:
        return None
    hits = sorted(glob.glob(os.path.join(ppo_dir, "**", f"{variant}_seed{seed}", "progress.json"),
                            recursive=True))
    return os.path.dirname(hits[0]) if hits else None


def _cell(values) -> str:
    d = np.asarray(values)
    return f"{d.mean():.3f} ± {d.std():.3f}"


def _stats(values) -> tuple[float, float]:
    d = np.asarray(values)
    return float(d.mean()), float(d.std())


def rows(hygipo: dict, faithful: dict, tuned: dict, perfect: dict | None,
         classical: dict | None, nominal: dict | None) -> list[dict]:
    """Table I rows: {"method", "kind" (ours/limit/baseline/paper), "real_samples",
    "cells": {budget: (mean, std, n) or None}} ("any" budget for 0-sample baselines)."""
    out = []
    h = hygipo["final_terminal_distance"]
    out.append({"method": f"HyGIPO (hygipo, {hygipo['trials']} trials)", "kind": "ours",
                "cells": {100: (h["mean"], h["std"], hygipo["trials"])}})
    out.append({"method": "HyGIPO (paper)", "kind": "paper", "cells": {100: (0.20, 0.07, None)}})
    if perfect:
        p = perfect["final_terminal_distance"]
        out.append({"method": f"perfect model: HyGIPO with f_A = f_R ({perfect['trials']} trials)",
                    "kind": "limit", "cells": {100: (p["mean"], p["std"], perfect["trials"])}})
    for res, label in ((nominal, "nominal-only: HyGIPO on f_A, flown on f_R"),
                       (classical, "classical: clip(k (p_ref − p), ±2 m/s)")):
        if res:
            d = [t["terminal_distance"] for t in res["per_trial"]]
            extra = (f", {max(res['nominal_rollouts_per_trial'])} nominal rollouts"
                     if "nominal_rollouts_per_trial" in res else f", k = {res['k']:g} on f_A")
            out.append({"method": f"{label} ({len(d)} trials{extra})", "kind": "baseline",
                        "zero_samples": True, "cells": {0: (*_stats(d), len(d))}})
    for table, label in ((faithful, "faithful"), (tuned, "tuned")):
        for name in ("Robust PPO", "Ideal PPO"):
            cells = {}
            for b in BUDGETS:
                runs = table[name].get(b, [])
                cells[b] = (*_stats([r[1] for r in runs]), len(runs)) if runs else None
            if any(any(t.values()) for t in table.values()):  # a row per variant once run
                out.append({"method": f"{name}, {label} (hygipo)", "kind": "baseline",
                            "cells": cells})
        if label == "faithful":
            for name in ("Robust PPO", "Ideal PPO"):
                out.append({"method": f"{name} (paper)", "kind": "paper",
                            "cells": {b: (PAPER[name][b], None, None) for b in BUDGETS}})
    return out


def markdown(table_rows: list[dict]) -> str:
    lines = ["| method | 0 real samples | 100 samples | 1000 samples | 10000 samples |",
             "|---|---|---|---|---|"]
    for r in table_rows:
        cells = []
        for b in (0,) + BUDGETS:
            c = r["cells"].get(b)
            if c is None:
                cells.append("–" if b == 0 or r["kind"] in ("ours", "limit", "paper")
                             or r.get("zero_samples") else "not run yet")
            elif c[1] is None:
                cells.append(f"{c[0]:.2f}")
            elif r["kind"] == "paper":
                cells.append(f"{c[0]:.2f} ± {c[1]:.2f}")
            else:
                cells.append(f"{c[0]:.3f} ± {c[1]:.3f}" + (f" ({c[2]})" if c[2] else ""))
        lines.append(f"| {r['method']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ratios(table_rows: list[dict]) -> list[str]:
    """HyGIPO after 100 real samples against the strongest (lowest) baseline measured here with
    at most B real samples, for each budget B."""
    ours = next(r for r in table_rows if r["kind"] == "ours")["cells"][100][0]
    lines = []
    for b in BUDGETS:
        best = None
        for r in table_rows:
            if r["kind"] != "baseline":
                continue
            for budget, c in r["cells"].items():
                if c is not None and budget <= b and (best is None or c[0] < best[1]):
                    best = (r["method"], c[0], budget)
        if best:
            lines.append(f"- {b} samples: strongest baseline {best[0]} "
                         f"({best[1]:.3f} m, {best[2]} real samples): "
                         f"HyGIPO's {ours:.3f} m is {best[1] / ours:.2f}× closer")
    return lines


def learning_curves(path: str, hygipo: dict, faithful: dict, tuned: dict, perfect: dict | None,
                    classical: dict | None, nominal: dict | None,
                    do_nothing: list[float] | None = None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.5, 5.2))

    def band(x, m, s, label, color, marker=None, ls="-"):
        x, m, s = map(np.asarray, (x, m, s))
        ax.plot(x, m, ls, color=color, marker=marker, ms=4, label=label, lw=1.6)
        ax.fill_between(x, np.maximum(m - s, 1e-4), m + s, color=color, alpha=0.18, lw=0)

    for summ, label, color in ((hygipo, "HyGIPO", "C0"), (perfect, "perfect model (f_A = f_R)", "C5")):
        if summ:
            ev = [e for e in summ["evaluations"] if e["samples"] > 0]
            band([e["samples"] for e in ev], [e["terminal_distance"]["mean"] for e in ev],
                 [e["terminal_distance"]["std"] for e in ev],
                 f"{label}, {summ['trials']} trials", color)
    styles = {("faithful", "Robust PPO"): ("C3", "s", "--"), ("faithful", "Ideal PPO"): ("C1", "s", "--"),
              ("tuned", "Robust PPO"): ("C3", "o", "-"), ("tuned", "Ideal PPO"): ("C1", "o", "-")}
    for table, label in ((faithful, "faithful"), (tuned, "tuned")):
        for name in ("Robust PPO", "Ideal PPO"):
            budgets = sorted(table[name])
            if not budgets:
                continue
            stats = [_stats([r[1] for r in table[name][b]]) for b in budgets]
            n = sorted({len(table[name][b]) for b in budgets})
            color, marker, ls = styles[(label, name)]
            band(budgets, [s[0] for s in stats], [s[1] for s in stats],
                 f"{name}, {label} ({'/'.join(map(str, n))} seeds)", color, marker, ls)
    for res, label, color in ((classical, "classical P law", "C2"),
                              (nominal, "nominal-only", "C4")):
        if res:
            m, s = _stats([t["terminal_distance"] for t in res["per_trial"]])
            ax.axhline(m, color=color, lw=1.4, ls="-.", label=f"{label} (0 real samples)")
            ax.axhspan(max(m - s, 1e-4), m + s, color=color, alpha=0.12, lw=0)
    if do_nothing:
        ax.axhline(np.mean(do_nothing), color="0.5", lw=1, ls=":", label="doing nothing")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("real samples (2-s episodes on f_R)")
    ax.set_ylabel("test terminal distance |p_N − p_ref| [m]")
    ax.set_title("Terminal distance vs real samples (mean ± std across trials / seeds)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ppo_states(run_dir: str, budget: int, waypoints) -> list[np.ndarray]:
    from .envs import QuadWaypointEnv
    from .ppo import load_snapshot
    model, norm = load_snapshot(run_dir, budget)
    env, out = QuadWaypointEnv(), []
    for wp in waypoints:
        obs, info = env.reset(seed=0, options={"waypoint": wp})
        states, done = [info["state"]], False
        while not done:
            o = norm.normalize_obs(obs) if norm is not None else obs
            a, _ = model.predict(o, deterministic=True)
            obs, _, te, tr, info = env.step(a)
            states.append(info["state"])
            done = te or tr
        out.append(np.array(states))
    return out


def figure(ppo_dir: str, hygipo_policy: str, path: str, ppo_tuned: str | None = None,
           classical_k: float | None = None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import Simulator, load_policy
    from .baselines import p_law_rollouts

    sim = Simulator()
    waypoints = sim.test_waypoints(0, 50)[:15]
    theta = load_policy(hygipo_policy)
    panels = [("HyGIPO, 100 samples", [sim.rollout(theta, wp)[0] for wp in waypoints])]
    for label, root in (("faithful", ppo_dir), ("tuned", ppo_tuned)):
        for variant in ("robust", "ideal"):
            d = run_dirs(root, variant, 0)
            if not d:
                continue
            with open(os.path.join(d, "progress.json")) as f:
                done = sorted(s["samples"] for s in json.load(f)["snapshots"])
            shown = [b for b in (1000, 10000) if b in done] or done[-1:]
            for b in shown:
                panels.append((f"{VARIANT_NAME[variant]} {label}, {b} samples",
                               _ppo_states(d, b, waypoints)))
    if classical_k is not None:
        st = p_law_rollouts(classical_k, waypoints, 1.2, 0.8)["states"]
        panels.append((f"classical P law (k = {classical_k:g})", list(st)))
    ncols = min(4, len(panels))
    nrows = -(-len(panels) // ncols)
    fig = plt.figure(figsize=(4.2 * ncols, 4.2 * nrows))
    for k, (title, trajectories) in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
        for i, (wp, states) in enumerate(zip(waypoints, trajectories)):
            color = f"C{i % 10}"
            ax.plot(states[:, 0], states[:, 1], states[:, 2], color=color, lw=0.9)
            ax.scatter(*wp, color=color, s=12)
        ax.scatter(0, 0, 0.1, color="k", marker="x", s=30)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


TUNING_KEYS = ("learning_rate", "gae_lambda", "gamma", "normalize")


def tuning_points(sweep_dirs, budgets=(100, 1000)) -> list[dict]:
    """The PPO tuning runs under ``sweep_dirs`` (``**/progress.json``, any depth), grouped by
    setting: [{"setting": {lr, λ, γ, normalize}, "runs": [{"seed", "dir", budget: (mean, std),
    "wall_seconds"}], "mean": {budget: mean over the seeds that reached it}}]."""
    groups: dict = {}
    for root in sweep_dirs:
        for path in sorted(glob.glob(os.path.join(root, "**", "progress.json"), recursive=True)):
            with open(path) as f:
                p = json.load(f)
            setting = tuple((k, p["settings"][k]) for k in TUNING_KEYS)
            run = {"seed": p["seed"], "dir": os.path.dirname(path), "wall_seconds": None}
            for snap in p["snapshots"]:
                if snap["samples"] in budgets:
                    run[snap["samples"]] = (snap["terminal_distance"]["mean"],
                                            snap["terminal_distance"]["std"])
            status = os.path.join(os.path.dirname(os.path.dirname(path)), "status.json")
            if os.path.exists(status):
                with open(status) as f:
                    run["wall_seconds"] = json.load(f).get("wall_seconds")
            groups.setdefault(setting, []).append(run)
    points = []
    for setting, runs in groups.items():
        runs.sort(key=lambda r: r["seed"])
        means = {b: float(np.mean([r[b][0] for r in runs])) for b in budgets
                 if runs and all(b in r for r in runs)}
        points.append({"setting": dict(setting), "runs": runs, "mean": means})
    points.sort(key=lambda q: (-q["setting"]["learning_rate"], -q["setting"]["gae_lambda"]))
    return points


def tuning_winner(points: list[dict], seeds, budget: int = 1000) -> dict | None:
    """The rule: the lowest mean ``budget``-sample terminal distance over the tuning ``seeds``,
    among the settings that reached ``budget`` on every one of them (None if none did)."""
    seeds = set(seeds)
    complete = [q for q in points if {r["seed"] for r in q["runs"] if budget in r} >= seeds]
    if not complete:
        return None

    def score(q):
        return float(np.mean([r[budget][0] for r in q["runs"] if r["seed"] in seeds]))
    return min(complete, key=score)


def tuning_markdown(points: list[dict], budgets=(100, 1000), winner: dict | None = None) -> str:
    head = "| tuning seed | lr | λ | " + " | ".join(f"{b} samples" for b in budgets) + " | wall |"
    lines = [head, "|---" * (4 + len(budgets)) + "|"]
    for q in points:
        lr, lam = q["setting"]["learning_rate"], q["setting"]["gae_lambda"]
        for r in q["runs"]:
            cells = [f"{r[b][0]:.3f} ± {r[b][1]:.3f}" if b in r else "not run" for b in budgets]
            wall = f"{r['wall_seconds']:.0f} s" if r["wall_seconds"] is not None else "–"
            lines.append(f"| {r['seed']} | {lr:g} | {lam:g} | " + " | ".join(cells) + f" | {wall} |")
        mark = "**" if q is winner else ""
        cells = [f"{mark}{q['mean'][b]:.3f}{mark}" if b in q["mean"] else "–" for b in budgets]
        lines.append(f"| {mark}mean, lr {lr:g}, λ {lam:g}{mark} | | | " + " | ".join(cells) + " | |")
    return "\n".join(lines)


def _load(path: str | None):
    if not path:
        return None
    with open(path) as f:
        return json.load(f)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Table I, Fig. 3 and learning curves of the comparison")
    p.add_argument("--tuning", action="append", default=[],
                   help="PPO tuning sweep directory (repeatable): print the tuning table and the "
                        "winner by the rule (lowest mean 1000-sample distance over --tuning-seeds)")
    p.add_argument("--tuning-seeds", default="100,101")
    p.add_argument("--ppo", help="faithful PPO runs (searched recursively)")
    p.add_argument("--ppo-tuned", help="tuned PPO runs (searched recursively)")
    p.add_argument("--seeds", default="0,1,2", help="PPO seeds of the table")
    p.add_argument("--hygipo-summary")
    p.add_argument("--hygipo-policy")
    p.add_argument("--perfect-summary", help="summary.json of HyGIPO with f_A = f_R")
    p.add_argument("--classical", help="result.json of hygipo.baselines classical")
    p.add_argument("--nominal-only", help="result.json of hygipo.baselines nominal-only")
    p.add_argument("--out", help="docs directory (the figures go to img/)")
    p.add_argument("--no-figures", action="store_true")
    a = p.parse_args(argv)
    if a.tuning:
        tseeds = [int(s) for s in a.tuning_seeds.split(",")]
        points = tuning_points(a.tuning)
        win = tuning_winner(points, tseeds)
        print(tuning_markdown(points, winner=win))
        if win:
            print(f"\nwinner (lowest mean 1000-sample distance over seeds {tseeds}): "
                  + ", ".join(f"{k} {v}" for k, v in win["setting"].items()))
        else:
            print("\nno setting reached 1000 samples on every tuning seed")
        if not a.ppo:
            return 0
    missing = [o for o in ("ppo", "hygipo_summary", "hygipo_policy", "out") if not getattr(a, o)]
    if missing:
        p.error("the table needs " + ", ".join("--" + m.replace("_", "-") for m in missing))
    seeds = tuple(int(s) for s in a.seeds.split(","))
    hygipo = _load(a.hygipo_summary)
    perfect, classical, nominal = _load(a.perfect_summary), _load(a.classical), _load(a.nominal_only)
    faithful, tuned = collect(a.ppo, seeds), collect(a.ppo_tuned, seeds)
    table_rows = rows(hygipo, faithful, tuned, perfect, classical, nominal)
    print(markdown(table_rows))
    print("\nHyGIPO (100 samples) against the strongest baseline with at most B real samples:")
    print("\n".join(ratios(table_rows)))
    for label, t in (("faithful", faithful), ("tuned", tuned)):
        steps = {name: {b: sorted({r[2] for r in runs}) for b, runs in sorted(v.items())}
                 for name, v in t.items()}
        per_seed = {name: {b: {r[0]: round(r[1], 3) for r in runs} for b, runs in sorted(v.items())}
                    for name, v in t.items()}
        print(f"\n{label} PPO environment steps per budget: {json.dumps(steps)}")
        print(f"{label} PPO per-seed terminal distance: {json.dumps(per_seed)}")
    if a.no_figures:
        return 0
    from .baselines import p_law_rollouts
    from . import Simulator
    sim = Simulator()
    do_nothing = [float(p_law_rollouts(0.0, sim.test_waypoints(s, 50), 1.2, 0.8)
                        ["terminal_distance"].mean()) for s in range(hygipo["trials"])]
    print(f"\ndoing nothing on f_R, trials 0–{hygipo['trials'] - 1}: {_cell(do_nothing)} m")
    os.makedirs(os.path.join(a.out, "img"), exist_ok=True)
    learning_curves(os.path.join(a.out, "img", "learning_curves_all.png"), hygipo, faithful, tuned,
                    perfect, classical, nominal, do_nothing)
    figure(a.ppo, a.hygipo_policy, os.path.join(a.out, "img", "ppo_test_trajectories.png"),
           a.ppo_tuned, classical["k"] if classical else None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
