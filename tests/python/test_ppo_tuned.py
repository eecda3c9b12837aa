"""The PPO harness's tuned settings: presets, VecNormalize statistics saved with every snapshot,
frozen at evaluation and restored on resume, and refused resumes with other settings."""
import json
import pickle

import numpy as np
import pytest

from hygipo import ppo


def test_presets_keep_the_spec_default_and_validate():
    assert ppo.settings_for()["gamma"] == 0.99 and ppo.settings_for()["normalize"] == "none"
    assert ppo.settings_for()["learning_rate"] == 1e-3 and ppo.settings_for()["gae_lambda"] == 0.95
    t = ppo.settings_for("tuned")
    assert t["preset"] == "tuned" and t["normalize"] == "obs+reward" and t["gamma"] > 0.99
    assert ppo.settings_for("tuned", learning_rate=3e-4)["learning_rate"] == 3e-4
    with pytest.raises(ValueError, match="normalize"):
        ppo.settings_for(normalize="sometimes")
    with pytest.raises(ValueError, match="preset"):
        ppo.settings_for("best")
    with pytest.raises(ValueError, match="gamma"):
        ppo.settings_for(gamma=1.5)


def test_normalized_run_saves_freezes_and_restores_statistics(tmp_path):
    out = tmp_path / "ppo"
    run_dir = out / "ideal_seed3"
    prog = ppo.run("ideal", 3, str(out), [5], n_envs=2, preset="tuned", learning_rate=3e-4,
                   test_waypoints=3)
    assert prog["settings"]["gamma"] == ppo.PRESETS["tuned"]["gamma"]
    assert prog["settings"]["learning_rate"] == 3e-4
    stats5 = run_dir / "vecnormalize_5.pkl"
    assert stats5.exists()
    model, norm = ppo.load_snapshot(str(run_dir), 5)
    assert norm is not None and not norm.training
    count, mean = norm.obs_rms.count, norm.obs_rms.mean.copy()
    assert count > 2048  # the 2048 training steps (plus resets) updated the statistics
    wps = np.array([[0.5, 0.5, 0.6], [0.2, 0.9, 0.3]])
    first = ppo.evaluate(model, wps, norm)
    again = ppo.evaluate(model, wps, norm)
    assert first["terminal_distance_per_waypoint"] == again["terminal_distance_per_waypoint"]
    assert norm.obs_rms.count == count and np.array_equal(norm.obs_rms.mean, mean)  # frozen
    raw = ppo.evaluate(model, wps, None)  # the statistics matter to the policy
    assert raw["terminal_distance_per_waypoint"] != first["terminal_distance_per_waypoint"]
    # the recorded evaluation is that of the saved (frozen) snapshot
    saved_eval = ppo.evaluate(model, ppo.Simulator().test_waypoints(3, 50)[:3], norm)
    assert prog["snapshots"][0]["terminal_distance_per_waypoint"][:3] == pytest.approx(
        saved_eval["terminal_distance_per_waypoint"], abs=1e-12)

    prog = ppo.run("ideal", 3, str(out), [5, 10], n_envs=2, preset="tuned", learning_rate=3e-4,
                   test_waypoints=3)
    assert [s["timesteps"] for s in prog["snapshots"]] == [2048, 4096]
    with open(run_dir / "vecnormalize_10.pkl", "rb") as f:
        resumed = pickle.load(f)
    # restored on resume: the statistics continue from the snapshot's (count adds up)
    assert resumed.obs_rms.count == pytest.approx(count + 2048, abs=2)
    saved = json.loads((run_dir / "progress.json").read_text())
    assert saved["settings"]["normalize"] == "obs+reward"


def test_resume_with_other_settings_is_refused_with_the_difference(tmp_path):
    out = tmp_path / "ppo"
    ppo.run("robust", 4, str(out), [5], n_envs=2, preset="tuned", test_waypoints=2)
    with pytest.raises(ValueError, match=r"other settings.*gamma: saved 0\.999, requested 0\.99"):
        ppo.run("robust", 4, str(out), [5, 10], n_envs=2, test_waypoints=2)  # faithful preset
    with pytest.raises(ValueError, match="normalize"):
        ppo.run("robust", 4, str(out), [5, 10], n_envs=2, preset="tuned", normalize="obs",
                test_waypoints=2)
    with pytest.raises(ValueError, match="test_waypoints"):
        ppo.run("robust", 4, str(out), [5, 10], n_envs=2, preset="tuned")
    assert ppo.main(["--variant", "robust", "--seed", "4", "--out", str(out), "--budgets", "5,10",
                     "--n-envs", "2", "--gamma", "0.98", "--preset", "tuned"]) == 2  # CLI: exit 2
    assert not (out / "robust_seed4" / "model_10.zip").exists()


def test_faithful_snapshots_do_not_perturb_the_training(tmp_path):
    import torch
    a = ppo.run("ideal", 5, str(tmp_path / "a"), [5, 10], n_envs=2, test_waypoints=3)
    b = ppo.run("ideal", 5, str(tmp_path / "b"), [10], n_envs=2, test_waypoints=3)
    assert a["snapshots"][1]["terminal_distance_per_waypoint"] == \
        b["snapshots"][0]["terminal_distance_per_waypoint"]
    pa = ppo.load_snapshot(str(tmp_path / "a" / "ideal_seed5"), 10)[0].policy.state_dict()
    pb = ppo.load_snapshot(str(tmp_path / "b" / "ideal_seed5"), 10)[0].policy.state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_normalized_snapshots_do_not_perturb_the_training(tmp_path):
    """A normalized run evaluates each snapshot from its saved files (PPO.load re-seeds the
    global RNGs); the training must not depend on the snapshot schedule (--budgets)."""
    import random

    import torch
    torch.manual_seed(123)
    np.random.seed(123)
    random.seed(123)
    a = ppo.run("robust", 6, str(tmp_path / "a"), [5, 10, 15], n_envs=2, preset="tuned",
                test_waypoints=2)
    b = ppo.run("robust", 6, str(tmp_path / "b"), [15], n_envs=2, preset="tuned",
                test_waypoints=2)
    assert [s["timesteps"] for s in a["snapshots"]] == [2048, 4096, 6144]
    assert b["snapshots"][0]["timesteps"] == 6144
    pa = ppo.load_snapshot(str(tmp_path / "a" / "robust_seed6"), 15)[0].policy.state_dict()
    pb = ppo.load_snapshot(str(tmp_path / "b" / "robust_seed6"), 15)[0].policy.state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    na = ppo.load_snapshot(str(tmp_path / "a" / "robust_seed6"), 15)[1]
    nb = ppo.load_snapshot(str(tmp_path / "b" / "robust_seed6"), 15)[1]
    assert np.array_equal(na.obs_rms.mean, nb.obs_rms.mean)
    assert np.array_equal(na.ret_rms.var, nb.ret_rms.var)
    assert a["snapshots"][2]["terminal_distance_per_waypoint"] == \
        b["snapshots"][0]["terminal_distance_per_waypoint"]


def test_snapshot_evaluation_restores_the_global_rng_streams(tmp_path):
    import random

    import torch
    ppo.run("ideal", 7, str(tmp_path), [5], n_envs=2, preset="tuned", test_waypoints=1)
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    before = (torch.get_rng_state().clone(), np.random.get_state()[1].copy(), random.getstate())
    with ppo.preserved_rng_state():
        ppo.load_snapshot(str(tmp_path / "ideal_seed7"), 5)
        torch.rand(3), np.random.rand(3), random.random()
    assert torch.equal(torch.get_rng_state(), before[0])
    assert np.array_equal(np.random.get_state()[1], before[1])
    assert random.getstate() == before[2]


def test_tuning_winner_is_the_lowest_mean_1000_sample_distance_over_the_tuning_seeds(tmp_path):
    from hygipo import report

    def write(job, seed, lr, lam, dists):
        d = tmp_path / job / f"ideal_seed{seed}"
        d.mkdir(parents=True)
        settings = dict(ppo.settings_for("tuned", learning_rate=lr, gae_lambda=lam))
        snaps = [{"samples": b, "timesteps": 0,
                  "terminal_distance": {"mean": m, "std": 0.1}} for b, m in dists.items()]
        (d / "progress.json").write_text(json.dumps(
            {"variant": "ideal", "seed": seed, "settings": settings, "snapshots": snaps}))
        (tmp_path / job / "status.json").write_text(json.dumps({"wall_seconds": 12.0}))

    # lr 1e-3: best single seed (0.2) but worse mean (0.2 + 1.0) / 2 = 0.6
    write("a100", 100, 1e-3, 0.99, {100: 0.1, 1000: 0.2})
    write("a101", 101, 1e-3, 0.99, {100: 0.1, 1000: 1.0})
    # lr 3e-4: mean 0.5, the winner
    write("b100", 100, 3e-4, 0.99, {100: 2.0, 1000: 0.4})
    write("b101", 101, 3e-4, 0.99, {100: 2.0, 1000: 0.6})
    # λ 0.98: lowest at 1000 on seed 100 but not run to 1000 on seed 101: not eligible
    write("c100", 100, 3e-4, 0.98, {100: 0.1, 1000: 0.05})
    write("c101", 101, 3e-4, 0.98, {100: 0.1})
    points = report.tuning_points([str(tmp_path)])
    assert len(points) == 3
    win = report.tuning_winner(points, [100, 101])
    assert win["setting"]["learning_rate"] == 3e-4 and win["setting"]["gae_lambda"] == 0.99
    assert win["mean"][1000] == pytest.approx(0.5)
    assert report.tuning_winner(points, [100]) ["setting"]["gae_lambda"] == 0.98
    assert report.tuning_winner(points, [102]) is None
    text = report.tuning_markdown(points, winner=win)
    assert "**mean, lr 0.0003, λ 0.99**" in text and "not run" in text and "12 s" in text
