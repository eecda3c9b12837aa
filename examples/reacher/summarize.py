"""Markdown table of examples/reacher/tuning/results.jsonl (docs/reacher_hygipo.md)."""
import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_L = {"start_correction": False, "output_regularization": 0.1, "step_regularization": 0.1}


def settings(r):
    parts = [f"b{r['batch']}×{r['updates']}"]
    if r["scales"] != [1.0, 1.0, 1.0]:
        parts.append("scales tip/rate/action " + "/".join(f"{v:g}" for v in r["scales"]))
    if r["weights"] != [10.0, 1.0, 10.0]:
        parts.append("weights " + "/".join(f"{v:g}" for v in r["weights"]))
    if tuple(r["hidden"]) != (32, 32):
        parts.append("hidden " + ",".join(map(str, r["hidden"])))
    if r["gear"] != 180.0 or r["damping"] != 0.0:
        parts.append(f"nominal gear {r['gear']:g} damping {r['damping']:g}")
    l = dict(r["learner"])
    if l.get("output_regularization") != 0.1:
        parts.append(f"μ {l.get('output_regularization')}")
    if l.get("step_regularization") != 0.1:
        parts.append(f"ε {l.get('step_regularization')}")
    if "trust_region" in l:
        parts.append("TR " + ",".join(f"{k}={v}" for k, v in l["trust_region"].items()))
    return "; ".join(parts)


def main():
    rows = [json.loads(l) for l in open(os.path.join(HERE, "tuning", "results.jsonl"))]
    print("| tag | seed | real | settings | episodes | test dist. start → end [m] | Gym return (final θ, 50 ep.) | Gym final dist. [m] | model return | model dist. [m] | accepted / ratio_below_accept |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        c = r.get("curve_samples_distance_testcost")
        dc = r["distance_curve"]
        d = (f"{c[0][1]:.3f} → {c[-1][1]:.3f}" if c else
             f"{dc['0']:.3f} → {dc[str(r['batch'] * r['updates'])]:.3f}" if str(r['batch'] * r['updates']) in dc
             else f"{dc['0']:.3f} → –")
        eps = r["batch"] * r["updates"]
        mr = f"{r['model_return']:.2f}" if "model_return" in r else "–"
        md = f"{r['model_distance']:.3f}" if "model_distance" in r else "–"
        print(f"| {r['tag']} | {r['seed']} | {r['real']} | {settings(r)} | {eps} | {d} | {r['gym_return']:.2f} | "
              f"{r['gym_distance']:.3f} | {mr} | {md} | {r['accepted']} / {r['outcomes'].get('ratio_below_accept', 0)} |")


if __name__ == "__main__":
    main()
