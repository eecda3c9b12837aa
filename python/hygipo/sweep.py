"""Fan a grid of hygipo jobs out as Ray tasks (issue 12).

    python -m hygipo.sweep --grid grid.json --out runs/sweep [--address ray://host:10001]
                           [--num-cpus N] [--nice N] [--only SUBSTRING] [--dry-run]

The grid file lists job groups; each group expands into jobs over its seeds (× variants for
PPO) × the Cartesian product of its ``grid`` values:

    {"jobs": [
      {"kind": "hygipo", "name": "perfect_model", "config": "configs/paper_sim.json",
       "seeds": [0], "trials": 5, "set": ["real.mass_scale=1"],
       "grid": {"learner.step_regularization": [1, 3]}, "num_cpus": 2},
      {"kind": "ppo", "name": "tuned", "variants": ["ideal", "robust"], "seeds": [0, 1, 2],
       "budgets": "100,1000", "preset": "tuned", "grid": {"learning_rate": [1e-3, 3e-4]}},
      {"kind": "command", "name": "classical",
       "cmd": ["{python}", "-m", "hygipo.baselines", "classical", "--out", "{out}"]}
    ]}

- ``hygipo``: ``build/hygipo train --config C --out JOB/run --seed S [--trials T] [--updates U]
  --quiet --no-plots --set …`` (``grid`` keys are config keys set with ``--set``); an interrupted
  run is continued with ``--resume``.
- ``ppo``: ``python -m hygipo.ppo --variant V --seed S --out JOB --budgets B [--preset P]``;
  ``grid`` keys are its options (gamma, gae_lambda, learning_rate, normalize, log_std_init);
  PPO runs resume from their last snapshot.
- ``command``: any command line; ``{python}``, ``{hygipo}``, ``{root}`` (the checkout) and
  ``{out}`` (the job's directory) are substituted; ``grid`` values are appended as
  ``--key value``.

Each job runs as one Ray task (``num_cpus`` per job, default 1) in a subprocess, with its own
directory ``OUT/<job id>/`` holding ``job.json`` (the command), ``log.txt`` (its output) and
``status.json`` (done or failed, exit code, wall time). A job whose ``status.json`` says done
with the same command is skipped on rerun; a failed job is reported and the others go on; the
exit code is 1 if any job failed. Progress is printed as jobs finish. Without ``--address``
Ray starts locally (``--num-cpus`` caps the parallel jobs; default: all cores); with it the
jobs go to that existing cluster, whose workers must see the same paths (a shared file system).
Relative paths in the grid are relative to the current directory.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import time
from typing import Any, Iterable

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PPO_OPTIONS = ("gamma", "gae_lambda", "learning_rate", "normalize", "log_std_init", "n_envs")


def _slug(value: Any) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", str(value)).strip("_")


def _grid_points(grid: dict | None) -> list[list[tuple[str, Any]]]:
    if not grid:
        return [[]]
    keys = list(grid)
    for k in keys:
        if not isinstance(grid[k], list) or not grid[k]:
            raise ValueError(f"grid value of {k!r} must be a non-empty list")
    return [list(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def expand(spec: dict, python: str = sys.executable,
           hygipo: str = os.path.join(ROOT, "build", "hygipo")) -> list[dict]:
    """The jobs of a grid spec: [{"id", "kind", "cmd", "num_cpus", "run_dir"?}], ids unique."""
    jobs: list[dict] = []
    for g in spec.get("jobs", []):
        kind, name = g.get("kind"), g.get("name")
        if kind not in ("hygipo", "ppo", "command"):
            raise ValueError(f"job group {name!r}: kind must be hygipo, ppo or command")
        if not name or not re.fullmatch(r"[A-Za-z0-9_.+-]+", name):
            raise ValueError("every job group needs a name of letters, digits and _.+-")
        num_cpus = float(g.get("num_cpus", 1))
        for point in _grid_points(g.get("grid")):
            tag = "".join(f"-{_slug(k.split('.')[-1])}{_slug(v)}" for k, v in point)
            if kind == "hygipo":
                for seed in g.get("seeds", [0]):
                    jid = f"{name}-seed{seed}{tag}"
                    cmd = [hygipo, "train", "--config", os.path.abspath(g["config"]),
                           "--out", "{run}", "--seed", str(seed), "--quiet", "--no-plots"]
                    for opt in ("trials", "updates", "threads"):
                        if opt in g:
                            cmd += [f"--{opt}", str(g[opt])]
                    for s in list(g.get("set", [])) + [f"{k}={v}" for k, v in point]:
                        cmd += ["--set", s]
                    jobs.append({"id": jid, "kind": kind, "cmd": cmd, "num_cpus": num_cpus})
            elif kind == "ppo":
                for variant in g.get("variants", ["ideal"]):
                    for seed in g.get("seeds", [0]):
                        jid = f"{name}-{variant}-seed{seed}{tag}"
                        cmd = [python, "-m", "hygipo.ppo", "--variant", variant, "--seed",
                               str(seed), "--out", "{out}",
                               "--budgets", str(g.get("budgets", "100,1000,10000"))]
                        if "preset" in g:
                            cmd += ["--preset", g["preset"]]
                        for k, v in list(g.get("options", {}).items()) + point:
                            if k not in PPO_OPTIONS:
                                raise ValueError(f"job group {name!r}: unknown PPO option {k!r}")
                            cmd += [f"--{k.replace('_', '-')}", str(v)]
                        jobs.append({"id": jid, "kind": kind, "cmd": cmd, "num_cpus": num_cpus})
            else:
                for seed in g.get("seeds", [None]):
                    jid = name + ("" if seed is None else f"-seed{seed}") + tag
                    cmd = [str(c).format(python=python, hygipo=hygipo, root=ROOT, out="{out}",
                                         seed=seed) for c in g["cmd"]]
                    for k, v in point:
                        cmd += [f"--{k}", str(v)]
                    jobs.append({"id": jid, "kind": kind, "cmd": cmd, "num_cpus": num_cpus})
    ids = [j["id"] for j in jobs]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ValueError(f"duplicate job ids: {dup}")
    return jobs


def _status(job_dir: str) -> dict | None:
    try:
        with open(os.path.join(job_dir, "status.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def run_job(job: dict, out: str, nice: int | None = None) -> dict:
    """Runs one job in its directory (this is the Ray task's body). Never raises.

    ``nice``: the job process's niceness (Ray runs its workers at a niceness of its own)."""
    job_dir = os.path.join(out, job["id"])
    os.makedirs(job_dir, exist_ok=True)
    run_dir = os.path.join(job_dir, "run")
    cmd = [c.replace("{out}", job_dir).replace("{run}", run_dir) for c in job["cmd"]]
    if job["kind"] == "hygipo" and os.path.isdir(run_dir):
        if os.path.exists(os.path.join(run_dir, "run.json")):
            cmd = [cmd[0], "train", "--resume", run_dir, "--quiet", "--no-plots"]
        else:  # stopped before the run was set up: start again
            shutil.rmtree(run_dir)
    with open(os.path.join(job_dir, "job.json"), "w") as f:
        json.dump({"id": job["id"], "kind": job["kind"], "cmd": job["cmd"], "argv": cmd}, f,
                  indent=1)
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.time()
    try:
        with open(os.path.join(job_dir, "log.txt"), "a") as log:
            log.write(f"$ {' '.join(cmd)}\n")
            log.flush()
            pre = None if nice is None else (lambda: os.setpriority(os.PRIO_PROCESS, 0, nice))
            rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=os.getcwd(),
                                env=env, stdin=subprocess.DEVNULL, preexec_fn=pre).returncode
        error = None
    except OSError as e:  # e.g. the program does not exist
        rc, error = 127, str(e)
    status = {"id": job["id"], "status": "done" if rc == 0 else "failed", "returncode": rc,
              "wall_seconds": time.time() - t0, "cmd": job["cmd"]}
    if error:
        status["error"] = error
    tmp = os.path.join(job_dir, "status.json.tmp")
    with open(tmp, "w") as f:
        json.dump(status, f, indent=1)
    os.replace(tmp, os.path.join(job_dir, "status.json"))
    return status


def run_sweep(jobs: Iterable[dict], out: str, address: str | None = None,
              num_cpus: int | None = None, echo=print, nice: int | None = None) -> dict:
    """Runs the jobs as Ray tasks; returns {"done": [...], "skipped": [...], "failed": [...]}.

    Uses an already initialized Ray as it is; otherwise starts one (locally, or connects to
    ``address``) and shuts it down at the end."""
    import ray

    out = os.path.abspath(out)
    os.makedirs(out, exist_ok=True)
    jobs = list(jobs)
    result: dict[str, list] = {"done": [], "skipped": [], "failed": []}
    todo = []
    for job in jobs:
        st = _status(os.path.join(out, job["id"]))
        if st and st.get("status") == "done" and st.get("cmd") == job["cmd"]:
            result["skipped"].append(job["id"])
        else:
            todo.append(job)
    echo(f"[sweep] {len(jobs)} jobs: {len(result['skipped'])} already done (skipped), "
         f"{len(todo)} to run")
    if not todo:
        return result
    started = False
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        total_cpus = ray.cluster_resources().get("CPU", 1)
        task = ray.remote(run_job)
        pending = {}
        for job in todo:  # a job never asks for more than the cluster has (it would hang)
            ref = task.options(num_cpus=min(job["num_cpus"], total_cpus)).remote(job, out, nice)
            pending[ref] = job
        t0, finished = time.time(), 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ready[0])
            try:
                st = ray.get(ready[0])
            except Exception as e:  # the worker died: report, go on
                st = {"id": job["id"], "status": "failed", "returncode": None,
                      "error": f"{type(e).__name__}: {e}", "wall_seconds": None}
            finished += 1
            ok = st["status"] == "done"
            result["done" if ok else "failed"].append(job["id"])
            wall = st.get("wall_seconds")
            echo(f"[sweep] {finished}/{len(todo)} {'done  ' if ok else 'FAILED'} {job['id']}"
                 f" (exit {st.get('returncode')}"
                 + (f", {wall:.1f} s" if wall is not None else "") + ")"
                 + ("" if ok else f" — see {os.path.join(out, job['id'], 'log.txt')}")
                 + f"; {len(pending)} left, {time.time() - t0:.0f} s elapsed")
    finally:
        if started:
            ray.shutdown()
    echo(f"[sweep] finished: {len(result['done'])} done, {len(result['skipped'])} skipped, "
         f"{len(result['failed'])} failed" + (f": {', '.join(result['failed'])}"
                                              if result["failed"] else ""))
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--grid", required=True, help="grid file (JSON, see module doc)")
    p.add_argument("--out", required=True, help="sweep directory (one subdirectory per job)")
    p.add_argument("--address", help="address of an existing Ray cluster (default: local Ray)")
    p.add_argument("--num-cpus", type=int, help="local Ray only: CPUs (parallel 1-CPU jobs)")
    p.add_argument("--only", action="append", default=[],
                   help="run only jobs whose id contains this (repeatable)")
    p.add_argument("--nice", type=int,
                   help="niceness of the job processes (default: that of Ray's workers)")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and their commands")
    a = p.parse_args(argv)
    try:
        with open(a.grid) as f:
            spec = json.load(f)
        jobs = expand(spec)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {a.grid}: {e}", file=sys.stderr)
        return 2
    if a.only:
        jobs = [j for j in jobs if any(s in j["id"] for s in a.only)]
    if a.dry_run:
        for j in jobs:
            st = _status(os.path.join(a.out, j["id"]))
            state = st["status"] if st else "new"
            print(f"{j['id']} [{state}]: {' '.join(j['cmd'])}")
        return 0
    res = run_sweep(jobs, a.out, a.address, a.num_cpus, nice=a.nice)
    return 1 if res["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
