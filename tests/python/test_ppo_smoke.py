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
