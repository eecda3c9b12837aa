"""bench/peer_qp.py (issue 13 item 2) on QPs that `hygipo train --export-qp` wrote: the peer
solvers get the same exported problem and reach hygipo's objective, and hygipo's solver on the
exported data reproduces the solution of the run. OSQP is left out: at peer_qp.py's tolerance
(1e-9) its ADMM needs 14 to over 60 s even on these small QPs."""
import json
import os
import subprocess
import sys

from conftest import ROOT

# A small policy and short horizon (275 parameters, 4 blocks of 300 rows) so that Clarabel,
# which factors the dense P and C as sparse matrices, finishes in seconds.
SMALL = ["experiment.trials=1", "experiment.updates=2", "experiment.test_waypoints=2",
         "task.horizon=50", "policy.hidden_layers=[8,8]"]


def test_every_peer_solver_reaches_the_objective_of_the_exported_qp(tmp_path, hygipo_binary,
                                                                     paper_config):
    qps = tmp_path / "qps"
    cmd = [hygipo_binary, "train", "--config", paper_config, "--out", str(tmp_path / "run"),
           "--quiet", "--no-plots", "--threads", "1", "--export-qp", str(qps)]
    for o in SMALL:
        cmd += ["--set", o]
    subprocess.run(cmd, check=True)
    exported = sorted(p.name for p in qps.iterdir())
    assert "trial_0_update_1_attempt_0" in exported
    out = tmp_path / "peer.json"
    subprocess.run([sys.executable, str(ROOT / "bench" / "peer_qp.py"), str(qps),
                    "--solvers", "hygipo,proxqp,clarabel,daqp", "--time-limit", "60",
                    "--json", str(out)], check=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT / "python"), "OMP_NUM_THREADS": "1"})
    rows = json.loads(out.read_text())
    assert [r["qp"] for r in rows] == exported
    for r in rows:
        assert r["variables"] == 275
        # The same solver on the same data: the run's objective to roundoff.
        assert r["hygipo"]["rel_objective_diff"] < 1e-12, r
        assert r["hygipo"]["max_violation"] < 1e-9, r
        for peer, tol in (("proxqp", 1e-9), ("daqp", 1e-9), ("clarabel", 1e-9)):
            assert "error" not in r[peer], (peer, r[peer])
            assert r[peer]["rel_objective_diff"] < tol, (peer, r[peer])
            assert r[peer]["max_violation"] < 1e-9, (peer, r[peer])
