#!/usr/bin/env python3
"""A faulty real-system process for the protocol tests: forwards requests to `hygipo serve`
and misbehaves on chosen request ids.

    fault_server.py MODE IDS -- hygipo serve --config FILE

MODE: crash (exit without replying), hang (never reply), garbage (a non-JSON line),
wrong_id (a reply for another request), error (a protocol error reply), always_crash.
IDS: comma-separated request ids that trigger the fault.
"""
import json
import subprocess
import sys
import time


def main() -> int:
    mode, ids = sys.argv[1], {int(i) for i in sys.argv[2].split(",") if i}
    server = subprocess.Popen(sys.argv[sys.argv.index("--") + 1:], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    for line in sys.stdin:
        req = json.loads(line)
        if mode == "always_crash" or req["id"] in ids:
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
            if mode == "error":
                print(json.dumps({"protocol": "hygipo-rollout", "version": 1, "id": req["id"],
                                  "error": "motor fault"}), flush=True)
                continue
        server.stdin.write(line)
        server.stdin.flush()
        sys.stdout.write(server.stdout.readline())
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
