"""What a terrain-adjusted plan must satisfy, and its refusal: light (no numerics), for the command line.

See :mod:`terrafollow.planning.planner` for how a plan is made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.safety.preflight import PAPER_ERROR_BOUND_M

PLAN_SUFFIXES = (".plan", ".waypoints", ".txt", ".kml", ".csv")
"""File extensions a plan is written as (QGroundControl, QGC WPL 110 twice, KML, CSV)."""

DEFAULT_MAX_ITEMS = 500
"""Conservative default of the autopilot's mission storage, items including home.

ArduPilot stores 15-byte records in the board's mission storage area (AP_Mission: (area - 4) / 15
items, home included): about 700 on 16 kB-storage boards such as the Pixhawk 1, fewer on the old
4 kB-EEPROM APM boards, thousands with BRD_SD_MISSION on an SD card. ArduCopter answers a larger
upload with MAV_MISSION_NO_SPACE."""

DEFAULT_TERRAIN_SPACING_M = 100
"""ArduPilot's TERRAIN_SPACING default, m: the grid a terrain-frame plan is made for unless told otherwise."""

FRAMES = ("relative", "amsl", "terrain")

DEFAULT_SPEED_MPS = 10.0
"""ArduCopter's WPNAV_SPEED default, 1000 cm/s: the mission speed when neither the user nor the file gives one."""


class PlanError(TerrafollowError):
    """The mission cannot be planned as asked; the message names the point or the limit."""


@dataclass(frozen=True)
class PlanParams:
    """What the planned mission must satisfy (SI units).

    ``agl_m``: wanted height above the DEM ground; ``tolerance_m``: allowed deviation either way;
    ``frame``: "relative" (MAV_FRAME_GLOBAL_RELATIVE_ALT, heights above home = the DEM height at
    the take-off point, as QGroundControl plans), "amsl" (MAV_FRAME_GLOBAL, heights in the DEM's
    vertical datum) or "terrain" (MAV_FRAME_GLOBAL_TERRAIN_ALT: heights above ArduPilot's own terrain
    grid of ``terrain_spacing_m`` (TERRAIN_SPACING), which the autopilot follows itself; waypoints
    are added only where the grid would cut a ridge, :mod:`terrafollow.planning.terrain_frame`); ``speed_mps``: horizontal speed (None: the mission file's, else WPNAV_SPEED's
    default 10 m/s); ``step_m``: ground sampling (None: min(2 m, half the DEM cell));
    ``min_clearance_m`` and ``gnss_error_m``: as ``check``; ``dem_accuracy_m``: the DEM product's
    stated vertical accuracy (1-sigma, e.g. from its metadata), 0 when not known; ``max_items``:
    the autopilot's mission storage (see :data:`DEFAULT_MAX_ITEMS`).
    """

    agl_m: float = 40.0
    tolerance_m: float = 5.0
    frame: str = "relative"
    speed_mps: float | None = None
    step_m: float | None = None
    min_clearance_m: float = PAPER_ERROR_BOUND_M
    gnss_error_m: float = 3.0
    dem_accuracy_m: float = 0.0
    max_items: int = DEFAULT_MAX_ITEMS
    terrain_spacing_m: int = DEFAULT_TERRAIN_SPACING_M

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("frame", "terrain_spacing_m") or value is None:
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigurationError(f"plan {f.name} must be a finite number, got {value!r}")
        for name in ("agl_m", "tolerance_m", "speed_mps", "step_m"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ConfigurationError(f"plan {name} must be > 0, got {value!r}")
        for name in ("min_clearance_m", "gnss_error_m", "dem_accuracy_m"):
            if getattr(self, name) < 0:
                raise ConfigurationError(f"plan {name} must be >= 0, got {getattr(self, name)!r}")
        if self.frame not in FRAMES:
            raise ConfigurationError(f"plan frame must be one of {', '.join(FRAMES)}, got {self.frame!r}")
        if not (isinstance(self.terrain_spacing_m, int) and 0 < self.terrain_spacing_m <= 32767):
            raise ConfigurationError("plan terrain_spacing_m (TERRAIN_SPACING) must be a whole number of metres in "
                                     f"1..32767, got {self.terrain_spacing_m!r}")
        if int(self.max_items) != self.max_items or self.max_items < 3:
            raise ConfigurationError(f"plan max_items must be an integer >= 3, got {self.max_items!r}")


