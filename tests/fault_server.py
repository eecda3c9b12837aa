#!/usr/bin/env python3
"""A faulty real-system process for the protocol tests: forwards requests to `hygipo serve`
(or, without `-- COMMAND`, answers every request with a trajectory of zeros) and misbehaves on
chosen request ids.

    fault_server.py MODE IDS [--log FILE] [--delay S] [-- hygipo serve --config FILE]

MODE, on the requests whose id is in IDS:
  crash (exit without replying), hang (never reply), garbage (a non-JSON line), wrong_id (a
  reply for another request), error (a protocol error reply);
on every request: always_crash, always_error;
for the whole process: banner (prints a non-JSON line at start, as a library printing at import
  does), slow_start (sleeps --delay s before reading), ignore_shutdown (ignores the shutdown
  request, EOF and SIGTERM), none (behaves).
IDS: comma-separated request ids.
--log FILE: appends one JSON line per event: {"event": "request", "id", "seed", "pid", "cwd"},
  {"event": "shutdown"} when the shutdown request arrives, {"event": "exit"} on a clean exit.
"""
import json
import os
import signal
import subprocess
import sys
import time


def main() -> int:
    args = sys.argv[1:]
    command = args[args.index("--") + 1:] if "--" in args else []
    args = args[:args.index("--")] if "--" in args else args
    mode, ids = args[0], {int(i) for i in args[1].split(",") if i}
    log_path = args[args.index("--log") + 1] if "--log" in args else None
    delay = float(args[args.index("--delay") + 1]) if "--delay" in args else 0.0

    def log(**event):
        if log_path:
            with open(log_path, "a") as f:
                f.write(json.dumps(event) + "\n")

    if mode == "banner":
        print("Failed to import warp: this line is not part of the protocol", flush=True)
    if mode == "slow_start":
        time.sleep(delay)
    if mode == "ignore_shutdown":
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    server = (subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
              if command else None)
    for line in sys.stdin:
        req = json.loads(line)
        if req.get("type") == "shutdown":
            log(event="shutdown")
            if mode == "ignore_shutdown":
                continue
            break
        # json.loads reads integers of any size: the seed is an unsigned 64-bit integer.
        log(event="request", id=req["id"], seed=req["seed"], pid=os.getpid(), cwd=os.getcwd())
        if mode in ("always_crash", "always_error") or req["id"] in ids:
            if mode in ("crash", "always_crash"):
                return 3
            if mode == "hang":
                time.sleep(3600)
            if mode == "garbage":
                print("this is not json", flush=True)
                continue
            if mode == "wrong_id":
                print(json.dumps({"protocol": "hygipo-rollout", "version": 1, "id": -1,
                                  "states": [], "inputs": []}), flush=True)
                continue
            if mode in ("error", "always_error"):
                print(json.dumps({"protocol": "hygipo-rollout", "version": 1, "id": req["id"],
                                  "error": "motor fault"}), flush=True)
                continue
        if server is None:
            n, m, horizon = len(req["start_state"]), 3, req["horizon"]
            print(json.dumps({"protocol": "hygipo-rollout", "version": 1, "id": req["id"],
                              "states": [[0.0] * n] * (horizon + 1),
                              "inputs": [[0.0] * m] * horizon}), flush=True)
            continue
        server.stdin.write(line)
        server.stdin.flush()
        sys.stdout.write(server.stdout.readline())
        sys.stdout.flush()
    if mode == "ignore_shutdown":
        while True:
            time.sleep(3600)
    if server is not None:
        server.stdin.close()
        server.wait()
    log(event="exit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
