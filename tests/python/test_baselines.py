"""Classical P-law and nominal-only baselines (hygipo.baselines)."""
import json

import numpy as np
import pytest

import hygipo
from hygipo import baselines
from hygipo.envs import QuadWaypointEnv


def test_p_law_batch_equals_the_env_and_is_clipped():
    wp = np.array([0.9, 0.2, 1.0])
    k = 3.0
    batch = baselines.p_law_rollouts(k, wp[None], 1.2, 0.8)
    env = QuadWaypointEnv()  # f_R
    obs, info = env.reset(seed=0, options={"waypoint": wp})
    total, done, states = 0.0, False, [info["state"]]
    while not done:
        v = np.clip(k * (wp - info["state"][:3]), -2, 2)
        obs, r, te, tr, info = env.step(v / env.command_limit)
        total += r
        states.append(info["state"])
        done = te or tr
    assert batch["cost"][0] == pytest.approx(-total, rel=1e-12)
    np.testing.assert_allclose(batch["states"][0], np.array(states), atol=1e-12)
    # a huge gain saturates at the clamp: the same flight as a slightly smaller huge gain
    a = baselines.p_law_rollouts(1e6, wp[None], 1.2, 0.8)["states"][0]
    b = baselines.p_law_rollouts(1e7, wp[None], 1.2, 0.8)["states"][0]
    np.testing.assert_allclose(a[:20], b[:20], atol=1e-12)


def test_classical_tunes_k_on_f_a_and_reports_f_r(tmp_path):
    r = baselines.classical(str(tmp_path), trials=2, gains=(0.3, 3.0), tune_waypoints=10)
    assert r["k"] == 3.0 and r["real_samples"] == 0
    assert [t["k"] for t in r["tuning"]] == [0.3, 3.0]
    assert r["tuning"][1]["cost"] < r["tuning"][0]["cost"]
    # the reported numbers are the f_R flights to trial s's test waypoints
    wps = hygipo.Simulator().test_waypoints(1, 50)
    d = baselines.p_law_rollouts(3.0, wps, 1.2, 0.8)["terminal_distance"].mean()
    assert r["per_trial"][1]["terminal_distance"] == pytest.approx(d)
    d_fa = baselines.p_law_rollouts(3.0, wps, 1.0, 1.0)["terminal_distance"].mean()
    assert d != pytest.approx(d_fa)
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["terminal_distance"]["mean"] == pytest.approx(
        np.mean([t["terminal_distance"] for t in r["per_trial"]]))
    by_distance = baselines.classical(str(tmp_path / "td"), trials=1, gains=(0.3, 2.0, 3.0),
                                      tune_waypoints=10, criterion="terminal_distance")
    best = min(by_distance["tuning"], key=lambda t: t["terminal_distance"])
    assert by_distance["k"] == best["k"] and by_distance["criterion"] == "terminal_distance"
    with pytest.raises(ValueError, match="tuning"):
        baselines.classical(str(tmp_path), trials=2, tune_seed=1)


def test_nominal_only_trains_on_f_a_and_flies_on_f_r(tmp_path):
    r = baselines.nominal_only(str(tmp_path), updates=1, trials=1, seed=2, threads=1,
                               extra_overrides=("experiment.test_waypoints=2",))
    cfg = json.loads((tmp_path / "train" / "config.json").read_text())
    assert cfg["real"]["mass_scale"] == 1 and cfg["real"]["inertia_scale"] == 1
    assert r["nominal_rollouts_per_trial"] == [4] and r["real_samples"] == 0
    theta = hygipo.load_policy(str(tmp_path / "train" / "trial_0" / "final_policy.json"))
    real = hygipo.Simulator()  # f_R
    ev = real.evaluate(theta, real.test_waypoints(2, 50))
    assert r["per_trial"][0]["trial_seed"] == 2
    assert r["per_trial"][0]["terminal_distance"] == pytest.approx(np.mean(ev["terminal_distance"]))
    nominal = hygipo.Simulator(1.0, 1.0).evaluate(theta, real.test_waypoints(2, 50))
    assert np.mean(nominal["terminal_distance"]) != pytest.approx(np.mean(ev["terminal_distance"]))
    again = baselines.nominal_only(str(tmp_path), updates=1, trials=1, seed=2, threads=1)
    assert again["per_trial"] == r["per_trial"]  # finished training reused


def test_report_ratios_use_the_strongest_baseline_at_each_budget():
    from hygipo import report
    hygipo_summary = {"final_terminal_distance": {"mean": 0.02, "std": 0.004}, "trials": 5}
    classical = {"k": 3.0, "per_trial": [{"terminal_distance": 0.05}, {"terminal_distance": 0.07}]}
    faithful = {"Robust PPO": {100: [(0, 2.0, 1), (1, 1.0, 1)], 10000: [(0, 0.8, 1)]},
                "Ideal PPO": {}}
    tuned = {"Robust PPO": {}, "Ideal PPO": {100: [(0, 0.5, 1)], 1000: [(0, 0.03, 1), (1, 0.05, 1)]}}
    rows = report.rows(hygipo_summary, faithful, tuned, None, classical, None)
    text = report.markdown(rows)
    assert "| 0.060 ± 0.010 (2) |" in text  # classical, 0 real samples
    assert "1.500 ± 0.500 (2)" in text and "not run yet" in text
    r = report.ratios(rows)
    assert "classical" in r[0] and "3.00× closer" in r[0]  # 100: classical 0.06 beats PPO 0.5
    assert "Ideal PPO, tuned" in r[1] and "2.00× closer" in r[1]  # 1000: tuned 0.04 beats 0.06
    assert "Ideal PPO, tuned" in r[2]  # 10000: the 1000-sample tuned run still the strongest
