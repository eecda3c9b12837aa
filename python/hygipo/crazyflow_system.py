"""crazyflow (PyPI `crazyflow`, JAX + MuJoCo) as hygipo's real system, over the external protocol.

    .venv-crazyflow/bin/python -m hygipo.crazyflow_system --config configs/crazyflow_sim.json

serves docs/protocol.md on stdin/stdout: each request's policy is flown in crazyflow's
physics-based Crazyflie. What runs where (docs/crazyflow.md has the parameters):

- every command period (the learner config's simulation.dt × command_substeps: 5 ms in the
  paper's simulation protocol, 20 ms in its hardware protocol) the adapter reads crazyflow's
  state, maps it to the spec's 18-vector [p, R (row-major), v, ω_body] and evaluates the
  requested policy (hygipo's own MLP code, hygipo._core); the velocity command is held for the
  period;
- every controller period (simulation.dt, 5 ms) it runs the onboard Mellinger velocity
  controller of the learner's config on the current state (hygipo's own C++ controller, the
  code f_A runs), and hands crazyflow, held for the controller period, either
  * ``--control force_torque`` (default): its collective thrust and body torques, which
    crazyflow's mixer turns into rotor speed commands clipped to the motor limits; or
  * ``--control attitude``: its set-point (collective thrust and desired attitude R_d as roll,
    pitch, yaw), tracked by crazyflow's firmware-like Mellinger attitude controller (500 Hz,
    PWM gains, integral terms) instead of f_A's torque law;
  crazyflow's first-order rotor dynamics, drag and propeller gyroscopic torque then act on the
  body;
- crazyflow integrates at `--sim-freq` (default 1000 Hz, an integer number of sub-steps per
  controller period).
- the floor is removed (the spec models no ground contact) and the rotors start at the thrust
  that holds the simulated drone's own weight (it was hovering), so a rollout starts in
  equilibrium; nothing in a rollout is random, so the request's seed is not used.

stdout carries protocol lines only: everything else (crazyflow, MuJoCo and JAX print at import)
is sent to stderr before they are imported.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass

PROTOCOL, VERSION = "hygipo-rollout", 1
CONTROL_MODES = ("force_torque", "attitude")


def _protocol_stdout():
    """A private copy of fd 1 for protocol lines; fd 1 itself then points at stderr, so that
    prints of imported libraries (mujoco's "Failed to import warp") cannot corrupt the protocol."""
    out = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return out


@dataclass(frozen=True)
class CrazyflowSettings:
    drone: str = "cf2x_L250"           # crazyflow.drones.Drone name
    dynamics: str = "first_principles"  # crazyflow.dynamics.Dynamics name (must model rotors)
    control: str = "force_torque"       # see CONTROL_MODES
    sim_freq: int = 1000                # Hz, crazyflow's integration rate

    def validate(self, controller_period: float) -> None:
        if self.control not in CONTROL_MODES:
            raise ValueError(f"--control {self.control!r}: choose one of {', '.join(CONTROL_MODES)}")
        if self.dynamics != "first_principles":
            raise ValueError(f"--dynamics {self.dynamics!r}: thrust and torque commands need "
                             "crazyflow's first_principles dynamics (the others take attitude "
                             "commands and have no rotor model)")
        substeps = self.sim_freq * controller_period
        if self.sim_freq <= 0 or abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(f"--sim-freq {self.sim_freq} Hz must be a positive multiple of the "
                             f"controller rate {1 / controller_period:g} Hz")


class CrazyflowRollouts:
    """Flies hygipo policies in one crazyflow world."""

    def __init__(self, config_path: str, settings: CrazyflowSettings):
        import jax
        jax.config.update("jax_enable_x64", True)  # the learner linearizes in double precision
        import jax.numpy as jnp
        import numpy as np
        from crazyflow.control import Control
        from crazyflow.control.transform import motor_force2rotor_vel
        from crazyflow.drones import Drone
        from crazyflow.dynamics import Dynamics, load_params
        from crazyflow.sim import Sim
        import crazyflow.sim.functional as F
        from hygipo import _core

        self.np, self.jnp = np, jnp
        with open(config_path, encoding="utf-8") as f:
            self._config = json.load(f)
        self._controllers: dict = {}
        self.quad = _core.Simulator(1.0, 1.0, config_path)  # the learner's controller and policy
        self._controller_key = None
        self.controller_period = self.quad.controller_period
        self.controls_per_command = int(round(self.quad.dt / self.controller_period))
        settings.validate(self.controller_period)
        self.settings = settings
        try:
            drone = Drone(settings.drone)
        except ValueError:
            raise ValueError(f"--drone {settings.drone!r}: crazyflow's models are "
                             f"{', '.join(str(d.value) for d in Drone)}") from None
        dynamics = Dynamics(settings.dynamics)
        control = Control(settings.control)
        kwargs = dict(drone=drone, dynamics=dynamics, control=control, freq=settings.sim_freq,
                      device="cpu")
        if control == Control.force_torque:
            kwargs["force_torque_freq"] = settings.sim_freq  # the held wrench is mixed every step
        self.sim = Sim(**kwargs)
        self.sim.step_pipeline.pop("clip_floor_pos")
        self.sim.build_step_fn()
        self.params = load_params(dynamics, drone)
        self.mass = float(self.params["mass"])
        rpm2thrust = np.asarray(self.params["rpm2thrust"], dtype=float)
        hover_rpm = float(motor_force2rotor_vel(np.array([self.mass * 9.81 / 4]), rpm2thrust)[0])
        self.hover_rpm = hover_rpm
        substeps = int(round(settings.sim_freq * self.controller_period))
        step = self.sim._step

        def pack(s):
            x, y, z, w = s.quat[0, 0, 0], s.quat[0, 0, 1], s.quat[0, 0, 2], s.quat[0, 0, 3]
            # R (body → world) of the unit quaternion (x, y, z, w), row-major
            R = jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                           2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                           2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])
            return jnp.concatenate([s.pos[0, 0], R, s.vel[0, 0], s.ang_vel[0, 0]])

        if control == Control.force_torque:
            def command(data, cmd):
                return F.force_torque_control(data, cmd.reshape(1, 1, 4))
            self._command = lambda x, u: self.quad.controller(x, u)
        else:
            from scipy.spatial.transform import Rotation

            def command(data, cmd):
                return F.attitude_control(data, cmd.reshape(1, 1, 4))

            def attitude_command(x, u):
                sp = self.quad.attitude_setpoint(x, u)  # [F_T, R_d row-major]
                rpy = Rotation.from_matrix(sp[1:].reshape(3, 3)).as_euler("xyz")
                return np.concatenate([rpy, sp[:1]])  # crazyflow's [roll, pitch, yaw, thrust]
            self._command = attitude_command

        def advance(data, cmd):
            data = step(command(data, cmd), n_steps=substeps)
            return data, pack(data.states)

        def start(data, p0):
            st = data.states
            st = st.replace(pos=st.pos.at[0, 0].set(p0), vel=jnp.zeros_like(st.vel),
                            ang_vel=jnp.zeros_like(st.ang_vel),
                            quat=jnp.zeros_like(st.quat).at[..., 3].set(1.0),
                            rotor_vel=jnp.full_like(st.rotor_vel, hover_rpm))
            data = data.replace(states=st)
            return data, pack(data.states)

        self._advance = jax.jit(advance)
        self._start = jax.jit(start)

    def use_controller(self, section) -> None:
        """Fly the onboard controller a request names (its `controller` object, the learner's
        controller section): the adapter hosts that controller, so it takes the learner's
        settings rather than refusing a difference from its own --config."""
        if not isinstance(section, dict):
            raise ValueError('"controller" must be an object (the learner\'s controller section)')
        key = json.dumps(section, sort_keys=True)
        if key == self._controller_key:
            return
        if key not in self._controllers:
            import tempfile
            from hygipo import _core
            config = dict(self._config, controller=section)
            with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
                json.dump(config, f)
            try:
                self._controllers[key] = _core.Simulator(1.0, 1.0, f.name)
            except _core.InputError as e:
                raise ValueError(f"the request's controller section: {e}") from None
            finally:
                os.unlink(f.name)
        self.quad = self._controllers[key]
        self._controller_key = key

    def check_start(self, x0):
        np = self.np
        hover = np.concatenate([x0[:3], np.eye(3).reshape(9), np.zeros(6)])
        if x0.shape != (18,) or np.max(np.abs(x0 - hover)) > 1e-12:
            raise ValueError("start_state must be a hover state (R = I, v = ω = 0): crazyflow "
                             "starts its rotors at hover thrust")

    def fly(self, policy, theta, x0, ref, horizon):
        """(states (N+1)×18, raw policy outputs N×3); non-finite states end the flight."""
        np = self.np
        self.check_start(x0)
        self.sim.reset()
        data, x = self._start(self.sim.data, self.jnp.asarray(x0[:3]))
        states = np.full((horizon + 1, 18), np.nan)
        inputs = np.full((horizon, 3), np.nan)
        states[0] = x = np.asarray(x)
        for t in range(horizon):
            u = np.asarray(policy(theta, states[t], ref))
            inputs[t] = u
            for _ in range(self.controls_per_command):
                data, x = self._advance(data, self.jnp.asarray(self._command(x, u)))
                x = np.asarray(x)
            states[t + 1] = x
            if not np.all(np.isfinite(x)):
                break
        self.sim.data = data
        return states, inputs


def _policy_from(doc, cache):
    from hygipo import _core
    if doc.get("format") != "hygipo-policy" or doc.get("version") != 1:
        raise ValueError("policy is not a hygipo-policy version 1 document")
    if doc.get("activation", "tanh") != "tanh":
        raise ValueError(f"policy activation {doc.get('activation')!r}: hygipo's MLP is tanh")
    key = (tuple(doc["layers"]), tuple(doc.get("reference_inputs", [0, 1, 2])))
    if key not in cache:
        try:
            cache[key] = _core.MlpPolicy(list(key[0]), 18, 18, list(key[1]))
        except _core.InputError as e:
            raise ValueError(f"policy: {e}") from None
    policy = cache[key]
    if len(doc["theta"]) != policy.num_params:
        raise ValueError(f"policy: theta has {len(doc['theta'])} entries, layers {list(key[0])} "
                         f"need {policy.num_params}")
    return policy


def handle(rollouts: CrazyflowRollouts, line: str, cache: dict) -> dict:
    import numpy as np
    rep = {"protocol": PROTOCOL, "version": VERSION}
    try:
        req = json.loads(line)
        if not isinstance(req, dict):
            raise ValueError("request is not a JSON object")
        rep["id"] = req.get("id")
        if req.get("protocol") != PROTOCOL or req.get("version") != VERSION:
            raise ValueError(f"request is not protocol {PROTOCOL} version {VERSION}")
        if "controller" in req:
            rollouts.use_controller(req["controller"])
        elif "command_limit" in req and req["command_limit"] != rollouts.quad.command_limit:
            raise ValueError(f"the learner's controller.command_limit {req['command_limit']} differs "
                             f"from {rollouts.quad.command_limit} in this adapter's --config: start "
                             "it with the learner's config")
        period = req.get("command_period", rollouts.quad.dt)
        if not isinstance(period, (int, float)) or abs(period - rollouts.quad.dt) > 1e-12:
            raise ValueError(f"the learner's command period {period} s differs from this "
                             f"adapter's {rollouts.quad.dt} s (simulation.dt × command_substeps "
                             "of its --config): start it with the learner's config")
        policy = _policy_from(req["policy"], cache)
        theta = np.asarray(req["policy"]["theta"], dtype=float)
        horizon = int(req["horizon"])
        states, inputs = rollouts.fly(policy, theta, np.asarray(req["start_state"], dtype=float),
                                      np.asarray(req["reference"], dtype=float), horizon)
        to_list = lambda a: [[v if np.isfinite(v) else None for v in row] for row in a.tolist()]
        rep["states"] = to_list(states)
        rep["inputs"] = to_list(inputs)
    except (ValueError, KeyError, TypeError) as e:
        rep["error"] = f"{type(e).__name__}: {e}"
    return rep


def main(argv=None) -> int:
    out = _protocol_stdout()
    ap = argparse.ArgumentParser(prog="python -m hygipo.crazyflow_system", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True,
                    help="the learner's hygipo config (its controller, policy and command period)")
    ap.add_argument("--drone", default=CrazyflowSettings.drone)
    ap.add_argument("--dynamics", default=CrazyflowSettings.dynamics)
    ap.add_argument("--control", default=CrazyflowSettings.control, choices=CONTROL_MODES)
    ap.add_argument("--sim-freq", type=int, default=CrazyflowSettings.sim_freq)
    a = ap.parse_args(argv)
    try:
        rollouts = CrazyflowRollouts(a.config, CrazyflowSettings(a.drone, a.dynamics, a.control,
                                                                 a.sim_freq))
    except (ValueError, OSError) as e:
        print(f"crazyflow_system: {e}", file=sys.stderr)
        return 2
    cache: dict = {}
    for line in sys.stdin:
        try:
            if json.loads(line).get("type") == "shutdown":  # the learner is done: exit cleanly
                break
        except (ValueError, AttributeError):
            pass  # handle() answers with the error
        out.write(json.dumps(handle(rollouts, line, cache)) + "\n")
        out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
