"""Solve exported update QPs with peer solvers and with hygipo's, and compare time and objective.

    build/hygipo train --config configs/paper_sim.json --out runs/qp --trials 1 --export-qp runs/qp/qps
    .venv/bin/python bench/peer_qp.py runs/qp/qps [--solvers hygipo,osqp,proxqp,clarabel,daqp]
                                                  [--limit N] [--json OUT]

Each QP directory (format in io/include/hygipo/qp_export.hpp and docs/benchmarks.md) holds
min ½xᵀPx + qᵀx s.t. l ≤ Cx ≤ u, box_l ≤ x ≤ box_u. Every solver gets the same data, is run
single-threaded where it has a setting for it, to tolerances tight enough that its objective
agrees with hygipo's exact active-set solution (relative difference reported), and is timed
in this process around its setup + solve (hygipo: factorization of P + solve, as in one
update attempt). The table lists per solver the median and max time and the worst relative
objective difference |f − f_hygipo| / max(1, |f_hygipo|).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import statistics
import sys
import time

import numpy as np


def load(d):
    z = {k: np.load(os.path.join(d, k + ".npy")) for k in ("P", "q", "C", "l", "u", "box_l", "box_u")}
    with open(os.path.join(d, "meta.json")) as f:
        z["meta"] = json.load(f)
    return z


def objective(qp, x):
    return float(0.5 * x @ qp["P"] @ x + qp["q"] @ x)


def solve_hygipo(qp):
    from hygipo import _core
    blocks = qp["meta"].get("blocks", [])
    t = time.perf_counter()
    r = _core.solve_qp(qp["P"], qp["q"], qp["C"], qp["l"], qp["u"], qp["box_l"], qp["box_u"],
                       [b["rows"] for b in blocks], [b["stride"] for b in blocks])
    return r["x"], time.perf_counter() - t, r["status"]


def stacked(qp):
    import scipy.sparse as sp
    k = qp["q"].size
    A = sp.vstack([sp.csc_matrix(qp["C"]), sp.identity(k, format="csc")], format="csc")
    return A, np.concatenate([qp["l"], qp["box_l"]]), np.concatenate([qp["u"], qp["box_u"]])


def solve_osqp(qp):
    import osqp
    import scipy.sparse as sp
    t = time.perf_counter()
    A, l, u = stacked(qp)
    m = osqp.OSQP()
    m.setup(P=sp.triu(sp.csc_matrix(qp["P"]), format="csc"), q=qp["q"], A=A, l=l, u=u,
            eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polish=True, verbose=False,
            time_limit=TIME_LIMIT)
    r = m.solve()
    return r.x, time.perf_counter() - t, r.info.status


def solve_proxqp(qp, eps_abs=1e-9):
    import proxsuite
    k, r = qp["q"].size, qp["C"].shape[0]
    t = time.perf_counter()
    solver = proxsuite.proxqp.dense.QP(k, 0, r, True)
    solver.settings.eps_abs = eps_abs
    solver.settings.eps_rel = 0.0
    solver.settings.verbose = False
    solver.init(qp["P"], qp["q"], None, None, qp["C"], qp["l"], qp["u"], qp["box_l"], qp["box_u"])
    solver.solve()
    return np.array(solver.results.x), time.perf_counter() - t, str(solver.results.info.status)


def solve_clarabel(qp):
    import clarabel
    import scipy.sparse as sp
    k = qp["q"].size
    t = time.perf_counter()
    A, l, u = stacked(qp)
    # l ≤ Ax ≤ u as the nonnegative cone: [A; −A] x + s = [u; −l], s ≥ 0 (infinite rows dropped).
    keep_u, keep_l = np.isfinite(u), np.isfinite(l)
    G = sp.vstack([A[keep_u], -A[keep_l]], format="csc")
    h = np.concatenate([u[keep_u], -l[keep_l]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    s.time_limit = TIME_LIMIT
    solver = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(qp["P"]), format="csc"), qp["q"], G, h,
                                    [clarabel.NonnegativeConeT(G.shape[0])], s)
    r = solver.solve()
    return np.array(r.x), time.perf_counter() - t, str(r.status)


def solve_daqp(qp):
    import daqp
    from ctypes import c_int
    t = time.perf_counter()
    # daqp: the first len(bounds) − rows(A) entries of the bounds are simple bounds on x.
    blower = np.concatenate([qp["box_l"], qp["l"]])
    bupper = np.concatenate([qp["box_u"], qp["u"]])
    sense = np.zeros(blower.size, dtype=c_int)
    x, _f, flag, _info = daqp.solve(np.ascontiguousarray(qp["P"]), qp["q"],
                                    np.ascontiguousarray(qp["C"]), bupper, blower, sense)
    return np.asarray(x), time.perf_counter() - t, f"exitflag {flag}"


TIME_LIMIT = 600.0  # seconds per solve for the solvers that take a limit (--time-limit)

SOLVERS = {"hygipo": solve_hygipo, "osqp": solve_osqp, "proxqp": solve_proxqp,
           "clarabel": solve_clarabel, "daqp": solve_daqp}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--solvers", default="hygipo,osqp,proxqp,clarabel,daqp")
    ap.add_argument("--limit", type=int, default=0, help="at most this many QPs (0: all)")
    ap.add_argument("--json", help="write the per-QP results here")
    ap.add_argument("--time-limit", type=float, default=600.0,
                    help="per-solve limit [s] for OSQP and Clarabel (a solve that hits it is a failure)")
    a = ap.parse_args()
    global TIME_LIMIT
    TIME_LIMIT = a.time_limit
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    dirs = sorted(d for d in glob.glob(os.path.join(a.dir, "*")) if os.path.exists(os.path.join(d, "meta.json")))
    if a.limit:
        dirs = dirs[:a.limit]
    if not dirs:
        print(f"peer_qp.py: no exported QPs (*/meta.json) in {a.dir}", file=sys.stderr)
        return 2
    names = [s for s in a.solvers.split(",") if s]
    rows = []
    for d in dirs:
        qp = load(d)
        ref = qp["meta"]["objective"]
        entry = {"qp": os.path.basename(d), "variables": qp["q"].size, "rows": qp["C"].shape[0],
                 "hygipo_objective_in_run": ref}
        for name in names:
            try:
                x, secs, status = SOLVERS[name](qp)
                f = objective(qp, x)
                viol = max(float(np.max(qp["C"] @ x - qp["u"], initial=0)),
                           float(np.max(qp["l"] - qp["C"] @ x, initial=0)),
                           float(np.max(x - qp["box_u"])), float(np.max(qp["box_l"] - x)), 0.0)
                entry[name] = {"seconds": secs, "objective": f, "status": status,
                               "rel_objective_diff": abs(f - ref) / max(1.0, abs(ref)),
                               "max_violation": viol}
            except Exception as e:  # a solver missing or failing is reported, not fatal
                entry[name] = {"error": f"{type(e).__name__}: {e}"}
        rows.append(entry)
        print(json.dumps({k: (v if not isinstance(v, dict) else {kk: vv for kk, vv in v.items() if kk != 'status'})
                          for k, v in entry.items()}), flush=True)
    print(f"\n{len(rows)} QPs ({rows[0]['variables']} variables, {rows[0]['rows']} rows in the first)\n")
    print("| solver | median time [s] | max time [s] | worst rel. objective diff | worst violation | failures |")
    print("|---|---|---|---|---|---|")
    for name in names:
        ok = [r[name] for r in rows if "seconds" in r[name]]
        if not ok:
            print(f"| {name} | – | – | – | – | {len(rows)} ({rows[0][name].get('error', '')[:60]}) |")
            continue
        t = [o["seconds"] for o in ok]
        print(f"| {name} | {statistics.median(t):.4f} | {max(t):.4f} | "
              f"{max(o['rel_objective_diff'] for o in ok):.1e} | {max(o['max_violation'] for o in ok):.1e} | "
              f"{len(rows) - len(ok)} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
