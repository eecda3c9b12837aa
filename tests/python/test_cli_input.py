"""Hostile command-line and file input (issue 10 #1, #4, #6-#9, #11): every bad value is exit
2 with one line naming the flag or file, the value or key, and the allowed range or fix — no
crash, no internal error, no clamping or wrap-around, no output left behind."""
import json
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def run(binary, *args, stdin=None):
    return subprocess.run([binary, *map(str, args)], input=stdin, capture_output=True, text=True,
                          timeout=120)


def expect_refused(proc, *fragments):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    message = proc.stderr.strip()
    assert "\n" not in message and message.startswith("hygipo: error: "), message
    assert "internal error" not in message
    for f in fragments:
        assert f in message, (f, message)


def policy_doc(layers=(21, 32, 32, 3), theta=None):
    n = sum(o * (i + 1) for i, o in zip(layers[:-1], layers[1:]))
    return {"format": "hygipo-policy", "version": 1, "layers": list(layers), "activation": "tanh",
            "reference_inputs": [0, 1, 2], "theta": [0.01] * n if theta is None else theta}


@pytest.fixture
def policy(tmp_path):
    p = tmp_path / "policy.json"
    p.write_text(json.dumps(policy_doc()))
    return p


@pytest.mark.parametrize("waypoint", ["nan,0.5,0.8", "0.5,inf,0.8", "0.5,0.5,-inf", "x,0.5,0.8",
                                      "0.5,0.5", "0.5,0.5,0.8,1"])
def test_rollout_waypoint_must_be_three_finite_numbers(hygipo_binary, policy, tmp_path, waypoint):
    out = tmp_path / "traj.csv"
    expect_refused(run(hygipo_binary, "rollout", "--policy", policy, "--waypoint", waypoint,
                       "--out", out), "--waypoint")
    assert not out.exists()


def test_rollout_with_a_good_waypoint_still_works(hygipo_binary, policy, tmp_path):
    out = tmp_path / "traj.csv"
    proc = run(hygipo_binary, "rollout", "--policy", policy, "--waypoint", "0.5,0.5,0.8",
               "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "nan" not in out.read_text()


@pytest.mark.parametrize("flag,value,allowed", [
    ("--seed", "2000000000", "[0, 1073741824]"),
    ("--seed", "1073741825", "[0, 1073741824]"),
    ("--seed", "99999999999999999999", "[0, 1073741824]"),
    ("--seed", "-1", "[0, 1073741824]"),
    ("--trials", "1001", "[1, 1000]"),
    ("--trials", "0", "[1, 1000]"),
    ("--threads", "0", "[1, 1024]"),
    ("--updates", "100001", "[0, 100000]"),
    ("--stop-after-updates", "x", "[0, 100000]"),
])
def test_train_flags_are_range_checked_with_short_messages(hygipo_binary, paper_config, tmp_path,
                                                            flag, value, allowed):
    out = tmp_path / "run"
    proc = run(hygipo_binary, "train", "--config", paper_config, "--out", out, flag, value)
    expect_refused(proc, flag, value, allowed)
    assert len(proc.stderr) < 200, proc.stderr  # not CLI11's ~310-digit range
    assert "Could not convert" not in proc.stderr
    assert not out.exists()


def test_the_cli_seed_range_is_the_config_readers(hygipo_binary, tmp_path):
    # What --seed accepts, experiment.seed must accept too (so --resume can re-read config.json).
    for seed, ok in ((1 << 30, True), ((1 << 30) + 1, False)):
        cfg = tmp_path / f"c{seed}.json"
        cfg.write_text(json.dumps({"experiment": {"seed": seed}}))
        proc = run(hygipo_binary, "serve", "--config", cfg, stdin="")
        assert (proc.returncode == 0) == ok, proc.stderr


def test_export_of_overflowing_layers_exits_two(hygipo_binary, tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(policy_doc(layers=(21, 32, 3), theta=[]) |
                            {"layers": [2147483647] * 5 + [4]}))
    expect_refused(run(hygipo_binary, "export", "--policy", p, "--out", tmp_path),
                   str(p), "parameters")
    assert not (tmp_path / "hygipo_policy.c").exists()


def test_policy_layers_that_would_wrap_are_refused(hygipo_binary, tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(policy_doc() | {"layers": [4294967317, 32, 32, 3]}))
    expect_refused(run(hygipo_binary, "export", "--policy", p, "--out", tmp_path),
                   str(p), "4294967317")


@pytest.mark.parametrize("text,fragment", [
    ('{"experiment": {"trials": 1e999}}', "1e999"),
    ('{"experiment": {"trials": -7, "trials": 5}}', '"experiment.trials" appears twice'),
    ('{"experiment": {"trials": 5}, "experiment": {"seed": 1}}', '"experiment" appears twice'),
])
def test_config_numbers_and_duplicate_keys(hygipo_binary, tmp_path, text, fragment):
    cfg, out = tmp_path / "c.json", tmp_path / "run"
    cfg.write_text(text)
    expect_refused(run(hygipo_binary, "train", "--config", cfg, "--out", out), str(cfg), fragment)
    assert not out.exists()


def test_policy_number_overflow_and_duplicate_keys(hygipo_binary, tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(policy_doc()).replace('"theta": [0.01', '"theta": [1e999'))
    expect_refused(run(hygipo_binary, "export", "--policy", p, "--out", tmp_path), str(p), "1e999")
    p.write_text(json.dumps(policy_doc()).replace('"version": 1', '"version": 1, "version": 1'))
    expect_refused(run(hygipo_binary, "export", "--policy", p, "--out", tmp_path), str(p),
                   '"version" appears twice')


def serve_replies(binary, requests):
    proc = run(binary, "serve", stdin="".join(r + "\n" for r in requests))
    assert proc.returncode == 0, proc.stderr
    return [json.loads(line) for line in proc.stdout.splitlines()]


def rollout_request(**changes):
    x0 = [0, 0, 0.5, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]
    req = {"protocol": "hygipo-rollout", "version": 1, "id": 1, "policy": policy_doc(),
           "start_state": x0, "reference": [0.5, 0.5, 0.8] + [0] * 15, "horizon": 5, "seed": 1}
    return json.dumps(req | changes)


def test_serve_refuses_integers_that_would_wrap(hygipo_binary):
    replies = serve_replies(hygipo_binary, [
        rollout_request(horizon=2**32 + 5),           # was flown as horizon 5
        rollout_request(horizon=10**7),
        rollout_request(version=2**32 + 1),           # was read as version 1
        rollout_request(seed=-1),
        rollout_request(horizon=5)])
    assert "horizon" in replies[0]["error"] and "4294967301" in replies[0]["error"]
    assert "horizon" in replies[1]["error"]
    assert "version" in replies[2]["error"]
    assert "seed" in replies[3]["error"]
    assert len(replies[4]["states"]) == 6


def test_serve_refuses_duplicate_keys_and_overflowing_numbers(hygipo_binary):
    replies = serve_replies(hygipo_binary, [
        rollout_request()[:-1] + ', "horizon": 7}',
        '{"protocol": "hygipo-rollout", "version": 1, "id": 3, "horizon": 1e999}'])
    assert '"horizon" appears twice' in replies[0]["error"]
    assert "1e999" in replies[1]["error"]
