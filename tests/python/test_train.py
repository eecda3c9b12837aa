"""hygipo.train runs the CLI's code path: the same files, bitwise, at the same --threads."""
import json
import subprocess

import numpy as np
import pytest

import hygipo

SMALL = ["experiment.trials=1", "experiment.updates=2", "experiment.test_waypoints=4"]


def test_python_train_equals_cli_bitwise(tmp_path, hygipo_binary, paper_config):
    cli_out = tmp_path / "cli"
    cmd = [hygipo_binary, "train", "--config", paper_config, "--out", str(cli_out), "--quiet",
           "--no-plots", "--threads", "2", "--seed", "7"]
    for o in SMALL:
        cmd += ["--set", o]
    subprocess.run(cmd, check=True)
    res = hygipo.train(paper_config, str(tmp_path / "py"), seed=7, threads=2, overrides=SMALL)
    for name in ["trial_0/final_policy.json", "trial_0/metrics.csv", "trial_0/test_trajectories.csv"]:
        a = (cli_out / name).read_bytes()
        b = (tmp_path / "py" / name).read_bytes()
        if name.endswith("metrics.csv"):  # timing columns differ; compare everything else
            a, b = strip_timing(a), strip_timing(b)
        assert a == b, name
    cli_summary = json.loads((cli_out / "summary.json").read_text())
    for d in (cli_summary, res["summary"]):
        d.pop("wall_seconds_this_process")
    assert cli_summary == res["summary"]
    assert res["metrics"][0][-1]["samples"] == "8"
    np.testing.assert_array_equal(res["final_policies"][0],
                                  hygipo.load_policy(str(cli_out / "trial_0/final_policy.json")))


def strip_timing(text: bytes) -> list:
    lines = [line.split(",") for line in text.decode().splitlines()]
    keep = [i for i, h in enumerate(lines[0]) if not h.endswith("_seconds")]
    return [[row[i] for i in keep] for row in lines]


def test_train_accepts_a_dict_and_reports_bad_input(tmp_path, paper_config):
    with open(paper_config) as f:
        cfg = json.load(f)
    cfg["experiment"].update({"trials": 1, "updates": 1, "test_waypoints": 2})
    res = hygipo.train(cfg, str(tmp_path / "d"))
    assert res["summary"]["trials"] == 1
    cfg["experiment"]["trails"] = 3
    with pytest.raises(hygipo.InputError, match="experiment.trails"):
        hygipo.train(cfg, str(tmp_path / "e"))
    with pytest.raises(hygipo.InputError, match="already exists"):
        hygipo.train(paper_config, str(tmp_path / "d"))


def test_simulator_update_returns_the_qp_it_solved(paper_config):
    """Simulator.update (the reference benchmarks' entry): the returned QP's solution satisfies
    its bounds and rows, its objective is ½zᵀHz + gᵀz, and an accepted first attempt moved θ by z."""
    from hygipo import _core

    sim = _core.Simulator(1.2, 0.8, paper_config)
    theta = sim.initial_parameters(0)
    waypoints = np.array([[0.5, 0.5, 0.6], [0.2, 0.8, 0.3], [0.9, 0.1, 1.0], [0.4, 0.4, 0.4]])
    r = sim.update(theta, waypoints, 1)
    qp = r["qp"]
    z, H, g, C = qp["z"], qp["H"], qp["g"], qp["C"]
    assert qp["status"] == "solved" and len(r["states"]) == 4 and r["states"][0].shape == (401, 18)
    np.testing.assert_allclose(H, H.T, rtol=0, atol=0)
    assert abs(0.5 * z @ H @ z + g @ z - qp["objective"]) <= 1e-9 * abs(qp["objective"])
    assert np.all(z >= qp["lower"] - 1e-12) and np.all(z <= qp["upper"] + 1e-12)
    Cz = C @ z
    assert np.all(Cz >= qp["lo"] - 1e-6) and np.all(Cz <= qp["hi"] + 1e-6)
    if r["outcome"] == "accepted" and r["attempts"] == 1:
        np.testing.assert_allclose(r["theta"] - theta, z, rtol=0, atol=1e-14)
    # A warm learner (one update run first, its radius restored) solves the same QP bit for bit.
    w = sim.update(theta, waypoints, 1, warm=True)
    for key in ("H", "g", "C", "lo", "hi", "z"):
        np.testing.assert_array_equal(w["qp"][key], qp[key])
    assert w["qp"]["objective"] == qp["objective"]
    np.testing.assert_array_equal(w["theta"], r["theta"])
    with pytest.raises(Exception, match="B × 3"):
        sim.update(theta, np.zeros((4, 2)), 1)


def test_concurrent_trials_is_passed_through_and_checked(tmp_path, paper_config):
    one = hygipo.train(paper_config, str(tmp_path / "one"), seed=3, trials=2, threads=2,
                       overrides=SMALL, concurrent_trials=1)
    two = hygipo.train(paper_config, str(tmp_path / "two"), seed=3, trials=2, threads=2,
                       overrides=SMALL, concurrent_trials=2)
    assert len(one["final_policies"]) == 2
    for a, b in zip(one["final_policies"], two["final_policies"]):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(hygipo.InputError, match="concurrent trials -1"):
        hygipo.train(paper_config, str(tmp_path / "bad"), overrides=SMALL, concurrent_trials=-1)
