"""The Python API for a user's own system (hygipo.system, docs/your_system.md)."""
import json
import os
import sys

import numpy as np
import pytest

import hygipo
from hygipo import _core

casadi = pytest.importorskip("casadi")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "examples", "reacher"))

DT = 0.1
A = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1.0]])
B = np.array([[0, 0], [0, 0], [DT, 0], [0, DT]])
A_REAL = A.copy()
A_REAL[2, 2] = A_REAL[3, 3] = 0.97  # drag the nominal model lacks
B_REAL = 1.3 * B                    # and a stronger actuator


def task(**kw):
    args = dict(horizon=30, initial_state=np.zeros(4), running_weight=[1, 1, 0, 0],
                terminal_weight=[10, 10, 1, 1],
                training_references=(np.array([-1, -1, 0, 0.0]), np.array([1, 1, 0, 0.0])),
                input_lower=[-2, -2], input_upper=[2, 2])
    args.update(kw)
    return hygipo.Task(**args)


def policy():
    return hygipo.mlp_policy(4, 2, (8, 8), reference_inputs=[0, 1])


def real():
    return hygipo.model_system(_core.LinearModel(A_REAL, B_REAL))


def casadi_linear(build_dir):
    x, u = casadi.SX.sym("x", 4), casadi.SX.sym("u", 2)
    f = casadi.Function("f", [x, u], [casadi.mtimes(A, x) + casadi.mtimes(B, u)])
    return hygipo.casadi_model(f, name="linear_test", build_dir=build_dir)


def train(model, out, real_system=None, **kw):
    args = dict(updates=3, test_count=5, threads=1, learner={"trust_region": {"initial_radius": 0.05}})
    args.update(kw)
    return hygipo.train_system(model, policy(), real_system or real(), task(), str(out), **args)


def test_casadi_and_python_models_give_the_native_linear_models_updates(tmp_path):
    native = train(_core.LinearModel(A, B), tmp_path / "native")
    generated = train(casadi_linear(tmp_path / "build"), tmp_path / "casadi")
    python = train(hygipo.python_model(lambda x, u: A @ x + B @ u,
                                       lambda x, u: (A @ x + B @ u, A, B), 4, 2), tmp_path / "python")
    d = [e["terminal_distance"]["mean"] for e in native["summary"]["evaluations"]]
    assert d[-1] < 0.7 * d[0]
    for other in (generated, python):
        np.testing.assert_array_equal(other["final_policies"][0], native["final_policies"][0])
        assert [e["terminal_distance"] for e in other["summary"]["evaluations"]] == \
               [e["terminal_distance"] for e in native["summary"]["evaluations"]]
    assert python["threads"] == 1


def test_casadi_jacobians_match_finite_differences(tmp_path):
    import reacher
    model = reacher.nominal_model(gear=180.0, armature=1.0, build_dir=str(tmp_path))
    rng = np.random.default_rng(4)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2), rng.uniform(-0.2, 0.2, 2),
                            rng.uniform(-1, 1, 2)])
        u = rng.uniform(-0.9, 0.9, 2)  # inside the clamp, where f is smooth
        y, Ja, Jb = model.linearize(x, u)
        np.testing.assert_allclose(y, model.step(x, u), rtol=0, atol=1e-14)
        h = 1e-6
        fd_a = np.column_stack([(model.step(x + h * e, u) - model.step(x - h * e, u)) / (2 * h)
                                for e in np.eye(8)])
        fd_b = np.column_stack([(model.step(x, u + h * e) - model.step(x, u - h * e)) / (2 * h)
                                for e in np.eye(2)])
        np.testing.assert_allclose(Ja, fd_a, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(Jb, fd_b, rtol=1e-6, atol=1e-6)


def test_bad_definitions_are_refused_with_what_is_wrong(tmp_path):
    x, u = casadi.SX.sym("x", 4), casadi.SX.sym("u", 2)
    with pytest.raises(hygipo.InputError, match="expected f\\(x, u\\) -> x_next"):
        hygipo.casadi_model(casadi.Function("g", [x], [x]))
    with pytest.raises(hygipo.InputError, match="maps 4 states to 3"):
        hygipo.casadi_model(casadi.Function("g", [x, u], [x[0:3]]))
    wrong_b = hygipo.python_model(lambda x, u: A @ x + B @ u, lambda x, u: (A @ x + B @ u, A, B.T), 4, 2)
    with pytest.raises(hygipo.InputError, match=r"\(B = ∂f/∂u\) has shape \(2, 4\), expected \(4, 2\)"):
        train(wrong_b, tmp_path / "b")

    def short_rollout(policy, x0, ref, horizon):
        return np.zeros((horizon, 4)), np.zeros((horizon, 2))
    with pytest.raises(hygipo.InputError, match=r"states .* has shape \(30, 4\), expected \(31, 4\)"):
        train(_core.LinearModel(A, B), tmp_path / "r", real_system=short_rollout)
    with pytest.raises(hygipo.InputError, match="running_weight has shape"):
        hygipo.train_system(_core.LinearModel(A, B), policy(), real(), task(running_weight=[1, 1]),
                            str(tmp_path / "w"))
    with pytest.raises(hygipo.InputError, match="unknown key trust_region.radius"):
        train(_core.LinearModel(A, B), tmp_path / "l", learner={"trust_region": {"radius": 1}})
    with pytest.raises(hygipo.InputError, match="policy maps"):
        hygipo.train_system(_core.LinearModel(A, B), hygipo.mlp_policy(4, 3, (4,)), real(), task(),
                            str(tmp_path / "p"))


def test_rollout_failures_are_counted_and_other_exceptions_stop(tmp_path):
    sim = real()
    calls = {"n": 0}

    def flaky(policy, x0, ref, horizon, seed):
        calls["n"] += 1
        if calls["n"] in (7, 8):  # two rollouts of the first batch (after 5 test rollouts)
            raise hygipo.RolloutFailed("motor driver timeout")
        states, inputs = [x0], []
        for _ in range(horizon):
            ut = policy(states[-1], ref)
            inputs.append(ut)
            states.append(A_REAL @ states[-1] + B_REAL @ np.clip(ut, -1e9, 1e9))
        return np.array(states), np.array(inputs)
    r = train(_core.LinearModel(A, B), tmp_path / "f", real_system=flaky)
    assert r["metrics"][0][1]["batch_failed"] == "2"
    assert "motor driver timeout" in r["metrics"][0][1]["delivery_failure"]
    del sim

    def broken(policy, x0, ref, horizon):
        raise ZeroDivisionError("user bug")
    with pytest.raises(ZeroDivisionError):
        train(_core.LinearModel(A, B), tmp_path / "z", real_system=broken)


def test_resume_continues_bitwise_and_refuses_another_problem(tmp_path):
    full = train(_core.LinearModel(A, B), tmp_path / "full", updates=4)

    class Interrupt(Exception):
        pass

    def stop_after_two(trial, update, distance):
        if update == 2:
            raise Interrupt()
    with pytest.raises(Interrupt):
        train(_core.LinearModel(A, B), tmp_path / "cut", updates=4, on_evaluation=stop_after_two)
    state = json.loads((tmp_path / "cut" / "trial_0" / "checkpoint.json").read_text())
    assert state["completed_updates"] == 2
    # A different problem is refused, naming what differs …
    with pytest.raises(hygipo.InputError, match="trial.updates"):
        train(_core.LinearModel(A, B), tmp_path / "cut", updates=5, resume=True)
    # … a new run into the same directory is refused …
    with pytest.raises(hygipo.InputError, match="not empty"):
        train(_core.LinearModel(A, B), tmp_path / "cut", updates=4)
    # … and the same problem continues to the uninterrupted result, bitwise.
    resumed = train(_core.LinearModel(A, B), tmp_path / "cut", updates=4, resume=True)
    np.testing.assert_array_equal(resumed["final_policies"][0], full["final_policies"][0])
    assert resumed["summary"]["evaluations"] == full["summary"]["evaluations"]


def test_sample_budget_ends_the_trial_and_is_part_of_the_problem(tmp_path):
    # Without the realized check, a budget of 12 rollouts is 3 updates of 4, bitwise.
    by_updates = train(_core.LinearModel(A, B), tmp_path / "u", updates=3)
    by_budget = train(_core.LinearModel(A, B), tmp_path / "b", updates=1000, sample_budget=12)
    np.testing.assert_array_equal(by_budget["final_policies"][0], by_updates["final_policies"][0])
    assert [int(r["samples"]) for r in by_budget["metrics"][0]] == [0, 4, 8, 12]
    assert by_budget["summary"]["protocol"]["sample_budget"] == 12
    with pytest.raises(hygipo.InputError, match="trial.sample_budget"):
        train(_core.LinearModel(A, B), tmp_path / "b", updates=1000, sample_budget=16, resume=True)
    with pytest.raises(hygipo.InputError, match="sample_budget must be 0"):
        train(_core.LinearModel(A, B), tmp_path / "small", sample_budget=3)


def test_short_reacher_training_lowers_the_cost(tmp_path):
    pytest.importorskip("mujoco")
    import reacher
    r = reacher.train(str(tmp_path / "reacher"), updates=3, test_count=8, quiet=True)
    ev = r["summary"]["evaluations"]
    assert ev[-1]["test_cost"]["mean"] < ev[0]["test_cost"]["mean"]
    assert len(r["episodes"]) == 4 * 8 + 3 * reacher.BATCH_SIZE
    assert all(np.isfinite(e["return"]) for e in r["episodes"])
