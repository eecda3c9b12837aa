"""hygipo._core.solve_qp against closed-form solutions, and the diagnostics it reports."""
import numpy as np

from hygipo import _core


def test_box_qp_with_identity_hessian_is_the_clipped_minimiser():
    rng = np.random.default_rng(0)
    k = 40
    q = rng.uniform(-2.0, 2.0, k)
    P = np.eye(k)
    box_l, box_u = -np.ones(k), np.ones(k)
    no_rows = np.zeros((0, k))
    r = _core.solve_qp(P, q, no_rows, np.zeros(0), np.zeros(0), box_l, box_u)
    expected = np.clip(-q, -1.0, 1.0)
    assert r["status"] == "solved"
    assert r["failure"] == "none"
    np.testing.assert_allclose(r["x"], expected, atol=1e-12)
    assert r["active_bounds"] == int(np.sum(np.abs(q) > 1.0))
    assert r["active_rows"] == 0
    assert abs(r["objective"] - (0.5 * expected @ expected + q @ expected)) < 1e-12


def test_one_active_row_is_the_projection_onto_its_half_space():
    # min ½|x|² + qᵀx s.t. aᵀx ≤ 0 (box loose): x = −q − max(0, −aᵀq)/|a|² · a.
    rng = np.random.default_rng(1)
    k = 12
    a = rng.normal(size=k)
    q = -2.0 * a / np.linalg.norm(a) + 0.1 * rng.normal(size=k)  # −q points along a: row active
    r = _core.solve_qp(np.eye(k), q, a[None, :], np.array([-1e30]), np.array([0.0]),
                       -10 * np.ones(k), 10 * np.ones(k), [1], [1])
    expected = -q - max(0.0, -a @ q) / (a @ a) * a
    assert r["status"] == "solved"
    np.testing.assert_allclose(r["x"], expected, atol=1e-10)
    assert r["active_rows"] == 1
    assert r["active_bounds"] == 0
    assert r["block_phase_exit"] == "none"
    assert r["row_checks"] >= 1


def test_the_inverse_hessian_path_is_reported_and_gives_the_same_solution():
    # A dense, well-conditioned H and a box that cuts the largest ~15 % of the unconstrained
    # minimiser: the box pass takes range-space steps, through H⁻¹ with inverse_after 0 and
    # through products with L⁻¹ with inverse_after "inf".
    rng = np.random.default_rng(3)
    k = 120
    V = rng.uniform(-1.0, 1.0, (k, k))
    P = V.T @ V + 0.1 * np.eye(k)
    q = rng.uniform(-5.0, 5.0, k)
    z_u = -np.linalg.solve(P, q)
    radius = np.sort(np.abs(z_u))[int(0.85 * k)]
    box_l, box_u = -radius * np.ones(k), radius * np.ones(k)
    no_rows = np.zeros((0, k))
    with_inverse = _core.solve_qp(P, q, no_rows, np.zeros(0), np.zeros(0), box_l, box_u,
                                  settings_json='{"inverse_after": 0}')
    without = _core.solve_qp(P, q, no_rows, np.zeros(0), np.zeros(0), box_l, box_u,
                             settings_json='{"inverse_after": "inf"}')
    assert with_inverse["status"] == without["status"] == "solved"
    assert with_inverse["used_box_pass"] and with_inverse["used_inverse"] is True
    assert without["used_inverse"] is False
    np.testing.assert_allclose(with_inverse["x"], without["x"], atol=1e-10)
    # KKT of the box QP: the gradient vanishes on the free variables and points outward at a bound.
    x = with_inverse["x"]
    grad = P @ x + q
    free = (x > box_l + 1e-12) & (x < box_u - 1e-12)
    assert np.abs(grad[free]).max() < 1e-8
    assert np.all(grad[x >= box_u - 1e-12] <= 1e-8) and np.all(grad[x <= box_l + 1e-12] >= -1e-8)
