"""MAVLink runtime for real flight (``fly``) and the ArduCopter GUIDED emulator (``Emulator``).

Importing ``terrafollow.link.mav`` (which everything that talks MAVLink does) selects MAVLink 2
framing for pymavlink (``MAVLINK20=1``). Names are imported on first use (PEP 562), so that a
command line's ``--help`` and its light modules (``limits``, ``autopilot``) load no pymavlink.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from terrafollow._lazy import lazy_attributes

if TYPE_CHECKING:
    from terrafollow.link.config import FlyConfig
    from terrafollow.link.emulator import Emulator, EmulatorConfig, Faults, TruthSample
    from terrafollow.link.fly import fly
    from terrafollow.link.limits import CommandLimits, LimitedCommand, limit_command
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

_MODULE_OF = {"FlyConfig": "config", "Emulator": "emulator", "EmulatorConfig": "emulator", "Faults": "emulator",
              "TruthSample": "emulator", "fly": "fly", "CommandLimits": "limits", "LimitedCommand": "limits",
              "limit_command": "limits", **{name: "outcome" for name in (
                  "EXIT_AUTOPILOT_REFUSED", "EXIT_CODES", "EXIT_COMPLETE", "EXIT_LINK_LOST", "EXIT_PILOT_TAKEOVER",
                  "EXIT_PREFLIGHT_REFUSED", "EXIT_SAFETY_STOP", "FlyResult", "LoopTiming")}}
__all__ = sorted(_MODULE_OF)


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _MODULE_OF)
