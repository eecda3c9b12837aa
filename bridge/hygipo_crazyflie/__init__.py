"""hygipo-crazyflie: a bridge from hygipo's external real-system protocol to a Crazyflie.

Separately packaged and optional: the real flight interface uses Bitcraze's cflib, which is
GPL-3.0; hygipo itself (BSD-3-Clause) never imports it. See README.md in this directory.
"""
from .bridge import (Bridge, BridgeConfig, FlightAbort, FlightInterface, MlpPolicy,
                     learner_command_limit, serve)

__all__ = ["Bridge", "BridgeConfig", "FlightAbort", "FlightInterface", "MlpPolicy",
           "learner_command_limit", "serve"]
