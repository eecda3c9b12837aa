"""The quadcopter benchmark's nominal model f_A written in CasADi (benchmark spec §1–2), for
the consistency check of the public API against the native C++ model
(quadcopter/include/hygipo/quadcopter/dynamics.hpp).

The expression follows the C++ template operation by operation: the same products, sums in the
same order and the same branches (strict comparisons, as ``if`` in the C++), so that values
agree to roundoff and the Jacobians (CasADi's symbolic AD here, forward-mode duals there) follow
the same active branch of every clamp.

State x ∈ R^18 = [p_W (3), R_WB (9, row-major), v_W (3), ω_B (3)], world frame z up, R maps body
to world, ω is the body rate; input u = v_cmd,W (m/s). Units SI.

    params = hygipo.quadcopter_problem("configs/paper_sim.json")["params"]
    f = quadcopter_function(params)          # casadi.Function (x, u) -> x_next
    model = hygipo.casadi_model(f, name="quad")
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

__all__ = ["quadcopter_function", "quadcopter_model", "benchmark_training", "mellinger",
           "rigid_body_derivative"]


def _dot3(a: Sequence, b: Sequence):
    """a·b of 3-vectors, summed left to right: (a0 b0 + a1 b1) + a2 b2."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Sequence, b: Sequence) -> list:
    """a × b (right-handed), component formulas as in the C++ ``cross``."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _rotation(x) -> list:
    """R_WB as nested rows from the row-major entries x[3:12]."""
    return [[x[3 + 3 * i + j] for j in range(3)] for i in range(3)]


def _clip_above(cs, value, limit):
    """``if value > limit: value = limit`` (derivative of the active branch)."""
    return cs.if_else(value > limit, limit, value)


def _clip_below(cs, value, limit):
    """``if value < limit: value = limit``."""
    return cs.if_else(value < limit, limit, value)


def mellinger(p: Mapping[str, Any], x, u):
    """Mellinger law with a velocity command (spec §2): (thrust F_T in N along body z, body
    torque τ in N m) at state x under command u; held over the step."""
    import casadi as cs

    R = _rotation(x)
    v, w = [x[12 + i] for i in range(3)], [x[15 + i] for i in range(3)]
    mg = p["controller_mass"] * p["gravity"]
    lim = p["command_limit"]
    # F_des = K_v ⊙ (clamp(v_cmd) − v) + m_c g e3, then F_des,z ≥ f_min m_c g.
    F_des = []
    for i in range(3):
        cmd = _clip_below(cs, _clip_above(cs, u[i], lim), -lim)
        F_des.append(p["kv"][i] * (cmd - v[i]))
    F_des[2] = F_des[2] + mg
    F_des[2] = _clip_below(cs, F_des[2], p["min_vertical_force_factor"] * mg)
    f_max = p["max_thrust_factor"] * mg
    if p.get("vertical_first", False):
        # |F_des| > F_max: keep F_z (at most F_max), shorten F_h to √(F_max² − F_z²).
        saturated = _dot3(F_des, F_des) > f_max * f_max
        vertical_only = F_des[2] >= f_max
        h_max = cs.sqrt(cs.fmax(f_max * f_max - F_des[2] * F_des[2], 0.0))
        h = cs.sqrt(F_des[0] * F_des[0] + F_des[1] * F_des[1])
        scale = cs.if_else(vertical_only, 0.0, h_max / cs.fmax(h, 1e-300))
        F_des = [cs.if_else(saturated, F_des[0] * scale, F_des[0]),
                 cs.if_else(saturated, F_des[1] * scale, F_des[1]),
                 cs.if_else(saturated, cs.fmin(F_des[2], f_max), F_des[2])]
    # F_T = clamp(F_des · R e3, 0, F_max).
    z_body = [R[0][2], R[1][2], R[2][2]]
    thrust = _dot3(F_des, z_body)
    thrust = _clip_below(cs, thrust, 0.0)
    thrust = _clip_above(cs, thrust, f_max)
    # Desired attitude, yaw 0: z_d = F_des/|F_des|, y_d = (z_d × e_x)/|·|, x_d = y_d × z_d.
    nz = cs.sqrt(_dot3(F_des, F_des))
    z_d = [F_des[i] / nz for i in range(3)]
    y_d = _cross(z_d, [1.0, 0.0, 0.0])
    ny = cs.sqrt(_dot3(y_d, y_d))
    y_d = [y_d[i] / ny for i in range(3)]
    x_d = _cross(y_d, z_d)
    Rd = [[x_d[i], y_d[i], z_d[i]] for i in range(3)]  # columns x_d, y_d, z_d
    # E = R_dᵀ R − Rᵀ R_d; e_R = ½ vee(E), vee(S) = (S_21, S_02, S_10).
    def E(a, b):
        rdt_r = _dot3([Rd[k][a] for k in range(3)], [R[k][b] for k in range(3)])
        rt_rd = _dot3([R[k][a] for k in range(3)], [Rd[k][b] for k in range(3)])
        return rdt_r - rt_rd
    e_R = [0.5 * E(2, 1), 0.5 * E(0, 2), 0.5 * E(1, 0)]
    torque = [-p["kr"][i] * e_R[i] - p["kw"][i] * w[i] for i in range(3)]
    return thrust, torque


def rigid_body_derivative(p: Mapping[str, Any], x, thrust, torque) -> list:
    """ẋ of eq. (11) under a held wrench: ṗ = v, Ṙ = R ω^×, v̇ = (F_T/m) R e3 − g e3,
    ω̇ = J⁻¹(τ − ω × Jω) with J = diag(inertia)."""
    R = _rotation(x)
    v, w = [x[12 + i] for i in range(3)], [x[15 + i] for i in range(3)]
    W = [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]  # ω^×
    dx = list(v)
    for i in range(3):
        for j in range(3):
            dx.append(_dot3(R[i], [W[k][j] for k in range(3)]))
    a = thrust / p["mass"]
    dv = [a * R[i][2] for i in range(3)]
    dv[2] = dv[2] - p["gravity"]
    dx += dv
    J = p["inertia"]
    gyro = _cross(w, [J[0] * w[0], J[1] * w[1], J[2] * w[2]])
    dx += [(torque[i] - gyro[i]) / J[i] for i in range(3)]
    return dx


def _rk4_step(p: Mapping[str, Any], x: list, u) -> list:
    """One 200 Hz step: wrench from x, held; classical RK4 over dt."""
    thrust, torque = mellinger(p, x, u)
    h = p["dt"]
    k1 = rigid_body_derivative(p, x, thrust, torque)
    k2 = rigid_body_derivative(p, [x[i] + (0.5 * h) * k1[i] for i in range(18)], thrust, torque)
    k3 = rigid_body_derivative(p, [x[i] + (0.5 * h) * k2[i] for i in range(18)], thrust, torque)
    k4 = rigid_body_derivative(p, [x[i] + h * k3[i] for i in range(18)], thrust, torque)
    return [x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(18)]


def quadcopter_function(params: Mapping[str, Any], *, mass_scale: float = 1.0,
                        inertia_scale: float = 1.0, name: str = "quad_fa"):
    """f as a CasADi SX Function (x (18), u (3)) → x_next (18): ``command_substeps`` RK4 steps
    with the command held. ``params`` as ``hygipo.quadcopter_problem(...)["params"]``;
    ``mass_scale``/``inertia_scale`` scale the rigid body (not the controller's m_c), e.g. with
    params["real_mass_scale"] for f_R."""
    import casadi as cs

    p = dict(params)
    p["mass"] = p["mass"] * mass_scale
    p["inertia"] = [float(j) * inertia_scale for j in p["inertia"]]
    p["kv"], p["kr"], p["kw"] = ([float(g) for g in p[k]] for k in ("kv", "kr", "kw"))
    x, u = cs.SX.sym("x", 18), cs.SX.sym("u", 3)
    y = [x[i] for i in range(18)]
    for _ in range(int(p.get("command_substeps", 1))):
        y = _rk4_step(p, y, u)
    return cs.Function(name, [x, u], [cs.vertcat(*y)], ["x", "u"], ["x_next"])


def quadcopter_model(params: Mapping[str, Any], **kw):
    """``hygipo.casadi_model`` of ``quadcopter_function(params)``; keyword arguments of
    casadi_model (name, build_dir, compiler, flags) pass through."""
    from .system import casadi_model

    kw.setdefault("name", "quad_fa")
    return casadi_model(quadcopter_function(params, name=kw["name"]), **kw)


def benchmark_training(problem: Mapping[str, Any]) -> tuple:
    """(task, train_system keyword arguments) of ``hygipo.quadcopter_problem(config)``: the
    benchmark's task, samplers, learner and trial settings, for
    ``train_system(nominal, problem["policy"], problem["real"], task, out, **kwargs)``."""
    import json

    from .system import Task

    t = problem["task"]
    task = Task(horizon=t["horizon"], initial_state=t["initial_state"],
                running_weight=t["running_weight"], terminal_weight=t["terminal_weight"],
                training_references=problem["training_references"],
                test_references=problem["test_references"],
                state_lower=t["state_lower"], state_upper=t["state_upper"],
                input_lower=t["input_lower"], input_upper=t["input_upper"])
    tr = problem["trial"]
    kwargs = dict(learner=json.loads(problem["learner_json"]), updates=tr["updates"],
                  batch_size=tr["batch_size"], sample_budget=tr["sample_budget"],
                  test_count=tr["test_count"],
                  max_consecutive_failures=tr["max_consecutive_failures"], seed=tr["seed"],
                  step_seconds=problem["step_seconds"])
    return task, kwargs
