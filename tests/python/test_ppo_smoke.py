"""Smoke run of the PPO harness: a few thousand SB3 PPO steps on the native VecEnv, a snapshot,
its evaluation on HyGIPO's test waypoints, and resuming from the snapshot."""
import json

from hygipo import ppo


def test_ppo_harness_trains_evaluates_and_resumes(tmp_path):
    out = tmp_path / "ppo"
    prog = ppo.run("robust", 0, str(out), [5], n_envs=2)
    snap = prog["snapshots"][0]
    assert snap["timesteps"] == 2048 and snap["samples"] == 5
    assert len(snap["terminal_distance_per_waypoint"]) == 50
    assert 0 < snap["terminal_distance"]["mean"] < 5
    prog = ppo.run("robust", 0, str(out), [5, 10], n_envs=2)  # resumes from model_5.zip
    assert [s["timesteps"] for s in prog["snapshots"]] == [2048, 4096]
    saved = json.loads((out / "robust_seed0" / "progress.json").read_text())
    assert saved["snapshots"][1]["samples"] == 10


def test_ppo_ablation_setting_is_recorded_and_a_mismatched_resume_is_refused(tmp_path):
    import math

    import pytest

    out = tmp_path / "ppo"
    prog = ppo.run("ideal", 1, str(out), [5], n_envs=2, log_std_init=math.log(0.5))
    assert prog["log_std_init"] == math.log(0.5)
    with pytest.raises(ValueError, match="other settings"):
        ppo.run("ideal", 1, str(out), [5, 10], n_envs=2)  # the spec's σ on an ablation run
