"""python -m hygipo_crazyflie --uri radio://0/80/2M/E7E7E7E7E7 [--mode full_state|velocity]
Serves hygipo's external real-system protocol on stdin/stdout with a real Crazyflie."""
import argparse
import json

from .bridge import Bridge, BridgeConfig, serve


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--uri", required=True)
    p.add_argument("--config", help="JSON file with BridgeConfig fields (limits, geofence, mode)")
    p.add_argument("--mode", choices=["full_state", "velocity"])
    a = p.parse_args()
    cfg = BridgeConfig(**(json.load(open(a.config)) if a.config else {}))
    if a.mode:
        cfg.mode = a.mode
    from .cflib_flight import CflibFlight
    flight = CflibFlight(a.uri)
    flight.connect()
    serve(Bridge(flight, cfg))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
