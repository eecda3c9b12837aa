"""Stable-Baselines3 PPO baseline on hygipo's simulator (paper Sec. V-C, spec §7).

    python -m hygipo.ppo --variant robust --seed 0 --out runs/ppo

trains PPO as the spec pins it (lr 1e-3, separate 32-32 tanh actor and critic,
ortho_init=False, every other setting SB3's default, device cpu) and, at each sample budget
(default 100, 1000, 10000 episodes of 400 steps), saves the model and evaluates it with
deterministic actions on HyGIPO trial `seed`'s 50 test waypoints on f_R. The learning rate and
clip range are constant, so one long run with snapshots equals separate shorter runs.

Resumable: rerunning the same command continues from the last saved snapshot. SB3 learns in
whole rollouts of n_steps·n_envs steps, so a budget of B episodes runs the smallest multiple of
2048 steps ≥ 400·B (40,960 / 401,408 / 4,001,792 steps); the actual count is recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from . import Simulator
from .envs import QuadWaypointEnv, QuadWaypointVecEnv

EPISODE_STEPS = 400


def evaluate(model, waypoints: np.ndarray) -> dict:
    """Deterministic rollouts on f_R: terminal distance and cost J per waypoint."""
    env = QuadWaypointEnv()  # f_R: mass ×1.2, inertia ×0.8
    dist, cost = [], []
    for wp in waypoints:
        obs, info = env.reset(seed=0, options={"waypoint": wp})
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, info = env.step(action)
            total += r
            done = terminated or truncated
        dist.append(float(np.linalg.norm(info["state"][:3] - wp)))
        cost.append(-total)
    d = np.array(dist)
    return {"terminal_distance": {"mean": float(d.mean()), "std": float(d.std())},
            "cost": {"mean": float(np.mean(cost)), "std": float(np.std(cost))},
            "terminal_distance_per_waypoint": dist, "cost_per_waypoint": cost}


def make_model(env, seed: int, n_steps: int, log_std_init: float = 0.0):
    import torch
    from stable_baselines3 import PPO
    return PPO("MlpPolicy", env, learning_rate=1e-3, n_steps=n_steps, seed=seed, device="cpu",
               policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[32, 32]),
                                  activation_fn=torch.nn.Tanh, ortho_init=False,
                                  log_std_init=log_std_init),
               verbose=0)


def run(variant: str, seed: int, out: str, budgets: list[int], n_envs: int = 1,
        log_std_init: float = 0.0) -> dict:
    import torch
    from stable_baselines3 import PPO
    torch.set_num_threads(1)
    if variant not in ("robust", "ideal"):
        raise ValueError("--variant must be robust or ideal")
    if 2048 % n_envs:
        raise ValueError("--n-envs must divide 2048 (the rollout buffer stays 2048 steps)")
    run_dir = os.path.join(out, f"{variant}_seed{seed}")
    os.makedirs(run_dir, exist_ok=True)
    progress_path = os.path.join(run_dir, "progress.json")
    progress = {"variant": variant, "seed": seed, "n_envs": n_envs, "snapshots": []}
    if log_std_init != 0.0:  # an ablation; the spec's run keeps SB3's default 0
        progress["log_std_init"] = log_std_init
    if os.path.exists(progress_path):
        with open(progress_path) as f:
            progress = json.load(f)
        if (progress["variant"] != variant or progress["seed"] != seed
                or progress["n_envs"] != n_envs or progress.get("log_std_init", 0.0) != log_std_init):
            raise ValueError(f"{run_dir} holds a run with other settings; choose another --out")
    done = {s["samples"] for s in progress["snapshots"]}
    env = QuadWaypointVecEnv(n_envs, randomize=variant == "robust", seed=seed)
    waypoints = Simulator().test_waypoints(seed, 50)
    model, t_start = None, time.time()
    for budget in sorted(budgets):
        snap = os.path.join(run_dir, f"model_{budget}.zip")
        if budget in done:
            continue
        previous = [s for s in progress["snapshots"] if s["samples"] < budget]
        if model is None:
            if previous:
                last = max(previous, key=lambda s: s["samples"])
                model = PPO.load(os.path.join(run_dir, f"model_{last['samples']}.zip"), env=env,
                                 device="cpu")
            else:
                model = make_model(env, seed, 2048 // n_envs, log_std_init)
        target = budget * EPISODE_STEPS
        model.learn(total_timesteps=max(target - model.num_timesteps, 1), reset_num_timesteps=False)
        model.save(snap)
        result = {"samples": budget, "timesteps": int(model.num_timesteps),
                  "episodes": int(model.num_timesteps) / EPISODE_STEPS,
                  "wall_seconds": time.time() - t_start, **evaluate(model, waypoints)}
        progress["snapshots"].append(result)
        tmp = progress_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(progress, f, indent=1)
        os.replace(tmp, progress_path)
        print(f"[ppo] {variant} seed {seed}: {budget} samples ({model.num_timesteps} steps): "
              f"terminal distance {result['terminal_distance']['mean']:.3f} m", flush=True)
    return progress


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", required=True, choices=["robust", "ideal"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--budgets", default="100,1000,10000",
                   help="sample budgets (episodes), comma-separated")
    p.add_argument("--n-envs", type=int, default=1)
    p.add_argument("--log-std-init", type=float, default=0.0,
                   help="ablation only: initial log std of the Gaussian policy in action units "
                        "(SB3 default 0, i.e. sigma = 1 = 2 m/s; log(0.5) = -0.693 gives 1 m/s)")
    a = p.parse_args(argv)
    try:
        budgets = [int(b) for b in a.budgets.split(",")]
    except ValueError:
        p.error("--budgets must be comma-separated integers, e.g. 100,1000,10000")
    if any(b < 1 for b in budgets):
        p.error("--budgets must be positive")
    run(a.variant, a.seed, a.out, budgets, a.n_envs, a.log_std_init)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
