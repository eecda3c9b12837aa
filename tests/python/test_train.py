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
