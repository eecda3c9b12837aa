"""The Gymnasium environment and the vectorized VecEnv against the C++ simulator, the CLI and
each other, and the environment checkers."""
import csv
import subprocess

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import hygipo
from hygipo.envs import QuadWaypointEnv, QuadWaypointVecEnv


def test_registered_and_passes_both_checkers():
    env = gym.make("hygipo/QuadWaypoint-v0")
    assert isinstance(env.unwrapped, QuadWaypointEnv)
    gym_check_env(env.unwrapped)
    sb3_check_env(QuadWaypointEnv(), warn=True, skip_render_check=True)
    sb3_check_env(QuadWaypointEnv(randomize=True), warn=True, skip_render_check=True)


def policy_episode(env, sim, theta, waypoint):
    obs, info = env.reset(seed=0, options={"waypoint": waypoint})
    states, rewards = [info["state"]], []
    terminated = truncated = False
    while not (terminated or truncated):
        u = sim.policy_output(theta, info["state"], waypoint)
        obs, r, terminated, truncated, info = env.step(u / env.command_limit)
        states.append(info["state"])
        rewards.append(r)
    return np.array(states), np.array(rewards), terminated, truncated


def test_episode_matches_cli_rollout_and_reward_sums_to_cost(tmp_path, hygipo_binary):
    sim = hygipo.Simulator()  # f_R
    theta = sim.initial_parameters(3)
    policy_file = tmp_path / "policy.json"
    hygipo.save_policy(str(policy_file), theta)
    waypoint = (0.3, 0.8, 0.6)
    out = tmp_path / "rollout.csv"
    subprocess.run([hygipo_binary, "rollout", "--policy", str(policy_file), "--waypoint",
                    ",".join(map(str, waypoint)), "--system", "real", "--out", str(out)],
                   check=True)
    with open(out) as f:
        rows = list(csv.reader(f))[1:]
    cli_states = np.array([[float(v) for v in row[1:19]] for row in rows])
    env = QuadWaypointEnv()
    states, rewards, terminated, truncated = policy_episode(env, sim, theta, waypoint)
    assert terminated and not truncated and len(rewards) == 400
    assert states.shape == cli_states.shape == (401, 18)
    np.testing.assert_allclose(states, cli_states, rtol=0, atol=1e-12)
    cost = sim.evaluate(theta, np.array([waypoint]))["cost"][0]
    assert -rewards.sum() == pytest.approx(cost, rel=1e-12)


def test_truncated_end_signal():
    env = QuadWaypointEnv(end_signal="truncated")
    env.reset(seed=1)
    for t in range(400):
        _, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
    assert truncated and not terminated
    with pytest.raises(RuntimeError):
        env.step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize("randomize", [False, True])
def test_vector_env_equals_single_envs(randomize):
    n, seed = 3, 11
    vec = QuadWaypointVecEnv(n, randomize=randomize)
    vec.seed(seed)
    obs = vec.reset()
    singles = [QuadWaypointEnv(randomize=randomize) for _ in range(n)]
    single_obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.array(single_obs))
    rng = np.random.default_rng(0)
    for t in range(900):  # more than two episodes: exercises the autoreset
        actions = rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)
        obs, rewards, dones, infos = vec.step(actions)
        for i, e in enumerate(singles):
            o, r, terminated, truncated, info = e.step(actions[i])
            assert r == rewards[i] or np.float32(r) == rewards[i]
            assert dones[i] == (terminated or truncated)
            if dones[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] is False
                o, info = e.reset()
            np.testing.assert_array_equal(obs[i], o)
    if randomize:
        masses = {e._episode["mass_scale"] for e in singles}
        assert len(masses) == n and all(0.7 <= m <= 1.3 for m in masses)
