"""hygipo.sweep: grid expansion, and a small sweep through a local Ray (two tiny HyGIPO
trainings and one failing job): each job in its own directory, the failure reported without
stopping the others, finished jobs skipped on rerun."""
import json
import sys

import pytest

from hygipo import sweep


def test_expand_grid_into_jobs(paper_config):
    spec = {"jobs": [
        {"kind": "hygipo", "name": "h", "config": paper_config, "seeds": [0, 1], "trials": 1,
         "set": ["experiment.updates=1"], "grid": {"learner.step_regularization": [1, 3]}},
        {"kind": "ppo", "name": "p", "variants": ["ideal", "robust"], "seeds": [0],
         "budgets": "5", "preset": "tuned", "grid": {"learning_rate": [0.001]}},
        {"kind": "command", "name": "c", "cmd": ["{python}", "-c", "pass", "{out}"]}]}
    jobs = sweep.expand(spec, python="PY", hygipo="HG")
    ids = [j["id"] for j in jobs]
    assert ids == ["h-seed0-step_regularization1", "h-seed1-step_regularization1",
                   "h-seed0-step_regularization3", "h-seed1-step_regularization3",
                   "p-ideal-seed0-learning_rate0.001", "p-robust-seed0-learning_rate0.001", "c"]
    h = jobs[2]["cmd"]
    assert h[:2] == ["HG", "train"] and h[h.index("--seed") + 1] == "0"
    assert "learner.step_regularization=3" in h and "experiment.updates=1" in h
    p = jobs[5]["cmd"]
    assert p[:3] == ["PY", "-m", "hygipo.ppo"] and p[p.index("--variant") + 1] == "robust"
    assert p[p.index("--learning-rate") + 1] == "0.001" and "tuned" in p
    assert jobs[6]["cmd"] == ["PY", "-c", "pass", "{out}"]
    with pytest.raises(ValueError, match="duplicate"):
        sweep.expand({"jobs": [spec["jobs"][2], spec["jobs"][2]]})
    with pytest.raises(ValueError, match="unknown PPO option"):
        sweep.expand({"jobs": [{"kind": "ppo", "name": "p", "grid": {"epochs": [3]}}]})


def test_two_job_sweep_through_local_ray(tmp_path, paper_config, hygipo_binary):
    import ray  # python/requirements.txt; a missing Ray fails the test, not skips it
    spec = {"jobs": [
        {"kind": "hygipo", "name": "tiny", "config": paper_config, "seeds": [0, 1], "trials": 1,
         "threads": 1, "set": ["experiment.updates=1", "experiment.test_waypoints=2"]},
        {"kind": "command", "name": "broken",
         "cmd": ["{python}", "-c", "import sys; print('failing on purpose'); sys.exit(3)"]}]}
    jobs = sweep.expand(spec, python=sys.executable, hygipo=hygipo_binary)
    out = tmp_path / "sweep"
    lines = []
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = sweep.run_sweep(jobs, str(out), echo=lines.append)
        assert sorted(res["done"]) == ["tiny-seed0", "tiny-seed1"]
        assert res["failed"] == ["broken"] and res["skipped"] == []
        for seed in (0, 1):
            job_dir = out / f"tiny-seed{seed}"
            summary = json.loads((job_dir / "run" / "summary.json").read_text())
            assert summary["trials"] == 1 and summary["seeds"] == [seed]
            assert json.loads((job_dir / "status.json").read_text())["status"] == "done"
        broken = json.loads((out / "broken" / "status.json").read_text())
        assert broken["status"] == "failed" and broken["returncode"] == 3
        assert "failing on purpose" in (out / "broken" / "log.txt").read_text()
        assert any("FAILED broken" in line for line in lines)
        assert any(line.startswith("[sweep] 3/3") for line in lines)  # progress
        # rerun: the finished jobs are skipped, the failed one is tried again
        res = sweep.run_sweep(jobs, str(out), echo=lines.append)
        assert sorted(res["skipped"]) == ["tiny-seed0", "tiny-seed1"]
        assert res["failed"] == ["broken"] and res["done"] == []
    finally:
        ray.shutdown()
    assert not ray.is_initialized()
