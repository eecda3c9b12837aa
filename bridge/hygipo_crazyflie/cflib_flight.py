"""FlightInterface on a real Crazyflie through Bitcraze's cflib (GPL-3.0; installed only with
this optional package). Not exercised here: no drone is available on the build machine. The
state comes from the onboard estimator (fed by the motion-capture system) via a log block."""
from __future__ import annotations

import threading
import time

import numpy as np

from .bridge import FlightInterface


class CflibFlight(FlightInterface):
    def __init__(self, uri: str, hover_time_s: float = 2.0):
        self.uri, self.hover_time_s = uri, hover_time_s
        self._lock = threading.Lock()
        self._state = None
        self._link = False

    def connect(self) -> None:
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.log import LogConfig
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
        cflib.crtp.init_drivers()
        self._scf = SyncCrazyflie(self.uri, cf=Crazyflie(rw_cache="./cache"))
        self._scf.open_link()
        self._cf = self._scf.cf
        self._link = True
        self._cf.disconnected.add_callback(lambda *_: setattr(self, "_link", False))
        self._cf.connection_lost.add_callback(lambda *_: setattr(self, "_link", False))
        log = LogConfig(name="hygipo", period_in_ms=10)
        for v in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.vx",
                  "stateEstimate.vy", "stateEstimate.vz", "stateEstimate.roll",
                  "stateEstimate.pitch", "stateEstimate.yaw", "gyro.x", "gyro.y", "gyro.z"):
            log.add_variable(v, "float")
        log.data_received_cb.add_callback(self._on_log)
        self._cf.log.add_config(log)
        log.start()

    def _on_log(self, _ts, data, _cfg) -> None:
        from scipy.spatial.transform import Rotation
        d = data
        R = Rotation.from_euler("xyz", [d["stateEstimate.roll"], -d["stateEstimate.pitch"],
                                        d["stateEstimate.yaw"]], degrees=True).as_matrix()
        with self._lock:
            self._state = (np.array([d["stateEstimate.x"], d["stateEstimate.y"], d["stateEstimate.z"]]), R,
                           np.array([d["stateEstimate.vx"], d["stateEstimate.vy"], d["stateEstimate.vz"]]),
                           np.radians([d["gyro.x"], d["gyro.y"], d["gyro.z"]]), time.monotonic())

    def state(self):
        with self._lock:
            if self._state is None:
                raise RuntimeError("no state received yet")
            return self._state

    def link_ok(self) -> bool:
        return self._link

    def take_off(self, position) -> None:
        self._cf.high_level_commander.takeoff(float(position[2]), self.hover_time_s)
        time.sleep(self.hover_time_s + 0.5)
        self.go_to(position)

    def go_to(self, position) -> None:
        self._cf.high_level_commander.go_to(*map(float, position), 0.0, self.hover_time_s)
        time.sleep(self.hover_time_s + 0.5)

    def send_full_state(self, position, velocity) -> None:
        self._cf.commander.send_full_state_setpoint(list(position), list(velocity), [0, 0, 0],
                                                    [0, 0, 0, 1], 0, 0, 0)

    def send_velocity_world(self, velocity) -> None:
        self._cf.commander.send_velocity_world_setpoint(*map(float, velocity), 0.0)

    def land(self) -> None:
        if self._link:
            self._cf.commander.send_notify_setpoint_stop()
            self._cf.high_level_commander.land(0.0, 2.0)
            time.sleep(2.5)

    def stop_motors(self) -> None:
        if self._link:
            self._cf.commander.send_stop_setpoint()
