"""python -m hygipo_crazyflie --uri radio://0/80/2M/E7E7E7E7E7 --learner-config CONFIG.json
                             [--config bridge.json] [--mode full_state|velocity]
Serves hygipo's external real-system protocol on stdin/stdout with a real Crazyflie.
--learner-config is the hygipo config of the training run: the bridge clips commands at its
controller.command_limit and refuses to start if --config sets a different max_command."""
import argparse
import json

from .bridge import Bridge, BridgeConfig, learner_command_limit, serve


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--uri", required=True)
    p.add_argument("--config", help="JSON file with BridgeConfig fields (limits, geofence, mode)")
    p.add_argument("--learner-config", required=True,
                   help="the hygipo config of the training run (its controller.command_limit)")
    p.add_argument("--mode", choices=["full_state", "velocity"])
    a = p.parse_args()
    cfg = BridgeConfig(**(json.load(open(a.config)) if a.config else {}))
    if a.mode:
        cfg.mode = a.mode
    try:
        limit = learner_command_limit(a.learner_config)
        # Checked before connecting: a mismatch must stop the bridge before anything flies.
        Bridge(None, cfg, limit)
    except (OSError, ValueError) as e:
        p.error(str(e))
    from .cflib_flight import CflibFlight
    flight = CflibFlight(a.uri)
    flight.connect()
    serve(Bridge(flight, cfg, limit))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
