"""mfrl.protocol: the simulator contract, errors, and (over Zenoh) keys and messages."""
from .errors import (ConfigError, InvalidRequest, MfrlError, ProtocolError, SimulatorError,
                     SimulatorTimeout, SimulatorUnavailable)
from .simulator import Simulator, SimulatorInfo, State, StateSpace, Transition

__all__ = [
    "ConfigError", "InvalidRequest", "MfrlError", "ProtocolError", "SimulatorError",
    "SimulatorTimeout", "SimulatorUnavailable", "Simulator", "SimulatorInfo", "State",
    "StateSpace", "Transition",
]
