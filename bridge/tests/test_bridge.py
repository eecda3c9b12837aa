"""The bridge's logic against a fake Crazyflie (hygipo's simulator behind the FlightInterface):
protocol round trip, both setpoint modes, command limits, and every safety stop — geofence,
lost link, stale state (watchdog), Ctrl-C, end of input — landing before motors off.
No drone is flown; the cflib flight interface is not exercised here."""
import io
import json

import numpy as np
import pytest

import hygipo
from hygipo_crazyflie import (Bridge, BridgeConfig, FlightAbort, FlightInterface, MlpPolicy,
                              learner_command_limit, serve)

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


class FakeCrazyflie(FlightInterface):
    """A simulated vehicle stepped at 200 Hz between setpoints, on a fake clock."""

    def __init__(self):
        self.sim = hygipo.Simulator(1.0, 1.0)
        self.t = 0.0
        self.x = self.sim.start_state.copy()
        self.events, self.commands = [], []
        self.link_lost_after, self.stale_after, self.interrupt_after = None, None, None
        self.velocity = np.zeros(3)

    # clock used by the bridge
    def clock(self):
        return self.t

    def sleep(self, dt):
        for _ in range(int(round(dt / 0.005))):
            self.x = self.sim.step(self.x, self.velocity)
        self.t += dt

    def take_off(self, position):
        self.events.append("take_off")
        self.x = self.sim.start_state.copy()
        self.x[:3] = position

    def go_to(self, position):
        self.events.append("go_to")
        self.x = self.sim.start_state.copy()
        self.x[:3] = position
        self.velocity = np.zeros(3)

    def state(self):
        n = len(self.commands)
        if self.interrupt_after is not None and n >= self.interrupt_after:
            raise KeyboardInterrupt
        stamp = self.t if self.stale_after is None or n < self.stale_after else self.t - 1.0
        return self.x[:3].copy(), self.x[3:12].reshape(3, 3), self.x[12:15].copy(), self.x[15:].copy(), stamp

    def send_full_state(self, position, velocity):
        self.commands.append(("full_state", np.array(position), np.array(velocity)))
        self.velocity = np.array(velocity)

    def send_velocity_world(self, velocity):
        self.commands.append(("velocity", None, np.array(velocity)))
        self.velocity = np.array(velocity)

    def link_ok(self):
        return self.link_lost_after is None or len(self.commands) < self.link_lost_after

    def land(self):
        self.events.append("land")

    def stop_motors(self):
        self.events.append("motors_off")


def request(theta, waypoint=(0.5, 0.6, 0.9), horizon=100, start=(0.0, 0.0, 0.5)):
    sim = hygipo.Simulator()
    x0 = sim.start_state.copy()
    x0[:3] = start
    ref = np.zeros(18)
    ref[:3] = waypoint
    policy = {"format": "hygipo-policy", "version": 1, "layers": [21, 32, 32, 3],
              "activation": "tanh", "reference_inputs": [0, 1, 2], "theta": list(theta)}
    return json.dumps({"protocol": "hygipo-rollout", "version": 1, "id": 7, "policy": policy,
                       "start_state": x0.tolist(), "reference": ref.tolist(),
                       "horizon": horizon, "seed": 1})


def make(mode="full_state", learner_limit=2.0, **kw):
    fake = FakeCrazyflie()
    return fake, Bridge(fake, BridgeConfig(mode=mode, **kw), learner_limit, clock=fake.clock,
                        sleep=fake.sleep)


@pytest.fixture(scope="module")
def theta():
    return hygipo.Simulator().initial_parameters(0)


def test_policy_matches_the_library(theta):
    sim = hygipo.Simulator()
    doc = json.loads(request(theta))["policy"]
    x = sim.start_state + 0.1
    np.testing.assert_allclose(MlpPolicy(doc)(x, np.r_[[0.5, 0.6, 0.9], np.zeros(15)]),
                               sim.policy_output(theta, x, [0.5, 0.6, 0.9]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["full_state", "velocity"])
def test_rollout_round_trip_and_command_limit(theta, mode):
    fake, bridge = make(mode, learner_limit=0.3)
    rep = bridge.handle(request(theta))
    assert "error" not in rep, rep
    assert rep["id"] == 7 and len(rep["states"]) == 101 and len(rep["inputs"]) == 100
    assert fake.events[:1] == ["take_off"] and fake.events[-1] == "go_to"  # home between rollouts
    sent = np.array([c[2] for c in fake.commands])
    assert np.abs(sent).max() <= 0.3 + 1e-12
    if mode == "full_state":  # position setpoints integrate the commanded velocity at 50 Hz
        p = np.array([c[1] for c in fake.commands])
        np.testing.assert_allclose(np.diff(p, axis=0), sent[1:] * 0.02, atol=1e-12)
    assert {c[0] for c in fake.commands} == {mode}


def run_abort(fake, bridge, theta):
    rep = bridge.handle(request(theta))
    assert "error" in rep and rep["error"].startswith("FlightAbort")
    assert fake.events[-2:] == ["land", "motors_off"]
    return rep


def test_geofence_breach_lands_then_stops(theta):
    fake, bridge = make(geofence_high=(0.05, 1.5, 1.8))  # x ≤ 5 cm: the flight leaves it
    assert "geofence" in run_abort(fake, bridge, theta)["error"]


def test_lost_link_lands_then_stops(theta):
    fake, bridge = make()
    fake.link_lost_after = 10
    assert "link" in run_abort(fake, bridge, theta)["error"]


def test_stale_state_trips_the_watchdog(theta):
    fake, bridge = make()
    fake.stale_after = 5
    assert "watchdog" in run_abort(fake, bridge, theta)["error"]


def test_ctrl_c_lands_then_stops_and_propagates(theta):
    fake, bridge = make()
    fake.interrupt_after = 3
    with pytest.raises(KeyboardInterrupt):
        bridge.handle(request(theta))
    assert fake.events[-2:] == ["land", "motors_off"]


def test_serve_loop_answers_and_lands_at_end_of_input(theta):
    fake, bridge = make()
    out = io.StringIO()
    serve(bridge, io.StringIO(request(theta, horizon=10) + "\n" + "garbage\n"), out)
    replies = [json.loads(l) for l in out.getvalue().splitlines()]
    assert len(replies[0]["states"]) == 11 and "error" in replies[1]
    assert fake.events[-2:] == ["land", "motors_off"]


def test_bad_config_is_rejected():
    with pytest.raises(ValueError):
        BridgeConfig(mode="attitude").validate()
    with pytest.raises(FlightAbort):
        make()[1].fly(None, np.r_[[5.0, 0, 0.5], np.zeros(15)], np.zeros(18), 10)


def test_reply_inputs_are_the_raw_policy_outputs(theta):
    # Large weights saturate the command: the drone is sent the clipped command, the reply
    # carries the policy's raw output (docs/protocol.md): f_A clamps at the same limit, so the
    # learner linearizes with ∂f/∂u = 0 beyond it, as on the drone; at the clipped value it
    # would treat the command as still acting.
    fake, bridge = make("velocity", learner_limit=0.3)
    rep = bridge.handle(request(np.asarray(theta) * 20.0, horizon=30))
    assert "error" not in rep, rep
    sent = np.array([c[2] for c in fake.commands])
    reported = np.array(rep["inputs"])
    assert np.abs(reported).max() > 0.3  # the clip was active
    np.testing.assert_array_equal(np.clip(reported, -0.3, 0.3), sent)


def test_shutdown_request_lands_and_ends_the_loop(theta):
    fake, bridge = make("velocity")
    lines = [json.dumps(request(theta, horizon=5)), json.dumps({"type": "shutdown"}),
             json.dumps(request(theta, horizon=5))]
    out = io.StringIO()
    serve(bridge, io.StringIO("\n".join(lines) + "\n"), out)
    assert len(out.getvalue().splitlines()) == 1  # the request after the shutdown is not served
    assert not bridge.airborne


def test_limit_must_match_the_learners_command_limit():
    with pytest.raises(ValueError, match="command_limit 2.0"):
        make(max_command=1.0, learner_limit=2.0)
    _, bridge = make(learner_limit=1.5)  # unset: the learner's limit is used
    assert bridge.cfg.max_command == 1.5
    _, bridge = make(max_command=1.5, learner_limit=1.5)
    assert bridge.cfg.max_command == 1.5


def test_learner_command_limit_is_read_from_the_hygipo_config(tmp_path):
    assert learner_command_limit(str(ROOT / "configs" / "paper_hardware.json")) == 2.0
    cfg = tmp_path / "c.json"
    cfg.write_text('{"controller": {"command_limit": 1.25}}')
    assert learner_command_limit(str(cfg)) == 1.25
    cfg.write_text('{"experiment": {"trials": 1}}')
    assert learner_command_limit(str(cfg)) == 2.0  # hygipo's default
    cfg.write_text('{"controller": {"command_limit": 1.0, "command_limit": 2.0}}')
    with pytest.raises(ValueError, match="twice"):
        learner_command_limit(str(cfg))
    cfg.write_text('{"controller": {"command_limit": "fast"}}')
    with pytest.raises(ValueError, match="command_limit"):
        learner_command_limit(str(cfg))


def test_request_with_another_command_limit_is_refused_without_flying(theta):
    fake, bridge = make(learner_limit=1.5)
    rep = bridge.handle(request(theta)[:-1] + ', "command_limit": 2.0}')
    assert "command_limit 2.0 differs" in rep["error"]
    assert fake.commands == []  # nothing flew
    rep = bridge.handle(request(theta, horizon=3)[:-1] + ', "command_limit": 1.5}')
    assert "error" not in rep and len(rep["inputs"]) == 3


def test_hostile_requests_get_error_replies(theta):
    fake, bridge = make()
    for line in (request(theta, horizon=2**32 + 5), request(theta, horizon=0),
                 request(theta).replace('"horizon": 100', '"horizon": 1e999'),
                 request(theta)[:-1] + ', "horizon": 5}', "[1, 2]"):
        rep = bridge.handle(line)
        assert "error" in rep, line[-60:]
    assert fake.commands == []  # nothing flew
