"""Stable-Baselines3 PPO baseline on hygipo's simulator (paper Sec. V-C, spec §7).

    python -m hygipo.ppo --variant robust --seed 0 --out runs/ppo                    # faithful
    python -m hygipo.ppo --variant robust --seed 0 --out runs/ppo_tuned --preset tuned

trains PPO and, at each sample budget (default 100, 1000, 10000 episodes of 400 steps), saves
the model (and the VecNormalize statistics, if used) and evaluates the saved snapshot with
deterministic actions on HyGIPO trial `seed`'s 50 test waypoints on f_R. Learning rate and clip
range are constant, so one long run with snapshots equals separate shorter runs.

Presets (``PRESETS``; single settings can be overridden with --gamma, --gae-lambda,
--learning-rate, --normalize):

- ``faithful`` (default): the spec's setting — lr 1e-3, separate 32-32 tanh actor and critic,
  ortho_init=False, every other setting SB3's default (γ 0.99, λ 0.95, no normalization).
- ``tuned``: what RL Zoo does for continuous control (VecNormalize of observations and rewards,
  a long discount and GAE window), with values chosen on the tuning seeds 100 and 101 (never a
  table seed), see docs/baselines.md.

Snapshots do not perturb the training: the global RNG states (random, numpy, torch) are
restored after each snapshot's load and evaluation, so a run's training does not depend on its
--budgets schedule. Resumable: rerunning the same command continues from the last saved
snapshot (``PPO.load`` then seeds the RNGs anew and the episode in progress is not saved, so a
resumed run is not bit-identical to an uninterrupted one); a resume with other settings is
refused. SB3 learns in whole rollouts of n_steps·n_envs steps, so a budget of
B episodes runs the smallest multiple of 2048 steps ≥ 400·B (40,960 / 401,408 / 4,001,792
steps); the actual count is recorded.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import time

import numpy as np

from . import Simulator
from .envs import QuadWaypointEnv, QuadWaypointVecEnv

EPISODE_STEPS = 400

# Normalization modes: which of (observations, rewards) VecNormalize normalizes.
NORMALIZE = {"none": (False, False), "obs": (True, False), "reward": (False, True),
             "obs+reward": (True, True)}

PRESETS = {
    # The spec's PPO (§7): SB3 defaults except lr 1e-3.
    "faithful": {"gamma": 0.99, "gae_lambda": 0.95, "learning_rate": 1e-3, "normalize": "none"},
    # RL-Zoo style for continuous control; lr and λ are the winner of the tuning grid on the
    # tuning seeds 100, 101 (docs/data/sweeps/tuning_v2; docs/baselines.md, "The tuned PPO
    # preset"), chosen by the lowest mean 1000-sample terminal distance.
    "tuned": {"gamma": 0.999, "gae_lambda": 0.99, "learning_rate": 3e-4,
              "normalize": "obs+reward"},
}
SETTING_KEYS = ("gamma", "gae_lambda", "learning_rate", "normalize", "log_std_init", "n_envs")


def settings_for(preset: str = "faithful", gamma: float | None = None,
                 gae_lambda: float | None = None, learning_rate: float | None = None,
                 normalize: str | None = None, log_std_init: float = 0.0,
                 n_envs: int = 1) -> dict:
    """The full PPO settings of a run: the preset with the given values overriding it."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    s = dict(PRESETS[preset])
    for key, value in (("gamma", gamma), ("gae_lambda", gae_lambda),
                       ("learning_rate", learning_rate), ("normalize", normalize)):
        if value is not None:
            s[key] = value
    if s["normalize"] not in NORMALIZE:
        raise ValueError(f"normalize must be one of {sorted(NORMALIZE)}, not {s['normalize']!r}")
    if not 0 < s["gamma"] <= 1 or not 0 <= s["gae_lambda"] <= 1:
        raise ValueError("gamma must be in (0, 1] and gae_lambda in [0, 1]")
    if not s["learning_rate"] > 0:
        raise ValueError("learning_rate must be > 0")
    s.update({"preset": preset, "log_std_init": float(log_std_init), "n_envs": int(n_envs)})
    return s


def _recorded_settings(progress: dict) -> dict:
    """Settings of a saved run; runs from before the presets existed were faithful."""
    base = dict(PRESETS["faithful"], log_std_init=0.0)
    base.update(progress.get("settings", {}))
    base["n_envs"] = progress.get("n_envs", base.get("n_envs", 1))
    base["log_std_init"] = progress.get("log_std_init", base["log_std_init"])
    return base


def evaluate(model, waypoints: np.ndarray, normalizer=None) -> dict:
    """Deterministic rollouts on f_R: terminal distance and cost J per waypoint.

    ``normalizer`` is a frozen VecNormalize (its ``normalize_obs`` is applied to every
    observation; the statistics are not updated)."""
    env = QuadWaypointEnv()  # f_R: mass ×1.2, inertia ×0.8
    dist, cost = [], []
    for wp in waypoints:
        obs, info = env.reset(seed=0, options={"waypoint": wp})
        total, done = 0.0, False
        while not done:
            o = normalizer.normalize_obs(obs) if normalizer is not None else obs
            action, _ = model.predict(o, deterministic=True)
            obs, r, terminated, truncated, info = env.step(action)
            total += r
            done = terminated or truncated
        dist.append(float(np.linalg.norm(info["state"][:3] - wp)))
        cost.append(-total)
    d = np.array(dist)
    return {"terminal_distance": {"mean": float(d.mean()), "std": float(d.std())},
            "cost": {"mean": float(np.mean(cost)), "std": float(np.std(cost))},
            "terminal_distance_per_waypoint": dist, "cost_per_waypoint": cost}


def make_model(env, seed: int, n_steps: int, log_std_init: float = 0.0, gamma: float = 0.99,
               gae_lambda: float = 0.95, learning_rate: float = 1e-3):
    import torch
    from stable_baselines3 import PPO
    return PPO("MlpPolicy", env, learning_rate=learning_rate, n_steps=n_steps, gamma=gamma,
               gae_lambda=gae_lambda, seed=seed, device="cpu",
               policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[32, 32]),
                                  activation_fn=torch.nn.Tanh, ortho_init=False,
                                  log_std_init=log_std_init),
               verbose=0)


def _stats_path(run_dir: str, budget: int) -> str:
    return os.path.join(run_dir, f"vecnormalize_{budget}.pkl")


@contextlib.contextmanager
def preserved_rng_state():
    """Restores the global RNG streams of Python's ``random``, numpy and torch on exit.

    ``PPO.load`` re-seeds all three with the saved model's seed (SB3's ``_setup_model`` calls
    ``set_random_seed``); around a snapshot's load and evaluation this keeps the training's
    streams as they were, so a run does not depend on its snapshot schedule (--budgets)."""
    import torch
    states = (random.getstate(), np.random.get_state(), torch.get_rng_state())
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])


def load_snapshot(run_dir: str, budget: int):
    """(model, frozen normalizer or None) of a saved snapshot, for evaluation and plots."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize
    model = PPO.load(os.path.join(run_dir, f"model_{budget}.zip"), device="cpu")
    normalizer = None
    if os.path.exists(_stats_path(run_dir, budget)):
        normalizer = VecNormalize.load(_stats_path(run_dir, budget),
                                       QuadWaypointVecEnv(1))
        normalizer.training = False  # frozen
        normalizer.norm_reward = False
    return model, normalizer


def run(variant: str, seed: int, out: str, budgets: list[int], n_envs: int = 1,
        log_std_init: float = 0.0, preset: str = "faithful", gamma: float | None = None,
        gae_lambda: float | None = None, learning_rate: float | None = None,
        normalize: str | None = None, test_waypoints: int = 50) -> dict:
    """Trains and evaluates one PPO run (see the module doc); ``test_waypoints`` < 50 only for
    quick tests (the first n of HyGIPO trial seed's 50)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize
    torch.set_num_threads(1)
    if variant not in ("robust", "ideal"):
        raise ValueError("--variant must be robust or ideal")
    if 2048 % n_envs:
        raise ValueError("--n-envs must divide 2048 (the rollout buffer stays 2048 steps)")
    settings = settings_for(preset, gamma, gae_lambda, learning_rate, normalize, log_std_init,
                            n_envs)
    run_dir = os.path.join(out, f"{variant}_seed{seed}")
    os.makedirs(run_dir, exist_ok=True)
    progress_path = os.path.join(run_dir, "progress.json")
    progress = {"variant": variant, "seed": seed, "n_envs": n_envs, "settings": settings,
                "snapshots": []}
    if log_std_init != 0.0:  # an ablation; kept at top level as older runs record it
        progress["log_std_init"] = log_std_init
    if test_waypoints != 50:
        progress["test_waypoints"] = test_waypoints
    if os.path.exists(progress_path):
        with open(progress_path) as f:
            progress = json.load(f)
        if progress["variant"] != variant or progress["seed"] != seed:
            raise ValueError(f"{run_dir} holds a run of {progress['variant']} seed "
                             f"{progress['seed']}, not {variant} seed {seed}; choose another --out")
        saved = _recorded_settings(progress)
        diff = [f"{k}: saved {saved.get(k)!r}, requested {settings[k]!r}" for k in SETTING_KEYS
                if saved.get(k) != settings[k]]
        if progress.get("test_waypoints", 50) != test_waypoints:
            diff.append(f"test_waypoints: saved {progress.get('test_waypoints', 50)}, "
                        f"requested {test_waypoints}")
        if diff:
            raise ValueError(f"{run_dir} holds a run with other settings ({'; '.join(diff)}); "
                             "rerun with the saved settings or choose another --out")
    norm_obs, norm_reward = NORMALIZE[settings["normalize"]]
    use_norm = norm_obs or norm_reward
    done = {s["samples"] for s in progress["snapshots"]}
    base_env = QuadWaypointVecEnv(n_envs, randomize=variant == "robust", seed=seed)
    waypoints = Simulator().test_waypoints(seed, 50)[:test_waypoints]
    model, env, t_start = None, None, time.time()
    for budget in sorted(budgets):
        snap = os.path.join(run_dir, f"model_{budget}.zip")
        if budget in done:
            continue
        previous = [s for s in progress["snapshots"] if s["samples"] < budget]
        if model is None:
            if previous:
                last = max(previous, key=lambda s: s["samples"])["samples"]
                if use_norm:  # the statistics continue from the snapshot
                    if not os.path.exists(_stats_path(run_dir, last)):
                        raise ValueError(f"{_stats_path(run_dir, last)} is missing: cannot "
                                         "resume a normalized run without its statistics")
                    env = VecNormalize.load(_stats_path(run_dir, last), base_env)
                    env.training, env.norm_obs, env.norm_reward = True, norm_obs, norm_reward
                else:
                    env = base_env
                model = PPO.load(os.path.join(run_dir, f"model_{last}.zip"), env=env,
                                 device="cpu")
            else:
                env = (VecNormalize(base_env, norm_obs=norm_obs, norm_reward=norm_reward,
                                    gamma=settings["gamma"]) if use_norm else base_env)
                model = make_model(env, seed, 2048 // n_envs, log_std_init, settings["gamma"],
                                   settings["gae_lambda"], settings["learning_rate"])
        target = budget * EPISODE_STEPS
        model.learn(total_timesteps=max(target - model.num_timesteps, 1), reset_num_timesteps=False)
        model.save(snap)
        if use_norm:
            env.save(_stats_path(run_dir, budget))
        # Normalized runs evaluate what was saved (statistics frozen), exactly as a later
        # reader sees it; PPO.load re-seeds the global RNGs, so their states are restored
        # afterwards and the training does not depend on the snapshot schedule (--budgets).
        # Unnormalized runs evaluate the live model (identical to the saved one).
        with preserved_rng_state():
            if use_norm:
                eval_model, normalizer = load_snapshot(run_dir, budget)
            else:
                eval_model, normalizer = model, None
            evaluation = evaluate(eval_model, waypoints, normalizer)
        result = {"samples": budget, "timesteps": int(model.num_timesteps),
                  "episodes": int(model.num_timesteps) / EPISODE_STEPS,
                  "wall_seconds": time.time() - t_start, **evaluation}
        progress["snapshots"].append(result)
        tmp = progress_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(progress, f, indent=1)
        os.replace(tmp, progress_path)
        print(f"[ppo] {settings['preset']} {variant} seed {seed}: {budget} samples "
              f"({model.num_timesteps} steps): terminal distance "
              f"{result['terminal_distance']['mean']:.3f} m", flush=True)
    return progress


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", required=True, choices=["robust", "ideal"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--budgets", default="100,1000,10000",
                   help="sample budgets (episodes), comma-separated")
    p.add_argument("--n-envs", type=int, default=1)
    p.add_argument("--preset", default="faithful", choices=sorted(PRESETS),
                   help="faithful: the spec's setting (default); tuned: docs/baselines.md")
    p.add_argument("--gamma", type=float, help="discount (overrides the preset)")
    p.add_argument("--gae-lambda", type=float, help="GAE lambda (overrides the preset)")
    p.add_argument("--learning-rate", type=float, help="Adam learning rate (overrides the preset)")
    p.add_argument("--normalize", choices=sorted(NORMALIZE),
                   help="VecNormalize of observations and/or rewards (overrides the preset); "
                        "the statistics are saved with every snapshot and frozen at evaluation")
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
    try:
        run(a.variant, a.seed, a.out, budgets, a.n_envs, a.log_std_init, a.preset, a.gamma,
            a.gae_lambda, a.learning_rate, a.normalize)
    except ValueError as e:
        print(f"error: {e}", flush=True)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
