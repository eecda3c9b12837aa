"""The paper's stack as a reference for one whole HyGIPO update (issue 13 #3), timed in the same
run as hygipo's update on the same batch:

    PYTHONPATH=python .venv/bin/python bench/paper_stack.py [--config configs/paper_sim.json]
        [--threads 2] [--qp-solver osqp|proxqp] [--osqp-eps 1e-3] [--osqp-time-limit 300]
        [--proxqp-eps 1e-9]

1. hygipo: `Simulator.update` flies a batch of B rollouts on f_R with θ₀ (trial 0's initial
   policy) and runs one learner update (the CLI's code) with `--threads` threads; it returns
   the batch, the phase times and the first attempt's QP. Timed twice: by a new learner (a
   run's first update, which also allocates and first touches its workspace) and by a warm one
   (`warm=True`: as every later update of a run; the same QP, checked).
2. Reference, on that batch: CasADi Jacobians of f_A (hygipo.quadcopter_casadi, the expression
   the C++ template follows) and of the MLP (a CasADi expression of the same network), the
   lifted recursion in NumPy, the QP of docs/algorithm.md §2 assembled in NumPy, and OSQP
   for it — the tools the paper's authors used. NumPy's BLAS gets the same thread count.
   The reference's H, g, C and bounds are compared with hygipo's (they must be the same QP);
   its objective is compared with hygipo's. `--qp-solver proxqp` solves the reference's
   QP with ProxQP dense instead (bench/peer_qp.py's settings, the fastest peer there; its
   absolute tolerance --proxqp-eps, 1e-9 to match hygipo's objective, ProxQP's own default
   1e-5): the paper's stack with the strongest QP solver we measured in place of OSQP, which
   does not finish these dense QPs.

Only the first attempt is compared (hygipo's phase times without its trust-region check and
re-optimizations; the reference has none). Prints a table and writes --json if given.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _threads(n: int) -> None:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)


def mlp_casadi(layers, n_state, ref_inputs):
    """u = h([x, ref[ref_inputs]]; θ) as CasADi SX Functions h, ∂h/∂x, ∂h/∂θ; θ flat in
    PyTorch order (W row-major out × in, then b, per layer), tanh hidden layers, linear output."""
    import casadi as cs

    k = sum(layers[i + 1] * (layers[i] + 1) for i in range(len(layers) - 1))
    x, ref, th = cs.SX.sym("x", n_state), cs.SX.sym("ref", n_state), cs.SX.sym("theta", k)
    a = cs.vertcat(x, *[ref[i] for i in ref_inputs])
    off = 0
    for l in range(len(layers) - 1):
        n_in, n_out = layers[l], layers[l + 1]
        W = cs.reshape(th[off:off + n_out * n_in], n_in, n_out).T  # row-major out × in
        off += n_out * n_in
        b = th[off:off + n_out]
        off += n_out
        a = cs.mtimes(W, a) + b
        if l < len(layers) - 2:
            a = cs.tanh(a)
    jac = cs.Function("h_jac", [x, ref, th], [a, cs.jacobian(a, x), cs.jacobian(a, th)])
    return jac, k


def reference_qp_solve(H, g, C, lo, hi, lower, upper, solver_name, eps, time_limit):
    """The reference's QP solve: (z or None, seconds, status, iterations)."""
    import numpy as np
    import scipy.sparse as sp

    if solver_name == "proxqp":
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from peer_qp import solve_proxqp
        z, seconds, status = solve_proxqp({"P": H, "q": g, "C": C, "l": lo, "u": hi,
                                           "box_l": lower, "box_u": upper}, eps)
        return z, seconds, status, -1
    import osqp
    t0 = time.perf_counter()
    k = g.size
    A = sp.vstack([sp.csc_matrix(C), sp.identity(k, format="csc")]).tocsc()
    l = np.concatenate([lo, lower])
    u = np.concatenate([hi, upper])
    solver = osqp.OSQP()
    solver.setup(P=sp.triu(sp.csc_matrix(H)).tocsc(), q=g, A=A, l=l, u=u, eps_abs=eps,
                 eps_rel=eps, max_iter=1000000, time_limit=time_limit, verbose=False)
    res = solver.solve()
    return res.x, time.perf_counter() - t0, res.info.status, int(res.info.iter)


def reference_update(problem, states, outputs, refs, qp_hygipo, solver_name, eps, time_limit):
    import casadi as cs
    import numpy as np

    from hygipo.quadcopter_casadi import quadcopter_function

    t_all = time.perf_counter()
    # Symbolic set-up (once per program in the paper's stack; timed separately).
    t0 = time.perf_counter()
    f = quadcopter_function(problem["params"])
    xs, us = cs.SX.sym("x", 18), cs.SX.sym("u", 3)
    fx = f(xs, us)
    f_jac = cs.Function("f_jac", [xs, us], [fx, cs.jacobian(fx, xs), cs.jacobian(fx, us)])
    pol = problem["policy_layers"]
    h_jac, k = mlp_casadi(pol, 18, problem["reference_inputs"])
    setup = time.perf_counter() - t0

    task = problem["task"]
    w_run = np.asarray(task["running_weight"], float)
    w_term = np.asarray(task["terminal_weight"], float)
    lo_state = np.asarray(task["state_lower"], float)
    hi_state = np.asarray(task["state_upper"], float)
    cost_idx = np.flatnonzero((w_run > 0) | (w_term > 0))
    con_idx = np.flatnonzero(np.isfinite(lo_state) | np.isfinite(hi_state))
    theta = problem["theta"]
    B = len(states)
    N = outputs[0].shape[0]

    t_lin = t_rec = 0.0
    J_blocks, r_blocks, C_blocks, lo_blocks, hi_blocks = [], [], [], [], []
    for b in range(B):
        X, U, ref = states[b], outputs[b], refs[b]
        M = np.zeros((18, k))
        Jc = np.empty((N * len(cost_idx), k))
        rc = np.empty(N * len(cost_idx))
        Cs = np.empty((N * len(con_idx), k))
        for t in range(N):
            a0 = time.perf_counter()
            _, hx, hth = h_jac(X[t], ref, theta)
            _, Fx, Fu = f_jac(X[t], U[t])
            hx, hth, Fx, Fu = (np.asarray(m) for m in (hx, hth, Fx, Fu))
            a1 = time.perf_counter()
            Nth = hth + hx @ M if t > 0 else hth
            M = Fu @ Nth + (Fx @ M if t > 0 else 0.0)
            w = w_term if t == N - 1 else w_run
            sw = np.sqrt(w[cost_idx])
            Jc[t * len(cost_idx):(t + 1) * len(cost_idx)] = sw[:, None] * M[cost_idx]
            rc[t * len(cost_idx):(t + 1) * len(cost_idx)] = sw * (X[t + 1, cost_idx] - ref[cost_idx])
            Cs[t * len(con_idx):(t + 1) * len(con_idx)] = M[con_idx]
            t_lin += a1 - a0
            t_rec += time.perf_counter() - a1
        meas = X[1:, con_idx].reshape(-1)
        lo = np.minimum(np.tile(lo_state[con_idx], N), meas) - meas
        hi = np.maximum(np.tile(hi_state[con_idx], N), meas) - meas
        J_blocks.append(Jc)
        r_blocks.append(rc)
        C_blocks.append(Cs)
        lo_blocks.append(lo)
        hi_blocks.append(hi)

    t0 = time.perf_counter()
    H = np.zeros((k, k))
    g = np.zeros(k)
    for J, r in zip(J_blocks, r_blocks):
        H += (2.0 / B) * (J.T @ J)
        g += (2.0 / B) * (J.T @ r)
    H[np.diag_indices(k)] += problem["step_regularization"] * np.mean(np.diag(H))
    C = np.vstack(C_blocks)
    lo, hi = np.concatenate(lo_blocks), np.concatenate(hi_blocks)
    t_build = time.perf_counter() - t0

    # The same QP as hygipo's? (They are built from the same batch, in different orders.)
    def rel(a, b):
        return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
    agreement = {"H": rel(H, qp_hygipo["H"]), "g": rel(g, qp_hygipo["g"]),
                 "C": rel(C, qp_hygipo["C"]), "lo": rel(lo, qp_hygipo["lo"]),
                 "hi": rel(hi, qp_hygipo["hi"])}

    z, t_qp, qp_status, qp_iterations = reference_qp_solve(
        H, g, C, lo, hi, qp_hygipo["lower"], qp_hygipo["upper"], solver_name, eps, time_limit)
    obj = float(0.5 * z @ (qp_hygipo["H"] @ z) + qp_hygipo["g"] @ z) if z is not None else float("nan")
    viol = float(max(np.max(np.maximum(qp_hygipo["lo"] - qp_hygipo["C"] @ z, 0)),
                     np.max(np.maximum(qp_hygipo["C"] @ z - qp_hygipo["hi"], 0)),
                     np.max(np.maximum(qp_hygipo["lower"] - z, 0)),
                     np.max(np.maximum(z - qp_hygipo["upper"], 0)))) if z is not None else float("nan")
    return {"symbolic_setup": setup, "jacobians": t_lin, "lifted": t_rec, "qp_build": t_build,
            "qp_solver": solver_name, "qp_solve": t_qp,
            "total_without_setup": time.perf_counter() - t_all - setup,
            "qp_status": qp_status, "qp_iterations": qp_iterations,
            "objective": obj, "max_violation": viol, "agreement": agreement}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/paper_sim.json")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--qp-solver", choices=("osqp", "proxqp"), default="osqp",
                    help="the reference's QP solver (osqp: the paper's; proxqp: ProxQP dense)")
    ap.add_argument("--osqp-eps", type=float, default=1e-3, help="OSQP eps_abs = eps_rel")
    ap.add_argument("--osqp-time-limit", type=float, default=300.0, help="s")
    ap.add_argument("--proxqp-eps", type=float, default=1e-9, help="ProxQP eps_abs (eps_rel 0)")
    ap.add_argument("--seed", type=int, default=0, help="trial seed of θ₀ and the waypoints")
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args(argv)
    if a.threads < 1:
        ap.error("--threads must be >= 1")
    _threads(a.threads)
    import numpy as np

    import hygipo
    from hygipo import _core

    prob = hygipo.quadcopter_problem(a.config)
    sim = _core.Simulator(prob["params"]["real_mass_scale"], prob["params"]["real_inertia_scale"], a.config)
    cfg = json.load(open(a.config))
    theta = sim.initial_parameters(a.seed)
    B = int(cfg["experiment"]["batch_size"])
    box = sim.waypoint_box
    rng = np.random.default_rng(a.seed)
    waypoints = box[0] + (box[1] - box[0]) * rng.random((B, 3))

    def first_attempt(update):
        p, q = update["seconds"], update["qp"]
        return (p["linearization"] + p["lifted"] + p["qp_build"] + q["setup_seconds"]
                + q["solve_seconds"])

    t0 = time.perf_counter()
    hy = sim.update(theta, waypoints, a.threads)
    hy_wall = time.perf_counter() - t0
    qp = hy["qp"]
    s = hy["seconds"]
    hy_first = first_attempt(hy)
    # The same update by a warm learner (as every update of a run after its first), on the same
    # batch (f_R is deterministic here): the same QP, checked below.
    warm = sim.update(theta, waypoints, a.threads, warm=True)
    if warm["qp"]["objective"] != qp["objective"]:
        raise SystemExit("the warm learner's QP differs from the new learner's")
    sw, hy_first_warm = warm["seconds"], first_attempt(warm)

    refs = [np.concatenate([w, np.eye(3).reshape(-1), np.zeros(6)]) for w in waypoints]
    problem = {"params": prob["params"], "task": prob["task"], "theta": theta,
               "policy_layers": [21] + list(cfg.get("policy", {}).get("hidden_layers", [32, 32])) + [3],
               "reference_inputs": [0, 1, 2],
               "step_regularization": float(cfg["learner"]["step_regularization"])}
    eps = a.osqp_eps if a.qp_solver == "osqp" else a.proxqp_eps
    ref = reference_update(problem, hy["states"], hy["outputs"], refs, qp, a.qp_solver, eps,
                           a.osqp_time_limit)
    rel_obj = abs(ref["objective"] - qp["objective"]) / abs(qp["objective"])
    out = {"config": a.config, "threads": a.threads, "parameters": int(theta.size),
           "batch": B, "hygipo": {"first_attempt_seconds": hy_first, "phases": s,
                                  "qp_setup": qp["setup_seconds"], "qp_solve": qp["solve_seconds"],
                                  "objective": qp["objective"], "wall_with_rollouts": hy_wall},
           "hygipo_warm_learner": {"first_attempt_seconds": hy_first_warm, "phases": sw,
                                   "qp_setup": warm["qp"]["setup_seconds"],
                                   "qp_solve": warm["qp"]["solve_seconds"]},
           "reference": ref, "relative_objective_difference": rel_obj,
           "ratio_first_attempt": ref["total_without_setup"] / hy_first,
           "ratio_first_attempt_warm_learner": ref["total_without_setup"] / hy_first_warm}
    print(f"same QP: max relative differences {ref['agreement']}")
    wq = warm["qp"]
    print("| phase | hygipo, new learner [s] | hygipo, warm learner [s] | paper stack [s] |\n"
          "|---|---|---|---|")
    for name, key, ref_key in (("Jacobians of f_A and h", "linearization", "jacobians"),
                               ("lifted recursion", "lifted", "lifted"),
                               ("QP build", "qp_build", "qp_build")):
        print(f"| {name} | {s[key]:.3f} | {sw[key]:.3f} | {ref[ref_key]:.3f} |")
    print(f"| QP solve (first radius) | {qp['setup_seconds'] + qp['solve_seconds']:.3f} | "
          f"{wq['setup_seconds'] + wq['solve_seconds']:.3f} | "
          f"{ref['qp_solve']:.3f} ({a.qp_solver} {ref['qp_status']}"
          + (f", {ref['qp_iterations']} it." if a.qp_solver == "osqp" else "")
          + f", eps {eps:g}) |")
    print(f"| total | {hy_first:.3f} | {hy_first_warm:.3f} | {ref['total_without_setup']:.3f} |")
    print(f"ratio {out['ratio_first_attempt']:.1f}x (warm learner "
          f"{out['ratio_first_attempt_warm_learner']:.1f}x); "
          f"objective: hygipo {qp['objective']:.9g}, "
          f"reference {ref['objective']:.9g} (rel. diff {rel_obj:.2e}, "
          f"max violation {ref['max_violation']:.2e}); "
          f"CasADi symbolic set-up {ref['symbolic_setup']:.2f} s (not counted)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
