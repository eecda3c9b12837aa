"""Fast checks of the Reacher-v5 model-free baseline runner (hygipo.reacher_baselines)."""
import json

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")
pytest.importorskip("stable_baselines3")

from hygipo import reacher_baselines as rb  # noqa: E402


def test_evaluate_matches_hand_loop_and_observation_distance():
    """evaluate() = a hand-written loop; its final distance = |fingertip − target| in the obs."""
    seeds = [10_000, 10_001, 10_002]
    zero = lambda obs: np.zeros(2, dtype=np.float32)  # noqa: E731
    res = rb.evaluate(zero, seeds)
    env = gym.make("Reacher-v5")
    for i, s in enumerate(seeds):
        obs, _ = env.reset(seed=s)
        ret, done, n = 0.0, False, 0
        while not done:
            obs, r, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
            ret += r
            n += 1
            done = term or trunc
        assert n == 50 == res["lengths"][i]
        assert res["returns"][i] == pytest.approx(ret, abs=1e-12)
        # Reacher-v5's last two observation entries are (fingertip − target)_xy; z is equal.
        assert res["final_distances"][i] == pytest.approx(np.linalg.norm(obs[-2:]), abs=1e-6)
        assert res["final_distances"][i] == pytest.approx(-info["reward_dist"], abs=1e-12)
    assert res["return_mean"] == pytest.approx(np.mean(res["returns"]))
    assert res["final_distance_std"] == pytest.approx(np.std(res["final_distances"]))
    # a policy that moves the arm gives different numbers (the evaluation sees the policy)
    other = rb.evaluate(lambda obs: np.ones(2, dtype=np.float32), seeds)
    assert other["returns"] != res["returns"]


def test_evaluate_restores_global_rng():
    import torch
    np.random.seed(3)
    torch.manual_seed(3)
    expect_np, expect_t = np.random.rand(), torch.rand(1).item()
    np.random.seed(3)
    torch.manual_seed(3)
    rb.evaluate(lambda obs: (np.random.rand(2) - 0.5 + torch.rand(2).numpy() * 0).astype(np.float32),
                [10_000])
    assert np.random.rand() == expect_np and torch.rand(1).item() == expect_t


def test_tiny_sac_run_format_and_unperturbed_training(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert rb.main(["--algo", "sac", "--seed", "0", "--episodes", "0,2,4", "--out", str(a),
                    "--eval-episodes", "3", "--learning-starts", "100"]) == 0
    r = json.loads((a / "result.json").read_text())
    assert r["complete"] and r["env"] == "Reacher-v5" and r["variant"] == "sac-ls100"
    assert r["budgets_episodes"] == [0, 2, 4] and sorted(r["results"]) == ["0", "2", "4"]
    assert r["evaluation"]["reset_seeds"] == [10_000, 10_002]
    for e, v in r["results"].items():
        assert v["env_steps"] == 50 * int(e)
        assert len(v["returns"]) == len(v["final_distances"]) == 3 and v["lengths"] == [50] * 3
        assert v["return_mean"] == pytest.approx(np.mean(v["returns"]))
        assert all(0.0 <= d < 0.5 for d in v["final_distances"])
        assert all(ret < 0 for ret in v["returns"])
    assert r["results"]["0"]["gradient_updates"] == 0
    assert r["results"]["4"]["gradient_updates"] == 200 - 1 - 100
    assert r["hyperparameters"]["sb3_kwargs"]["learning_starts"] == 100
    assert "sac.yml" in r["hyperparameters"]["source"]
    # evaluating at 0 and 2 episodes must not change training: same policy at 4 episodes
    assert rb.main(["--algo", "sac", "--seed", "0", "--episodes", "4", "--out", str(b),
                    "--eval-episodes", "3", "--learning-starts", "100"]) == 0
    rb_ = json.loads((b / "result.json").read_text())
    assert rb_["results"]["4"]["returns"] == r["results"]["4"]["returns"]
    assert r["results"]["4"]["returns"] != r["results"]["0"]["returns"]  # it did learn something
    # summary table covers every budget
    md = rb.summary_markdown(str(tmp_path))
    assert md.count("| sac-ls100 |") == 3


def test_tiny_ppo_run_uses_zoo_reacher_entry(tmp_path):
    assert rb.main(["--algo", "ppo", "--seed", "1", "--episodes", "11", "--out", str(tmp_path),
                    "--eval-episodes", "2"]) == 0
    r = json.loads((tmp_path / "result.json").read_text())
    v = r["results"]["11"]
    assert v["env_steps"] == 550 and v["env_steps_used_by_updates"] == 512
    assert r["hyperparameters"]["sb3_kwargs"]["gamma"] == 0.9
    assert "Reacher-v2" in r["hyperparameters"]["source"]
    assert r["total_env_steps"] == 1024  # whole 512-step rollouts


def test_bad_arguments():
    with pytest.raises(ValueError):
        rb.run("ppo", 0, [1], "/nonexistent-never-written", learning_starts=5)
    with pytest.raises(ValueError):
        rb.run("sac", 10_000, [1], "/nonexistent-never-written")
