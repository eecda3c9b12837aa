"""crazyflow as the real system (python/hygipo/crazyflow_system.py, docs/crazyflow.md): the
adapter process over the external protocol, checked against hygipo's own policy code and
physics that must hold in any simulator; and a short training run through it."""
import csv
import json
import os
import subprocess

import numpy as np
import pytest

from hygipo import _core

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CF_PYTHON = os.path.join(ROOT, ".venv-crazyflow", "bin", "python")
CONFIG = os.path.join(ROOT, "configs", "crazyflow_sim.json")
HYGIPO = os.environ.get("HYGIPO_BINARY", os.path.join(ROOT, "build", "hygipo"))

if os.environ.get("HYGIPO_NO_CRAZYFLOW") == "1":
    pytest.skip("HYGIPO_NO_CRAZYFLOW=1: setup skipped crazyflow", allow_module_level=True)


@pytest.fixture(scope="module")
def adapter():
    assert os.path.exists(CF_PYTHON), ".venv-crazyflow is missing: run scripts/setup.sh"
    p = subprocess.Popen([CF_PYTHON, "-m", "hygipo.crazyflow_system", "--config", CONFIG],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    yield p
    p.stdin.write(json.dumps({"protocol": "hygipo-rollout", "version": 1, "type": "shutdown"}) + "\n")
    p.stdin.flush()
    assert p.wait(timeout=30) == 0  # exits on the learner's shutdown request


QUAD = _core.Simulator(1.0, 1.0, CONFIG)
START = np.asarray(QUAD.start_state)


def ask(adapter, rid, theta, start=START, waypoint=(0.5, 0.5, 0.6), horizon=400, **extra):
    ref = np.zeros(18)
    ref[:3] = waypoint
    req = {"protocol": "hygipo-rollout", "version": 1, "id": rid,
           "policy": {"format": "hygipo-policy", "version": 1, "layers": [21, 32, 32, 3],
                      "activation": "tanh", "theta": list(map(float, theta))},
           "start_state": list(map(float, start)), "reference": ref.tolist(),
           "horizon": horizon, "seed": 2**64 - 1, "command_limit": QUAD.command_limit}
    req.update(extra)
    adapter.stdin.write(json.dumps(req) + "\n")
    adapter.stdin.flush()
    line = adapter.stdout.readline()
    rep = json.loads(line)  # the first stdout line is a protocol line despite MuJoCo's prints
    assert rep["id"] == rid
    return rep


def test_flies_the_requested_policy_and_reports_its_raw_outputs(adapter):
    theta = QUAD.initial_parameters(0)
    rep = ask(adapter, 1, theta)
    assert "error" not in rep, rep.get("error")
    X, U = np.array(rep["states"], dtype=float), np.array(rep["inputs"], dtype=float)
    assert X.shape == (401, 18) and U.shape == (400, 3)
    assert np.array_equal(X[0], START)
    for t in (0, 1, 57, 399):  # the policy output at the measured state, before any clamp
        np.testing.assert_allclose(U[t], QUAD.policy_output(theta, X[t], [0.5, 0.5, 0.6]),
                                   rtol=0, atol=1e-12)
    R = X[:, 3:12].reshape(-1, 3, 3)
    assert np.abs(np.einsum("tji,tjk->tik", R, R) - np.eye(3)).max() < 1e-9
    assert np.all(np.isfinite(X))
    assert not np.allclose(X[-1, :3], X[0, :3], atol=0.05)  # it flew somewhere


def test_zero_policy_starts_in_equilibrium_and_sinks_symmetrically(adapter):
    # θ = 0 commands v = 0. The rotors start at the thrust that holds crazyflow's drone (its own
    # mass), so the first step barely accelerates; the onboard controller then asks for the
    # nominal m_c g < m g and the drone sinks straight down, never tilting.
    rep = ask(adapter, 2, np.zeros(1859))
    X = np.array(rep["states"], dtype=float)
    assert abs(X[1, 14]) < 1e-3          # v_z after 5 ms; 0.049 m/s if the rotors started at rest
    assert X[-1, 2] < X[0, 2] - 0.05     # sinks (m = 0.0328 kg > m_c = 0.027 kg)
    assert np.abs(X[:, [0, 1]]).max() < 1e-9 and np.abs(X[:, 15:]).max() < 1e-9


def test_flies_the_learners_controller_and_refuses_what_it_cannot_fly_as_asked(adapter):
    rep = ask(adapter, 3, np.zeros(1859), command_limit=QUAD.command_limit + 1)
    assert "command_limit" in rep["error"]
    assert "command period" in ask(adapter, 6, np.zeros(1859), command_period=0.02)["error"]
    # The learner's controller section (sent with every request) is the one that flies.
    controller = json.load(open(CONFIG))["controller"]
    theta = QUAD.initial_parameters(0)
    base = np.array(ask(adapter, 7, theta, controller=controller)["states"], dtype=float)
    softer = np.array(ask(adapter, 8, theta, controller=dict(controller, kv=[0.1, 0.1, 0.25]))
                      ["states"], dtype=float)
    again = np.array(ask(adapter, 9, theta, controller=controller)["states"], dtype=float)
    assert np.array_equal(base, again) and np.abs(base - softer).max() > 0.01
    assert "controller" in ask(adapter, 10, theta, controller=dict(controller, mass=-1))["error"]
    tilted = START.copy()
    tilted[3:12] = [1, 0, 0, 0, 0, -1, 0, 1, 0]  # 90° roll
    assert "hover" in ask(adapter, 4, np.zeros(1859), start=tilted)["error"]
    assert "policy" in ask(adapter, 5, np.zeros(10))["error"]  # θ does not fit the layers


@pytest.mark.parametrize("drone,control", [("cf21B_500", "force_torque"), ("cf2x_T350", "attitude")])
def test_other_models_and_control_modes_fly_through_the_same_adapter(drone, control):
    p = subprocess.Popen([CF_PYTHON, "-m", "hygipo.crazyflow_system", "--config", CONFIG,
                          "--drone", drone, "--control", control],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        theta = QUAD.initial_parameters(1)
        rep = ask(p, 1, theta, horizon=100)
        X, U = np.array(rep["states"], dtype=float), np.array(rep["inputs"], dtype=float)
        assert X.shape == (101, 18) and np.all(np.isfinite(X))
        np.testing.assert_allclose(U[50], QUAD.policy_output(theta, X[50], [0.5, 0.5, 0.6]),
                                   rtol=0, atol=1e-12)
        rest = np.array(ask(p, 2, np.zeros(1859), horizon=100)["states"], dtype=float)
        assert abs(rest[1, 14]) < 1e-3 and np.abs(rest[:, 15:]).max() < 1e-9
    finally:
        p.stdin.close()
        assert p.wait(timeout=30) == 0


def test_unknown_model_or_mode_is_a_clear_start_up_error():
    r = subprocess.run([CF_PYTHON, "-m", "hygipo.crazyflow_system", "--config", CONFIG,
                        "--drone", "cf9_nonexistent"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "cf9_nonexistent" in r.stderr and r.stdout == ""


def test_training_through_crazyflow_lowers_the_test_distance(tmp_path):
    out = tmp_path / "run"
    subprocess.run([HYGIPO, "train", "--config", CONFIG, "--out", str(out), "--no-plots",
                    "--set", "experiment.trials=1", "--set", "experiment.updates=3",
                    "--set", "experiment.test_waypoints=10"], check=True, cwd=ROOT, timeout=900)
    rows = list(csv.DictReader(open(out / "trial_0" / "metrics.csv")))
    dist = [float(r["terminal_distance_mean"]) for r in rows]
    assert len(dist) == 4 and all(np.isfinite(dist))
    # The config's realized check (2 of 4 re-flown): update 1 flies 4; a later update flies its 2
    # check rollouts, plus 2 new ones when the check passed; the last one only checks.
    flown = 4
    for r in rows[2:]:
        assert int(r["check_rollouts"]) == 2
        passed_and_learning = r["realized_check"] == "passed" and r["outcome"] != "final_check"
        flown += 2 + (2 if passed_and_learning else 0)
    assert rows[-1]["outcome"] == "final_check"
    assert int(rows[-1]["samples"]) == flown and int(rows[-1]["batch_failed"]) == 0
    assert dist[-1] < dist[0]
