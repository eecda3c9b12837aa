"""Model-free baselines on Gymnasium's MuJoCo ``Reacher-v5`` (issue 11 item 3; docs/reacher_baselines.md).

    python -m hygipo.reacher_baselines --algo sac|ppo --seed S --episodes 100,1000 --out DIR
                                       [--eval-episodes 50] [--eval-seed0 10000]
                                       [--learning-starts N]   # SAC ablation only
    python -m hygipo.reacher_baselines --summarize ROOT [--markdown FILE]

One training run per (algorithm, seed) with Stable-Baselines3 and RL-Zoo-style hyperparameters
(``HYPERPARAMS`` below, each entry citing where it comes from). Reacher-v5 episodes are 50 steps,
so a budget of E episodes is 50·E environment steps. The run trains for the largest budget; at
each budget (``num_timesteps == 50·E``, and before training for E = 0) a callback evaluates the
current policy on a *separate* environment instance with the deterministic policy, on the fixed
evaluation episodes reset with seeds ``eval_seed0 … eval_seed0 + eval_episodes − 1`` (never used
for training: the training env is seeded once with the run's seed). Python/NumPy/Torch RNG states
are saved and restored around each evaluation, so evaluating does not perturb training.

Per evaluation episode we record Gymnasium's own episode return (the sum of the env's rewards,
reward_dist + reward_ctrl, with reward_ctrl = −‖a‖² in gymnasium 1.0.0: the constructor's
reward_control_weight default is 1, although the v5 docstring table says 0.1) and the final
fingertip-to-target distance after the last step, ‖com(fingertip) − com(target)‖ from
``env.unwrapped``; in v5 this equals −``info['reward_dist']`` of the last step (v5 computes the
distance reward after the physics step; v2/v4 before it).

``DIR/result.json`` holds, per budget, the per-episode values, their mean and (population) std,
the env steps and gradient updates behind the evaluated policy, wall times, the hyperparameters
and their sources, and versions. ``--summarize`` collects ``ROOT/**/result.json`` into a markdown
table (mean ± std across seeds of the per-seed means).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import random
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

ENV_ID = "Reacher-v5"
EPISODE_STEPS = 50  # Reacher-v5 max_episode_steps (checked at run time)
ZOO_COMMIT = "22e3ff2450fd92033f7f032915e1f64894a09584"  # DLR-RM/rl-baselines3-zoo, 2026-04-23
ZOO = "https://github.com/DLR-RM/rl-baselines3-zoo/blob/" + ZOO_COMMIT

# RL Zoo hyperparameters. The Zoo's only MuJoCo Reacher entry is PPO's `Reacher-v2`
# (hyperparams/ppo.yml, added in commit 0955752, PR #155 "Added ppo hyperparams for 10 mujoco
# envs"). The Zoo has no SAC entry for MuJoCo Reacher (sac.yml only has ReacherBulletEnv-v0, a
# different PyBullet task), so SAC uses the Zoo's generic MuJoCo SAC setting, the
# `&mujoco-defaults` anchor of sac.yml (HalfCheetah-v4, used by Ant/Hopper/Walker2d/Humanoid-v4):
# n_timesteps 1e6, MlpPolicy, learning_starts 10000, everything else SB3's SAC defaults.
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "source": f"{ZOO}/hyperparams/ppo.yml  (entry `Reacher-v2`, lines 557-571)",
        "zoo": {"normalize": True, "n_envs": 1, "policy": "MlpPolicy", "n_timesteps": 1e6,
                "batch_size": 32, "n_steps": 512, "gamma": 0.9, "learning_rate": 0.000104019,
                "ent_coef": 7.52585e-08, "clip_range": 0.3, "n_epochs": 5, "gae_lambda": 1.0,
                "max_grad_norm": 0.9, "vf_coef": 0.950368},
        "notes": ("normalize: true = VecNormalize(norm_obs, norm_reward) with gamma set to the "
                  "algorithm's gamma (rl_zoo3/exp_manager.py lines 437-438); the evaluation uses the "
                  "training run's observation statistics, frozen, and raw rewards. Policy: SB3 "
                  "MlpPolicy defaults (pi/vf [64, 64], tanh, orthogonal init, log_std_init 0). "
                  "n_timesteps is the Zoo's budget, not ours: we train for the largest --episodes."),
    },
    "sac": {
        "source": (f"{ZOO}/hyperparams/sac.yml  (`# === Mujoco Envs ===`, anchor "
                   "`HalfCheetah-v4: &mujoco-defaults`, lines 196-201; no MuJoCo Reacher entry exists)"),
        "zoo": {"n_timesteps": 1e6, "policy": "MlpPolicy", "learning_starts": 10000},
        "notes": ("Zoo's generic MuJoCo SAC setting; the rest are SB3 2.4.1 SAC defaults: lr 3e-4, "
                  "buffer_size 1e6, batch_size 256, tau 0.005, gamma 0.99, train_freq 1, "
                  "gradient_steps 1, ent_coef 'auto', target_entropy -dim(A), net_arch [256, 256] "
                  "ReLU, no normalization. With learning_starts 10000 (> 5000 steps = 100 episodes) "
                  "the 100-episode snapshot is still the untrained initial actor; --learning-starts "
                  "overrides it as a labelled ablation."),
    },
}


# Reference without learning, on the same evaluation episodes: a = 0 at every step.
REFERENCES = {"zero": {"source": "none (reference): the zero action at every step, no learning",
                       "zoo": {}, "notes": "budget 0 only"}}


def _sb3_kwargs(algo: str, learning_starts: int | None) -> dict[str, Any]:
    if algo in REFERENCES:
        return {}
    z = HYPERPARAMS[algo]["zoo"]
    if algo == "ppo":
        return {k: z[k] for k in ("batch_size", "n_steps", "gamma", "learning_rate", "ent_coef",
                                  "clip_range", "n_epochs", "gae_lambda", "max_grad_norm",
                                  "vf_coef")}
    kw = {"learning_starts": int(z["learning_starts"])}
    if learning_starts is not None:
        kw["learning_starts"] = int(learning_starts)
    return kw


# ---------------------------------------------------------------------------------------------
# evaluation


def fingertip_distance(env) -> float:
    """‖com(fingertip) − com(target)‖ of a Reacher env (any wrapper depth)."""
    u = env.unwrapped
    return float(np.linalg.norm(u.get_body_com("fingertip") - u.get_body_com("target")))


def evaluate(act: Callable[[np.ndarray], np.ndarray], eval_seeds: Sequence[int],
             env=None) -> dict[str, Any]:
    """Runs one episode per reset seed with ``act(obs) -> action`` on a fresh ``Reacher-v5``.

    Returns per-episode returns, final fingertip distances and lengths with means and
    population stds. Python/NumPy/Torch global RNG states are restored afterwards."""
    import gymnasium as gym
    import torch

    states = (random.getstate(), np.random.get_state(), torch.get_rng_state())
    own = env is None
    if own:
        env = gym.make(ENV_ID)
    returns, dists, lengths = [], [], []
    try:
        for s in eval_seeds:
            obs, _ = env.reset(seed=int(s))
            ret, n, done = 0.0, 0, False
            while not done:
                obs, r, term, trunc, _ = env.step(act(obs))
                ret += float(r)
                n += 1
                done = term or trunc
            returns.append(ret)
            dists.append(fingertip_distance(env))
            lengths.append(n)
    finally:
        if own:
            env.close()
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])
    r, d = np.asarray(returns), np.asarray(dists)
    return {"return_mean": float(r.mean()), "return_std": float(r.std()),
            "final_distance_mean": float(d.mean()), "final_distance_std": float(d.std()),
            "final_distance_median": float(np.median(d)),
            "returns": returns, "final_distances": dists, "lengths": lengths}


def policy_actor(model, vecnorm=None) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic action of an SB3 model (observations normalized with frozen stats)."""
    def act(obs):
        o = np.asarray(obs, dtype=np.float32)
        if vecnorm is not None:
            o = vecnorm.normalize_obs(o).astype(np.float32)
        a, _ = model.predict(o, deterministic=True)
        return a
    return act


# ---------------------------------------------------------------------------------------------
# training


def run(algo: str, seed: int, episodes: Sequence[int], out: str, eval_episodes: int = 50,
        eval_seed0: int = 10_000, learning_starts: int | None = None,
        log: Callable[[str], None] = print) -> dict[str, Any]:
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    if algo not in HYPERPARAMS and algo not in REFERENCES:
        raise ValueError(f"--algo must be one of {sorted(HYPERPARAMS) + sorted(REFERENCES)}, "
                         f"got {algo!r}")
    if learning_starts is not None and algo != "sac":
        raise ValueError("--learning-starts applies to SAC only")
    budgets = sorted({int(e) for e in episodes})
    if not budgets or budgets[0] < 0:
        raise ValueError(f"--episodes must be non-negative integers, got {episodes!r}")
    eval_seeds = list(range(eval_seed0, eval_seed0 + eval_episodes))
    if seed in eval_seeds:
        raise ValueError("the training seed must not be one of the evaluation reset seeds")
    if eval_episodes < 1:
        raise ValueError("--eval-episodes must be at least 1")
    torch.set_num_threads(1)
    os.makedirs(out, exist_ok=True)

    if algo in REFERENCES:
        if budgets != [0]:
            raise ValueError(f"--algo {algo} is a reference without training: --episodes 0")
        t0 = time.perf_counter()
        res = evaluate(lambda obs: np.zeros(2, dtype=np.float32), eval_seeds)
        res.update({"episodes": 0, "env_steps": 0, "env_steps_used_by_updates": 0,
                    "gradient_updates": 0, "train_wall_s": 0.0})
        log(f"[{algo}] return {res['return_mean']:.3f} ± {res['return_std']:.3f}, final distance "
            f"{res['final_distance_mean']:.4f} ± {res['final_distance_std']:.4f}")
        result = _result(algo, seed, budgets, eval_seeds, None, {0: res}, t0, complete=True)
        _write(out, result)
        return result

    probe = gym.make(ENV_ID)
    ep_steps = probe.spec.max_episode_steps
    probe.close()
    if ep_steps != EPISODE_STEPS:
        raise RuntimeError(f"{ENV_ID} episodes are {ep_steps} steps, expected {EPISODE_STEPS}")
    step_budgets = {e: e * EPISODE_STEPS for e in budgets}
    total = max(step_budgets.values())

    monitor_path = os.path.join(out, "train_monitor")
    venv = DummyVecEnv([lambda: Monitor(gym.make(ENV_ID), monitor_path)])
    vecnorm = None
    kwargs = _sb3_kwargs(algo, learning_starts)
    if algo == "ppo":
        vecnorm = VecNormalize(venv, gamma=kwargs["gamma"])
        model = PPO("MlpPolicy", vecnorm, seed=seed, device="cpu", verbose=0, **kwargs)
    else:
        model = SAC("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)
    eval_env = gym.make(ENV_ID)
    name = algo if learning_starts is None else f"{algo}-ls{learning_starts}"
    evals: dict[int, dict[str, Any]] = {}
    t0 = time.perf_counter()
    eval_time = [0.0]

    def do_eval(e: int, steps: int) -> None:
        te = time.perf_counter()
        res = evaluate(policy_actor(model, vecnorm), eval_seeds, eval_env)
        eval_time[0] += time.perf_counter() - te
        # env steps whose data the policy's parameters have been updated with
        if algo == "ppo":
            trained_on = (steps // model.n_steps) * model.n_steps
        else:
            # SAC's last gradient step ran after env step steps-1 (none until > learning_starts)
            trained_on = steps - 1 if steps - 1 > model.learning_starts else 0
        res.update({"episodes": e, "env_steps": steps, "env_steps_used_by_updates": trained_on,
                    "gradient_updates": int(model._n_updates),
                    "train_wall_s": time.perf_counter() - t0 - eval_time[0]})
        evals[e] = res
        log(f"[{name} seed {seed}] {e} episodes ({steps} steps): return {res['return_mean']:.3f} "
            f"± {res['return_std']:.3f}, final distance {res['final_distance_mean']:.4f} "
            f"± {res['final_distance_std']:.4f}  (train wall {res['train_wall_s']:.1f} s)")
        _write(out, _result(algo, seed, budgets, eval_seeds, learning_starts, evals, t0,
                            complete=False))

    class AtBudgets(BaseCallback):
        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            for e, s in step_budgets.items():
                if s == n and e not in evals:
                    do_eval(e, n)
            return True

    if 0 in step_budgets:
        do_eval(0, 0)
    if total > 0:
        model.learn(total_timesteps=total, callback=AtBudgets())
    missing = [e for e in budgets if e not in evals]
    if missing:
        raise RuntimeError(f"no evaluation at budgets {missing}")
    venv.close()
    eval_env.close()
    result = _result(algo, seed, budgets, eval_seeds, learning_starts, evals, t0, complete=True)
    result["total_env_steps"] = int(model.num_timesteps)
    _write(out, result)
    return result


def _result(algo, seed, budgets, eval_seeds, learning_starts, evals, t0, complete) -> dict:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch
    hp = dict(HYPERPARAMS.get(algo) or REFERENCES[algo])
    hp["sb3_kwargs"] = _sb3_kwargs(algo, learning_starts)
    if learning_starts is not None:
        hp["ablation"] = f"learning_starts overridden to {learning_starts} (Zoo: 10000)"
    return {
        "env": ENV_ID, "episode_steps": EPISODE_STEPS, "algo": algo, "seed": seed,
        "variant": algo if learning_starts is None else f"{algo}-ls{learning_starts}",
        "budgets_episodes": budgets, "complete": complete,
        "evaluation": {"episodes": len(eval_seeds), "reset_seeds": [eval_seeds[0], eval_seeds[-1]],
                       "policy": "deterministic",
                       "final_distance": "||com(fingertip)-com(target)|| after the last step"},
        "hyperparameters": hp,
        "results": {str(e): evals[e] for e in sorted(evals)},
        "wall_s": time.perf_counter() - t0,
        "versions": {"python": platform.python_version(), "gymnasium": gymnasium.__version__,
                     "mujoco": mujoco.__version__, "stable_baselines3": stable_baselines3.__version__,
                     "torch": torch.__version__, "numpy": np.__version__,
                     "torch_threads": torch.get_num_threads()},
        "argv": list(sys.argv[1:]),
    }


def _write(out: str, result: dict) -> None:
    tmp = os.path.join(out, "result.json.tmp")
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1)
    os.replace(tmp, os.path.join(out, "result.json"))


# ---------------------------------------------------------------------------------------------
# summary


def collect(root: str) -> list[dict]:
    rows = []
    for p in sorted(glob.glob(os.path.join(root, "**", "result.json"), recursive=True)):
        with open(p) as f:
            r = json.load(f)
        for e, v in r["results"].items():
            rows.append({"variant": r.get("variant", r["algo"]), "seed": r["seed"],
                         "episodes": int(e), "env_steps": v["env_steps"],
                         "return_mean": v["return_mean"],
                         "final_distance_mean": v["final_distance_mean"],
                         "final_distance_median": v.get("final_distance_median"),
                         "train_wall_s": v["train_wall_s"], "complete": r.get("complete"),
                         "path": os.path.relpath(p, root),
                         "_final_distances": v["final_distances"]})
    return rows


def summary_markdown(root: str) -> str:
    """Markdown table: per variant and budget, mean ± std across seeds of the per-seed means."""
    rows = collect(root)
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["variant"], r["episodes"]), []).append(r)
    lines = ["| method | episodes | env steps | seeds | return (mean ± std over seeds) "
             "| final distance [m] (mean ± std over seeds) | final distance median [m] "
             "(all episodes) | per-seed returns | train wall [s] |",
             "|---|---:|---:|---:|---:|---:|---:|---|---:|"]
    for (variant, e) in sorted(groups, key=lambda k: (k[0], k[1])):
        g = sorted(groups[(variant, e)], key=lambda r: r["seed"])
        ret = np.array([r["return_mean"] for r in g])
        dist = np.array([r["final_distance_mean"] for r in g])
        wall = np.mean([r["train_wall_s"] for r in g])
        med = float(np.median(np.concatenate([r["_final_distances"] for r in g])))
        per = ", ".join(f"{r['seed']}: {r['return_mean']:.2f}" for r in g)
        lines.append(f"| {variant} | {e} | {g[0]['env_steps']} | {len(g)} | "
                     f"{ret.mean():.2f} ± {ret.std():.2f} | {dist.mean():.4f} ± {dist.std():.4f} | "
                     f"{med:.4f} | {per} | {wall:.0f} |")
    return "\n".join(lines) + "\n"


def write_summary(root: str, markdown: str | None = None) -> str:
    import csv
    rows = [{k: v for k, v in r.items() if not k.startswith("_")} for r in collect(root)]
    with open(os.path.join(root, "summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()) if rows else ["variant"])
        w.writeheader()
        w.writerows(rows)
    md = summary_markdown(root)
    with open(os.path.join(root, "summary.md"), "w") as f:
        f.write(md)
    if markdown:
        # replace the table between the markers of an existing page, or write a new file
        begin, end = "<!-- reacher-summary:begin -->", "<!-- reacher-summary:end -->"
        text = open(markdown).read() if os.path.exists(markdown) else ""
        if begin in text and end in text:
            head, rest = text.split(begin, 1)
            text = head + begin + "\n" + md + end + rest.split(end, 1)[1]
        else:
            text = md
        with open(markdown, "w") as f:
            f.write(text)
    return md


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hygipo.reacher_baselines",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", choices=sorted(HYPERPARAMS) + sorted(REFERENCES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", default="100,1000",
                    help="comma-separated training budgets in episodes (50 steps each)")
    ap.add_argument("--out")
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--eval-seed0", type=int, default=10_000)
    ap.add_argument("--learning-starts", type=int, default=None,
                    help="SAC only: override the Zoo's learning_starts (ablation)")
    ap.add_argument("--summarize", metavar="ROOT",
                    help="collect ROOT/**/result.json into ROOT/summary.{md,csv} and print it")
    ap.add_argument("--markdown", help="with --summarize: also put the table into this file "
                    "(between its reacher-summary markers if it has them)")
    a = ap.parse_args(argv)
    if a.summarize:
        print(write_summary(a.summarize, a.markdown), end="")
        return 0
    if not a.algo or not a.out:
        ap.error("--algo and --out are required (or --summarize ROOT)")
    try:
        episodes = [int(x) for x in a.episodes.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--episodes must be comma-separated integers, got {a.episodes!r}")
    run(a.algo, a.seed, episodes, a.out, a.eval_episodes, a.eval_seed0, a.learning_starts,
        log=lambda s: print(s, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
