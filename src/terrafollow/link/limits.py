"""Hard limits applied to every velocity command ``fly`` sends, whatever the controller asked for."""

from __future__ import annotations

import math
from dataclasses import dataclass

from terrafollow.errors import ConfigurationError


@dataclass(frozen=True)
class CommandLimits:
    """Bounds on one velocity command (ENU, up positive).

    min_clearance_m: below this height above the DEM ground no descent is ever commanded and the
        vertical command is at least ``clearance_climb_mps`` up.
    ceiling_agl_m: legal ceiling above the DEM ground (120 m in EU/US rules): no climb above it.
    max_climb_mps, max_descent_mps: vertical speed bounds (both > 0); default the paper's 5 m/s.
        ArduCopter's GUIDED does not clamp velocity setpoints to WPNAV_SPEED_UP/DN (they only
        raise its acceleration limits above them), so these bounds are the ones that hold.
    max_horizontal_mps: horizontal speed bound (> 0), what the vehicle can actually reach.
    """

    min_clearance_m: float = 10.0
    ceiling_agl_m: float = 120.0
    max_climb_mps: float = 5.0
    max_descent_mps: float = 5.0
    max_horizontal_mps: float = 10.0
    clearance_climb_mps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("min_clearance_m", "ceiling_agl_m", "max_climb_mps", "max_descent_mps",
                     "max_horizontal_mps", "clearance_climb_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigurationError(f"command limits: {name} must be finite and > 0, got {v!r}")
        if self.ceiling_agl_m <= self.min_clearance_m:
            raise ConfigurationError(
                f"command limits: ceiling {self.ceiling_agl_m} m AGL must be above the minimum clearance "
                f"{self.min_clearance_m} m")
        if self.clearance_climb_mps > self.max_climb_mps:
            raise ConfigurationError("command limits: clearance_climb_mps exceeds max_climb_mps")


@dataclass(frozen=True)
class LimitedCommand:
    """The command after limits; ``reasons`` names every limit that changed it (empty if none)."""

    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    reasons: tuple[str, ...]


def limit_command(v_east_mps: float, v_north_mps: float, v_up_mps: float, agl_m: float | None,
                  limits: CommandLimits) -> LimitedCommand:
    """Apply ``limits`` to one ENU velocity command at height ``agl_m`` above the DEM ground.

    ``agl_m`` None (no valid ground) means the height is unknown: descent is refused. Non-finite
    inputs become 0 horizontally and the vertical command never goes down.
    """
    reasons: list[str] = []
    ve, vn, vu = float(v_east_mps), float(v_north_mps), float(v_up_mps)
    if not (math.isfinite(ve) and math.isfinite(vn)):
        ve = vn = 0.0
        reasons.append("non-finite horizontal command")
    if not math.isfinite(vu):
        vu = 0.0
        reasons.append("non-finite vertical command")
    speed = math.hypot(ve, vn)
    if speed > limits.max_horizontal_mps:
        scale = limits.max_horizontal_mps / speed
        ve, vn = ve * scale, vn * scale
        reasons.append("horizontal speed")
    if vu > limits.max_climb_mps:
        vu = limits.max_climb_mps
        reasons.append("max climb")
    if vu < -limits.max_descent_mps:
        vu = -limits.max_descent_mps
        reasons.append("max descent")
    if agl_m is None or not math.isfinite(agl_m):
        if vu < 0:
            vu = 0.0
            reasons.append("no descent without ground height")
    else:
        if agl_m < limits.min_clearance_m and vu < limits.clearance_climb_mps:
            vu = limits.clearance_climb_mps
            reasons.append("minimum clearance")
        elif agl_m >= limits.ceiling_agl_m and vu > 0:
            vu = 0.0
            reasons.append("ceiling")
    return LimitedCommand(ve, vn, vu, tuple(reasons))
