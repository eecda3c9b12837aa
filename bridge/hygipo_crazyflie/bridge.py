"""Protocol loop, policy evaluation, setpoint streaming and safety logic of the bridge.

The flying is delegated to a ``FlightInterface``: ``CflibFlight`` (cflib.py) for a real
Crazyflie, or a fake in the tests. Everything safety-relevant lives here, so it is tested
without a drone: geofence, command limits, link loss, stale state (watchdog) and Ctrl-C all
end in ``land()`` followed by ``stop_motors()``.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Callable, Optional, TextIO

import numpy as np

PROTOCOL, VERSION = "hygipo-rollout", 1
# hygipo's default controller.command_limit (quadcopter/include/hygipo/quadcopter/dynamics.hpp),
# used when the learner's config does not set it.
DEFAULT_COMMAND_LIMIT = 2.0
MAX_HORIZON = 1_000_000  # hygipo's limit on task.horizon


def _reject_duplicates(pairs):
    """json object_pairs_hook: a key given twice is an error, not "last one wins"."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {key!r} appears twice in the same object")
        out[key] = value
    return out


def learner_command_limit(config_path: str) -> float:
    """controller.command_limit of the learner's hygipo config (where its model f_A clamps)."""
    with open(config_path, encoding="utf-8") as f:
        doc = json.load(f, object_pairs_hook=_reject_duplicates)
    limit = doc.get("controller", {}).get("command_limit", DEFAULT_COMMAND_LIMIT)
    if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not limit > 0:
        raise ValueError(f"{config_path}: controller.command_limit must be a positive number")
    return float(limit)


class FlightAbort(Exception):
    """A rollout had to stop for safety; the drone has landed and its motors are off."""


class FlightInterface:
    """What the bridge needs from a drone. State: (p (3), R (3×3, body to world), v (3),
    ω body rate (3)) in SI units, world frame z up, plus the time it was measured."""

    def connect(self) -> None: ...
    def take_off(self, position: np.ndarray) -> None: ...        # hover at position
    def go_to(self, position: np.ndarray) -> None: ...           # hover at position
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]: ...
    def send_full_state(self, position: np.ndarray, velocity: np.ndarray) -> None: ...
    def send_velocity_world(self, velocity: np.ndarray) -> None: ...
    def link_ok(self) -> bool: ...
    def land(self) -> None: ...
    def stop_motors(self) -> None: ...


@dataclasses.dataclass
class BridgeConfig:
    rate_hz: float = 50.0                 # command rate (the paper's 50 Hz)
    mode: str = "full_state"              # "full_state" (Mellinger) or "velocity" (PID)
    # m/s per axis sent to the drone; None: the learner's controller.command_limit. Any other
    # value must equal it (Bridge refuses to start otherwise), so that the learner's model
    # clamps exactly where the bridge does.
    max_command: Optional[float] = None
    geofence_low: tuple = (-0.5, -0.5, 0.15)
    geofence_high: tuple = (1.5, 1.5, 1.8)
    watchdog_s: float = 0.1               # a state older than this aborts the rollout
    return_home: bool = True              # fly back to the start hover between rollouts

    def validate(self) -> None:
        if self.mode not in ("full_state", "velocity"):
            raise ValueError("mode must be 'full_state' or 'velocity'")
        if not (self.rate_hz > 0 and (self.max_command is None or self.max_command > 0)
                and self.watchdog_s > 0):
            raise ValueError("rate_hz, max_command and watchdog_s must be > 0")
        if any(lo >= hi for lo, hi in zip(self.geofence_low, self.geofence_high)):
            raise ValueError("geofence_low must be below geofence_high on every axis")


class MlpPolicy:
    """A hygipo-policy document evaluated with numpy (tanh hidden layers, linear output)."""

    def __init__(self, doc: dict):
        if doc.get("format") != "hygipo-policy" or doc.get("version") != 1:
            raise ValueError("policy is not a hygipo-policy version 1 document")
        layers, theta = doc["layers"], np.asarray(doc["theta"], dtype=np.float64)
        self.ref_idx = doc.get("reference_inputs", [0, 1, 2])
        self.weights, k = [], 0
        for i, o in zip(layers[:-1], layers[1:]):
            w = theta[k:k + i * o].reshape(o, i); k += i * o
            b = theta[k:k + o]; k += o
            self.weights.append((w, b))
        if k != theta.size:
            raise ValueError("theta does not match layers")

    def __call__(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        h = np.concatenate([x, ref[self.ref_idx]])
        for n, (w, b) in enumerate(self.weights):
            h = w @ h + b
            if n + 1 < len(self.weights):
                h = np.tanh(h)
        return h


def _state_vector(p, R, v, w) -> np.ndarray:
    return np.concatenate([p, np.asarray(R).reshape(9), v, w])


class Bridge:
    """Flies protocol requests on a FlightInterface (one rollout per request).

    ``learner_command_limit`` is the learner's controller.command_limit: its model f_A clamps
    every command there, so the bridge clips at the same value (``max_command`` unset) or
    refuses to start (``max_command`` set to anything else). Each reply's ``inputs`` are the
    commands actually sent, after the clip."""

    def __init__(self, flight: FlightInterface, config: BridgeConfig, learner_command_limit: float,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        config.validate()
        if not learner_command_limit > 0:
            raise ValueError("the learner's controller.command_limit must be > 0")
        if config.max_command is None:
            config = dataclasses.replace(config, max_command=float(learner_command_limit))
        elif config.max_command != learner_command_limit:
            raise ValueError(
                f"bridge max_command {config.max_command} m/s differs from the learner's "
                f"controller.command_limit {learner_command_limit} m/s: the learner's model would "
                "clamp elsewhere than the drone; set both to the same value (or leave "
                "max_command unset)")
        self.flight, self.cfg, self.clock, self.sleep = flight, config, clock, sleep
        self.airborne = False

    def safe_stop(self) -> None:
        """Land, then motors off — whatever state the flight is in."""
        try:
            self.flight.land()
        finally:
            self.flight.stop_motors()
            self.airborne = False

    def _inside_fence(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self.cfg.geofence_low) and np.all(p <= self.cfg.geofence_high))

    def fly(self, policy: MlpPolicy, start: np.ndarray, ref: np.ndarray, horizon: int):
        """One rollout: (states (N+1)×18, inputs N×3). Raises FlightAbort after a safe stop."""
        start_p = start[:3]
        if not self._inside_fence(start_p):
            raise FlightAbort("start position outside the geofence")
        if not self.airborne:
            self.flight.take_off(start_p)
            self.airborne = True
        else:
            self.flight.go_to(start_p)
        period = 1.0 / self.cfg.rate_hz
        states, inputs = [], []
        target_p = None
        next_tick = self.clock()
        try:
            for t in range(horizon + 1):
                if not self.flight.link_ok():
                    raise FlightAbort("radio link lost")
                p, R, v, w, stamp = self.flight.state()
                if self.clock() - stamp > self.cfg.watchdog_s:
                    raise FlightAbort("state older than the watchdog timeout")
                if not self._inside_fence(p):
                    raise FlightAbort(f"geofence breach at {np.round(p, 3).tolist()}")
                x = _state_vector(p, R, v, w)
                states.append(x)
                if t == horizon:
                    break
                u = policy(x, ref)
                cmd = np.clip(u, -self.cfg.max_command, self.cfg.max_command)
                # The policy's raw output, before the clip: the learner's f_A clamps at the same
                # limit, so at a raw u beyond it ∂f/∂u = 0, as on the drone; the clipped value
                # (exactly at the limit) would be linearized as if the command still acted.
                inputs.append(u)
                if self.cfg.mode == "full_state":
                    # The firmware's Mellinger tracks full-state setpoints, not velocity alone:
                    # the position setpoint integrates the commanded velocity.
                    target_p = (p if target_p is None else target_p) + cmd * period
                    self.flight.send_full_state(target_p, cmd)
                else:
                    self.flight.send_velocity_world(cmd)
                next_tick += period
                self.sleep(max(0.0, next_tick - self.clock()))
        except FlightAbort:
            self.safe_stop()
            raise
        except BaseException:  # Ctrl-C or a bug: never leave the drone flying
            self.safe_stop()
            raise
        if self.cfg.return_home:
            self.flight.go_to(start_p)
        return np.array(states), np.array(inputs)

    def handle(self, line: str) -> dict:
        rep = {"protocol": PROTOCOL, "version": VERSION}
        try:
            req = json.loads(line, object_pairs_hook=_reject_duplicates)
            if not isinstance(req, dict):
                raise ValueError("request is not a JSON object")
            rep["id"] = req.get("id")
            if req.get("protocol") != PROTOCOL or req.get("version") != VERSION:
                raise ValueError("request is not protocol hygipo-rollout version 1")
            horizon = req["horizon"]
            if isinstance(horizon, bool) or not isinstance(horizon, int) \
                    or not 1 <= horizon <= MAX_HORIZON:
                raise ValueError(f"horizon must be an integer in [1, {MAX_HORIZON}]")
            # hygipo sends the command_limit where its model f_A clamps; flying with another
            # clip would give the learner a wrong df/du for commands between the two.
            if "command_limit" in req and req["command_limit"] != self.cfg.max_command:
                raise ValueError(f"the learner's controller.command_limit {req['command_limit']} "
                                 f"differs from the bridge's max_command {self.cfg.max_command}: "
                                 "start the bridge with --learner-config of this run")
            states, inputs = self.fly(MlpPolicy(req["policy"]),
                                      np.asarray(req["start_state"], dtype=float),
                                      np.asarray(req["reference"], dtype=float),
                                      horizon)
            rep["states"] = states.tolist()
            rep["inputs"] = inputs.tolist()
        except (FlightAbort, ValueError, KeyError, TypeError, OverflowError) as e:
            rep["error"] = f"{type(e).__name__}: {e}"
        return rep


def _is_shutdown(line: str) -> bool:
    """The learner's {"type": "shutdown"} line (docs/protocol.md, "Shutdown")."""
    try:
        msg = json.loads(line)
    except ValueError:
        return False
    return isinstance(msg, dict) and msg.get("type") == "shutdown"


def serve(bridge: Bridge, stdin: TextIO = sys.stdin, stdout: TextIO = sys.stdout) -> None:
    """The protocol loop; lands and stops the motors on the learner's shutdown request, when
    the input ends or on Ctrl-C."""
    try:
        for line in stdin:
            if _is_shutdown(line):
                break
            stdout.write(json.dumps(bridge.handle(line)) + "\n")
            stdout.flush()
    finally:
        if bridge.airborne:
            bridge.safe_stop()
