"""The quadcopter benchmark through the public API (issue 11 item 4): f_A written in CasADi
(hygipo.quadcopter_casadi) against the native templated C++ model — values and Jacobians,
rollouts, and a short training through train_system."""
import os

import numpy as np
import pytest

import hygipo
from hygipo import _core

casadi = pytest.importorskip("casadi")
from hygipo import quadcopter_casadi as qc  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
CONFIG = os.path.join(ROOT, "configs", "paper_sim.json")
TOL = 1e-10


@pytest.fixture(scope="module")
def problem():
    return hygipo.quadcopter_problem(CONFIG)


@pytest.fixture(scope="module")
def casadi_fa(problem, tmp_path_factory):
    return qc.quadcopter_model(problem["params"], build_dir=str(tmp_path_factory.mktemp("quad")))


def rotation(rng, spread):
    """A random rotation matrix exp([r]^×), r ~ N(0, spread²) per axis (Rodrigues)."""
    r = rng.normal(0.0, spread, 3)
    a = np.linalg.norm(r)
    K = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]]) / a
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def random_state(rng, tilt):
    return np.concatenate([rng.uniform(-1, 1, 3), rotation(rng, tilt).ravel(),
                           rng.uniform(-1.5, 1.5, 3), rng.uniform(-4, 4, 3)])


def branches(p, x, u):
    """Which clamps of the controller (spec §2) are active at (x, u), evaluated in NumPy."""
    lim, mg = p["command_limit"], p["controller_mass"] * p["gravity"]
    cmd = np.clip(u, -lim, lim)
    F = np.asarray(p["kv"]) * (cmd - x[12:15])
    F[2] += mg
    fz_clamp = F[2] < p["min_vertical_force_factor"] * mg
    F[2] = max(F[2], p["min_vertical_force_factor"] * mg)
    thrust = F @ x[3:12].reshape(3, 3)[:, 2]
    return {"command": bool(np.any(np.abs(u) > lim)), "command_free": bool(np.all(np.abs(u) < lim)),
            "fz_min": bool(fz_clamp), "thrust_zero": bool(thrust < 0),
            "thrust_max": bool(thrust > p["max_thrust_factor"] * mg)}


def test_casadi_step_and_jacobians_equal_the_native_ad_ones(problem, casadi_fa):
    native, p = problem["nominal"], problem["params"]
    rng = np.random.default_rng(11)
    seen = dict.fromkeys(["command", "command_free", "fz_min", "thrust_zero", "thrust_max"], 0)
    worst = {"step": 0.0, "x_next": 0.0, "A": 0.0, "B": 0.0}
    for k in range(300):
        # Near hover, tilted, and upside down; commands inside and beyond the ±2 m/s clamp.
        x = random_state(rng, [0.2, 1.0, 3.0][k % 3])
        u = rng.uniform(-4.0, 4.0, 3) if k % 2 else rng.uniform(-1.9, 1.9, 3)
        for key, active in branches(p, x, u).items():
            seen[key] += active
        y_n, A_n, B_n = native.linearize(x, u)
        y_c, A_c, B_c = casadi_fa.linearize(x, u)
        worst["step"] = max(worst["step"], np.abs(native.step(x, u) - casadi_fa.step(x, u)).max())
        worst["x_next"] = max(worst["x_next"], np.abs(y_n - y_c).max())
        worst["A"] = max(worst["A"], np.abs(A_n - A_c).max())
        worst["B"] = max(worst["B"], np.abs(B_n - B_c).max())
        # Both follow the active branch: a clamped command component has no effect.
        for i in np.flatnonzero(np.abs(u) > p["command_limit"]):
            assert not B_n[:, i].any() and not B_c[:, i].any()
    print(f"\nmax |native − CasADi| over 300 (x, u): {worst}; active branches: {seen}")
    assert all(v < TOL for v in worst.values()), worst
    assert min(seen.values()) >= 10, f"every clamp branch must be exercised: {seen}"


def test_casadi_real_model_equals_the_native_real_model(problem, tmp_path):
    p = problem["params"]
    f_r = hygipo.casadi_model(qc.quadcopter_function(p, mass_scale=p["real_mass_scale"],
                                                     inertia_scale=p["real_inertia_scale"],
                                                     name="quad_fr"),
                              name="quad_fr", build_dir=str(tmp_path))
    rng = np.random.default_rng(12)
    diff = 0.0
    for _ in range(20):
        x, u = random_state(rng, 1.0), rng.uniform(-3, 3, 3)
        diff = max(diff, np.abs(f_r.step(x, u) - problem["real_model"].step(x, u)).max())
    print(f"\nf_R: max |native − CasADi| over 20 (x, u): {diff:.3e}")
    assert diff < TOL


def test_vertical_first_saturation_matches_the_native_model(tmp_path):
    # controller.vertical_first with a thrust limit that random commands reach: the CasADi
    # expression of the saturation (and its F_z ≥ F_max corner) against the native AD one.
    config = tmp_path / "vertical_first.json"
    config.write_text('{"controller": {"vertical_first": true, "max_thrust_factor": 1.45}}')
    problem = hygipo.quadcopter_problem(str(config))
    p = problem["params"]
    assert p["vertical_first"] is True
    f = qc.quadcopter_function(p)
    xs, us = casadi.SX.sym("x", 18), casadi.SX.sym("u", 3)
    y = f(xs, us)
    lin = casadi.Function("lin", [xs, us], [y, casadi.jacobian(y, xs), casadi.jacobian(y, us)])
    rng = np.random.default_rng(14)
    mg = p["controller_mass"] * p["gravity"]
    f_max = p["max_thrust_factor"] * mg
    saturated = vertical_only = 0
    diff = 0.0
    for k in range(200):
        x, u = random_state(rng, [0.2, 1.0][k % 2]), rng.uniform(-2.5, 2.5, 3)
        F = np.asarray(p["kv"]) * (np.clip(u, -2, 2) - x[12:15])
        F[2] = max(F[2] + mg, p["min_vertical_force_factor"] * mg)
        saturated += bool(F @ F > f_max ** 2)
        vertical_only += bool(F[2] >= f_max)
        ours = [np.array(casadi.densify(v)).reshape(s) for v, s in
                zip(lin(x, u), [(18,), (18, 18), (18, 3)])]
        diff = max(diff, *(np.abs(a - b).max() for a, b in
                           zip(problem["nominal"].linearize(x, u), ours)))
    print(f"\nvertical-first: max |native − CasADi| of (x_next, A, B): {diff:.3e}; "
          f"saturated {saturated}, vertical only {vertical_only} of 200")
    assert saturated >= 20 and vertical_only >= 5
    assert diff < TOL


def test_held_commands_over_substeps_match_the_native_held_input_model(tmp_path):
    # command_substeps = 4: f_A is 4 RK4 steps with the command held (native: HeldInputModel
    # composing the 200 Hz Jacobians; CasADi: the composed expression differentiated).
    config = tmp_path / "substeps.json"
    config.write_text('{"simulation": {"command_substeps": 4}}')
    problem = hygipo.quadcopter_problem(str(config))
    assert problem["params"]["command_substeps"] == 4
    # Evaluated by CasADi's own virtual machine: the generated C code of 4 substeps is ~1 MB
    # and takes the compiler ~30 s (the compiled path is tested above at 1 substep).
    f = qc.quadcopter_function(problem["params"])
    xs, us = casadi.SX.sym("x", 18), casadi.SX.sym("u", 3)
    y = f(xs, us)
    lin = casadi.Function("lin", [xs, us], [y, casadi.jacobian(y, xs), casadi.jacobian(y, us)])
    rng = np.random.default_rng(13)
    diff = 0.0
    for k in range(30):
        x, u = random_state(rng, [0.2, 1.0][k % 2]), rng.uniform(-3, 3, 3)
        ours = [np.array(casadi.densify(v)).reshape(s) for v, s in
                zip(lin(x, u), [(18,), (18, 18), (18, 3)])]
        diff = max(diff, *(np.abs(a - b).max() for a, b in
                           zip(problem["nominal"].linearize(x, u), ours)))
    print(f"\n4 substeps: max |native − CasADi| of (x_next, A, B): {diff:.3e}")
    assert diff < TOL


@pytest.mark.parametrize("bias", [None, [3.0, -2.5, 0.5], [2.5, 2.5, 3.0]])
def test_rollouts_of_a_fixed_policy_agree_over_the_horizon(problem, casadi_fa, bias):
    # bias: added to the output layer's bias b3 (the last 3 entries of θ), so that the commands
    # saturate the ±2 m/s clamp for most of the flight. (Not a large θ overall: with θ×3 the
    # closed loop is so sensitive that the native model alone, started 1e-15 m apart, ends
    # 1 m apart after 400 steps; such flights cannot agree to 1e-10 under any re-expression.)
    policy, t = problem["policy"], problem["task"]
    theta = policy.initial_parameters(3)
    if bias is not None:
        theta[-3:] += bias
    ref = np.zeros(18)
    ref[:3] = [0.8, 0.3, 0.9]
    native = _core.ModelRealSystem(problem["nominal"], 1e6)
    generated = _core.ModelRealSystem(casadi_fa, 1e6)
    xs_n, us_n = native.rollout(policy, theta, t["initial_state"], ref, t["horizon"])
    xs_c, us_c = generated.rollout(policy, theta, t["initial_state"], ref, t["horizon"])
    clamped = np.mean(np.abs(us_n) > problem["params"]["command_limit"])
    assert clamped > (0.5 if bias else -1)
    assert xs_n.shape == (t["horizon"] + 1, 18)
    diff = max(np.abs(xs_n - xs_c).max(), np.abs(us_n - us_c).max())
    print(f"\nb3 + {bias}: max |native − CasADi| over {t['horizon']} steps: {diff:.3e}; "
          f"commands beyond the clamp: {clamped:.0%}; "
          f"distance travelled {np.linalg.norm(xs_n[-1, :3] - xs_n[0, :3]):.2f} m")
    assert diff < TOL
    assert np.linalg.norm(xs_n[-1, :3] - xs_n[0, :3]) > 0.01  # the policy moved the quadcopter


def test_short_training_gives_the_same_learning_results(problem, casadi_fa, tmp_path):
    task, kwargs = qc.benchmark_training(problem)
    kwargs.update(updates=2, test_count=4, threads=1)
    # The models are compared to roundoff, so the cost Hessian is double here: the config's
    # float32 Hessian would round 1e-15 differences in M_θ to a float32 ulp now and then.
    kwargs["learner"]["hessian_precision"] = "double"
    runs = {name: hygipo.train_system(model, problem["policy"], problem["real"], task,
                                      str(tmp_path / name), **kwargs)
            for name, model in (("native", problem["nominal"]), ("casadi", casadi_fa))}
    # The CLI's own code path (hygipo train) on the same config: train_system with the native
    # model is that same experiment.
    cli = hygipo.train(CONFIG, str(tmp_path / "cli"), trials=1, updates=2, threads=1,
                       overrides=["experiment.test_waypoints=4", "learner.hessian_precision=double"])
    th_n, th_c = (runs[k]["final_policies"][0] for k in ("native", "casadi"))
    np.testing.assert_array_equal(cli["final_policies"][0], th_n)
    assert cli["summary"]["evaluations"] == runs["native"]["summary"]["evaluations"]
    th_0 = problem["policy"].initial_parameters(kwargs["seed"])
    assert np.abs(th_n - th_0).max() > 1e-3  # the updates moved θ
    d_theta = np.abs(th_n - th_c).max()
    m_n, m_c = runs["native"]["metrics"][0], runs["casadi"]["metrics"][0]
    assert len(m_n) == len(m_c) == 3
    discrete = ["update", "samples", "accepted", "reoptimizations", "qp_status", "batch_diverged",
                "test_diverged"]
    rel = 0.0
    for a, b in zip(m_n, m_c):
        assert [a[k] for k in discrete] == [b[k] for k in discrete]  # the same decisions
        for k in a:
            if k in discrete or k.endswith("_seconds") or a[k] in ("", "nan"):
                continue
            try:
                x, y = float(a[k]), float(b[k])
            except ValueError:  # a text column (e.g. the QP status)
                assert a[k] == b[k], k
                continue
            rel = max(rel, abs(x - y) / max(abs(x), 1e-300))
            if abs(x - y) > 1e-9 * max(abs(x), 1.0):
                print(f"update {a['update']}: {k} native {x!r} CasADi {y!r}")
    # The summary's per-evaluation means at full double precision (metrics.csv rounds to 10
    # significant digits).
    ev_n, ev_c = (runs[k]["summary"]["evaluations"] for k in ("native", "casadi"))
    rel_summary = 0.0
    for a, b in zip(ev_n, ev_c):
        for k in ("learning_cost", "test_cost", "terminal_distance"):
            if k in a:
                x, y = a[k]["mean"], b[k]["mean"]
                rel_summary = max(rel_summary, abs(x - y) / abs(x))
    print(f"\nsummary means: max relative difference {rel_summary:.3e}")
    assert rel_summary < 1e-11
    print(f"final θ: max |native − CasADi| = {d_theta:.3e} (|θ|∞ = {np.abs(th_n).max():.3f}); "
          f"metrics max relative difference {rel:.3e}")
    assert d_theta < 1e-11
    assert rel < 1e-9
