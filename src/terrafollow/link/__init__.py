"""MAVLink runtime for real flight (``fly``) and the ArduCopter GUIDED emulator (``Emulator``).

Importing this package selects MAVLink 2 framing for pymavlink (``MAVLINK20=1``).
"""

from terrafollow.link.config import FlyConfig
from terrafollow.link.emulator import Emulator, EmulatorConfig, Faults, TruthSample
from terrafollow.link.fly import fly
from terrafollow.link.outcome import (
    EXIT_AUTOPILOT_REFUSED,
    EXIT_CODES,
    EXIT_COMPLETE,
    EXIT_LINK_LOST,
    EXIT_PILOT_TAKEOVER,
    EXIT_PREFLIGHT_REFUSED,
    EXIT_SAFETY_STOP,
    FlyResult,
    LoopTiming,
)
from terrafollow.link.limits import CommandLimits, LimitedCommand, limit_command

__all__ = [
    "EXIT_AUTOPILOT_REFUSED", "EXIT_CODES", "EXIT_COMPLETE", "EXIT_LINK_LOST", "EXIT_PILOT_TAKEOVER",
    "EXIT_PREFLIGHT_REFUSED", "EXIT_SAFETY_STOP", "CommandLimits", "Emulator", "EmulatorConfig", "Faults",
    "FlyConfig", "FlyResult", "LimitedCommand", "LoopTiming", "TruthSample", "fly", "limit_command",
]
