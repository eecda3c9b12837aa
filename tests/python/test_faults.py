"""Faults of the environment and of the run (issue 10 #5, #13, #14, #16): checks before any
write, unwritable locations and full disks (exit 2 naming the path and the system's reason, no
partial .tmp, no directory left behind), one run per output directory, and SIGINT/SIGTERM
printing where the run stands and the resume command."""
import json
import os
import pathlib
import resource
import signal
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SMALL = '{"experiment": {"trials": 1, "updates": 1, "test_waypoints": 2, "batch_size": 4}}'


def run(binary, *args, **kw):
    return subprocess.run([binary, *map(str, args)], capture_output=True, text=True, timeout=300,
                          **kw)


def expect_refused(proc, *fragments):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    message = proc.stderr.strip()
    assert "\n" not in message and message.startswith("hygipo: error: "), message
    assert "internal error" not in message and "filesystem error" not in message, message
    for f in fragments:
        assert f in message, (f, message)


@pytest.fixture
def small_config(tmp_path):
    p = tmp_path / "small.json"
    p.write_text(SMALL)
    return p


def train(binary, config, out, *extra, **kw):
    return run(binary, "train", "--config", config, "--out", out, "--no-plots", "--quiet",
               "--threads", "1", *extra, **kw)


# --- #5: every check of the config before anything is written -------------------------------

@pytest.mark.parametrize("sets, fragment", [
    (["task.running_position_weight=0", "task.terminal_position_weight=0"], "position_weight"),
    (["trust_region.realized_increase_tolerance=0.1", "trust_region.realized_check_rollouts=4"],
     "trust_region.realized_check_rollouts"),
    (["policy.hidden_layers=[100000,100000]"], "policy.hidden_layers"),
    (["policy.hidden_layers=[20000]"], "policy.hidden_layers"),
])
def test_refused_configs_leave_no_output_directory(hygipo_binary, small_config, tmp_path, sets,
                                                   fragment):
    out = tmp_path / "run"
    args = [a for s in sets for a in ("--set", s)]
    expect_refused(train(hygipo_binary, small_config, out, *args), fragment)
    assert not out.exists()
    # and the same --out is then usable
    assert train(hygipo_binary, small_config, out).returncode == 0


def test_network_too_large_for_memory_names_its_size(hygipo_binary, small_config, tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, HYGIPO_MEMORY_LIMIT_BYTES="1e8")  # 100 MB
    proc = train(hygipo_binary, small_config, out, "--set", "policy.hidden_layers=[256,256]",
                 env=env)
    # 22·256 + 257·256 + 257·3 = 72 195 parameters: 6 matrices of 72 195² doubles ≈ 250 GB alone
    expect_refused(proc, "policy.hidden_layers [256,256]", "72195 parameters", "GB",
                   "smaller hidden layers")
    assert not out.exists()


# --- #13: unwritable locations and full disks ------------------------------------------------

def test_dangling_symlink_as_out(hygipo_binary, small_config, tmp_path):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "missing")
    expect_refused(train(hygipo_binary, small_config, link), str(link), "does not exist")


def test_out_under_a_file(hygipo_binary, small_config, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    expect_refused(train(hygipo_binary, small_config, f / "run"), str(f), "Not a directory")


def test_out_in_proc(hygipo_binary, small_config):
    expect_refused(train(hygipo_binary, small_config, "/proc/hygipo_run"), "/proc")


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_out_in_read_only_directory(hygipo_binary, small_config, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        expect_refused(train(hygipo_binary, small_config, ro / "run"), str(ro / "run"),
                       "Permission denied")
        assert not (ro / "run").exists()
    finally:
        ro.chmod(0o755)


def limit_file_size(size):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return preexec


def test_full_disk_names_the_file_and_errno_and_leaves_no_tmp(hygipo_binary, small_config,
                                                              tmp_path):
    # config.json and run.json fit under 64 kB, the trial's larger files do not: the disk
    # "fills up" during the trial.
    out = tmp_path / "run"
    proc = train(hygipo_binary, small_config, out, preexec_fn=limit_file_size(64 << 10))
    expect_refused(proc, "cannot write " + str(out / "trial_0"), ".tmp: " + os.strerror(27),
                   "free disk space", "hygipo train --resume " + str(out))
    assert not list(out.rglob("*.tmp")), list(out.rglob("*"))
    assert (out / "run.json").exists()
    # nothing is lost: the run continues where it stopped once there is space
    assert run(hygipo_binary, "train", "--resume", out, "--no-plots", "--quiet").returncode == 0
    assert (out / "summary.json").exists()


def test_full_disk_at_the_first_write_leaves_no_directory(hygipo_binary, small_config, tmp_path):
    out = tmp_path / "run"
    proc = train(hygipo_binary, small_config, out, preexec_fn=limit_file_size(100))
    expect_refused(proc, "config.json.tmp", os.strerror(27))
    assert not out.exists()


def test_rollout_to_an_existing_directory_with_force(hygipo_binary, tmp_path, small_config):
    out = tmp_path / "run"
    assert train(hygipo_binary, small_config, out).returncode == 0
    target = tmp_path / "existing"
    target.mkdir()
    proc = run(hygipo_binary, "rollout", "--policy", out / "trial_0" / "final_policy.json",
               "--waypoint", "0.5,0.5,0.8", "--out", target, "--force")
    expect_refused(proc, str(target), "is a directory")
    assert not (tmp_path / "existing.tmp").exists()


# --- #14: one run per output directory -------------------------------------------------------

def test_two_concurrent_runs_into_one_new_out(hygipo_binary, small_config, tmp_path):
    for attempt in range(4):
        out = tmp_path / f"race{attempt}"
        cmd = [hygipo_binary, "train", "--config", str(small_config), "--out", str(out),
               "--no-plots", "--quiet", "--threads", "1"]
        procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True) for _ in range(2)]
        results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
        codes = sorted(rc for rc, _ in results)
        assert codes == [0, 2], results
        loser = next(err for rc, err in results if rc == 2)
        assert str(out) in loser and ("another hygipo train" in loser or "not empty" in loser)


# --- #16: SIGINT and SIGTERM -----------------------------------------------------------------

@pytest.mark.parametrize("sig, code, name", [(signal.SIGINT, 130, "SIGINT"),
                                             (signal.SIGTERM, 143, "SIGTERM")])
def test_signal_prints_where_the_run_stands_and_the_resume_command(hygipo_binary, tmp_path, sig,
                                                                   code, name):
    cfg = tmp_path / "long.json"
    cfg.write_text('{"experiment": {"trials": 1, "updates": 200, "test_waypoints": 2, '
                   '"batch_size": 4}}')
    out = tmp_path / "run"
    proc = subprocess.Popen([hygipo_binary, "train", "--config", str(cfg), "--out", str(out),
                             "--no-plots", "--quiet", "--threads", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ckpt = out / "trial_0" / "checkpoint.json"
    deadline = time.monotonic() + 120
    while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ckpt.exists() and proc.poll() is None
    proc.send_signal(sig)
    rc = proc.wait(timeout=60)
    err = proc.stderr.read()
    assert rc == code, (rc, err)
    assert name in err and "during trial 1/1 after" in err, err
    assert str(ckpt) in err and f"hygipo train --resume {out}" in err, err
    # the printed command continues the run
    resumed = run(hygipo_binary, "train", "--resume", out, "--no-plots", "--quiet",
                  "--stop-after-updates", "1")
    assert resumed.returncode == 3, resumed.stderr


# --- issue 14 #5: an external process that never delivers -----------------------------------

def external(binary, config, mode):
    """--set arguments: the real system is tests/fault_server.py MODE in front of `serve`."""
    command = [sys.executable, str(ROOT / "tests" / "fault_server.py"), mode, "", "--",
               binary, "serve", "--config", str(config)]
    return ["--set", 'real.system="external"', "--set", "real.command=" + json.dumps(command)]


def test_process_printing_at_import_stops_the_run_with_the_line_quoted(hygipo_binary,
                                                                        small_config, tmp_path):
    # "Failed to import warp" on stdout before every reply: the run must stop with exit 1 and
    # the offending line, not restart for every request and finish with "nan ± nan", exit 0.
    proc = run(hygipo_binary, "train", "--config", small_config, "--out", tmp_path / "run",
               "--no-plots", *external(hygipo_binary, small_config, "banner"))
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert 'reply is not a JSON object: "Failed to import warp' in proc.stderr, proc.stderr
    assert "real.max_restarts" in proc.stderr and "--resume" in proc.stderr, proc.stderr
    assert "nan" not in proc.stdout, proc.stdout


def test_run_without_any_delivered_test_rollout_is_not_a_success(hygipo_binary, small_config,
                                                                 tmp_path):
    # Every request gets an error reply: nothing is learned, nothing is measured. The progress
    # lines say so, the run exits 4 and summary.json lists the trial under no_result.
    proc = run(hygipo_binary, "train", "--config", small_config, "--out", tmp_path / "run",
               "--no-plots", *external(hygipo_binary, small_config, "always_error"))
    assert proc.returncode == 4, (proc.returncode, proc.stderr)
    assert "nan" not in proc.stdout, proc.stdout
    assert "no usable test rollout: 0 diverged, 2 not delivered" in proc.stdout, proc.stdout
    assert "the run has no result" in proc.stderr, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [r["trial"] for r in summary["no_result"]] == [0]


def test_resume_refuses_a_baseline_that_does_not_fit_the_run(hygipo_binary, small_config,
                                                             tmp_path):
    """The realized check's baseline in a checkpoint must be this run's batch (sizes the
    checkpoint reader cannot know); a damaged one is refused on resume, naming it."""
    out = tmp_path / "run"
    check = ["--set", "trust_region.realized_increase_tolerance=0.1",
             "--set", "trust_region.realized_check_rollouts=2", "--set", "experiment.updates=2"]
    assert train(hygipo_binary, small_config, out, *check).returncode == 0
    ckpt = out / "trial_0" / "checkpoint.json"
    state = json.loads(ckpt.read_text())
    assert len(state["baseline"]["references"]) == 4 and state["baseline"]["rollouts"]
    state["termination"], state["completed_updates"] = "running", 1
    state["history"] = state["history"][:2]
    good = json.dumps(state)
    state["baseline"]["rollouts"][0]["states"] = [c[:5] for c in state["baseline"]["rollouts"][0]["states"]]
    ckpt.write_text(json.dumps(state))
    expect_refused(run(hygipo_binary, "train", "--resume", out, "--no-plots", "--quiet"), "baseline")
    ckpt.write_text(good)  # the intact baseline resumes
    assert run(hygipo_binary, "train", "--resume", out, "--no-plots", "--quiet").returncode == 0


def test_resume_notes_a_blas_kernel_other_than_the_runs(hygipo_binary, small_config, tmp_path):
    """run.json records the OpenBLAS kernel (it sets the results' last bits); a resume under
    another one (another machine, or OPENBLAS_CORETYPE) says so and how to match it, and runs."""
    out = tmp_path / "run"
    stopped = train(hygipo_binary, small_config, out, "--set", "experiment.updates=3",
                    "--stop-after-updates", "1")
    assert stopped.returncode == 3, stopped.stderr
    recorded = json.loads((out / "run.json").read_text())
    assert isinstance(recorded["blas_kernel"], str) and recorded["blas_kernel"], recorded
    same = run(hygipo_binary, "train", "--resume", out, "--no-plots", "--quiet",
               "--stop-after-updates", "1")
    assert same.returncode == 3 and "OpenBLAS kernel" not in same.stderr, same.stderr
    recorded["blas_kernel"] = "KernelOfAnotherMachine"
    (out / "run.json").write_text(json.dumps(recorded))
    other = run(hygipo_binary, "train", "--resume", out, "--no-plots", "--quiet")
    assert other.returncode == 0, other.stderr
    assert "started with OpenBLAS kernel KernelOfAnotherMachine" in other.stderr, other.stderr
    assert "OPENBLAS_CORETYPE=KernelOfAnotherMachine" in other.stderr, other.stderr
    assert (out / "summary.json").exists()
