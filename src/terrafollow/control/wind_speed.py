"""The ground speed a multicopter can reach along its track in a wind, and the speed it is commanded there.

At the lean limit (ANGLE_MAX) the horizontal thrust is all spent on drag, and the drag acts on the
airspeed, ground velocity minus wind (``vehicle.aero``: the frame model that reproduces SITL). Along a
track of course ``c`` in a steady wind the reachable ground speed is the solution of that balance with
the crab that cancels the crosswind's drag (``aero.max_level_speed_mps(vehicle, alt, wind, c)``); for an
isotropic drag it would be the wind triangle, ``tailwind + sqrt(Va^2 - crosswind^2)`` with Va the still-air
top airspeed (:func:`triangle_ground_speed_mps`). Into a headwind close to the top airspeed the ground
speed is the difference of two near numbers: 1 % of drag is then tens of % of ground speed, so in a wind
the controllers command ``WIND_SPEED_MARGIN`` of it, below the lean, where the vehicle flies the command
and the flight time is the plan's. Turbulence slows a vehicle at the lean (the drag is quadratic: the gusts
add CdA sigma^2 of mean drag), so the reach is taken with the gusts' mean drag.

:class:`LeanLimit` gives the reachable ground speed at any altitude, climb rate and course, from tables
(the preview controller asks it every period): still air, the lean-limited top speed while climbing
(a climb adds thrust at the same lean, a descent takes it); in a wind, the level ground speed of the
exact balance on an altitude x course grid, plus the airspeed the climb adds, turned into ground speed
by the wind triangle's slope. :func:`leg_speeds` gives each mission leg's reach and commanded speed
(``configure_flight`` and ``check``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.vehicle.wind import Wind

WIND_SPEED_MARGIN = 0.9
"""Share of the reachable ground speed commanded in a wind (as ``configure_flight``'s 0.9 of the
lean-limited speed in still air): below the lean the vehicle flies the command."""
MIN_HEADWAY_MPS = 0.5
"""A leg whose reachable ground speed is at most this is refused: no useful headway (m/s)."""
SLOW_SHARE = 0.8
"""A leg commanded below this share of the still-air speed is reported as a slow stretch."""

_TOP_ALT_M = np.arange(-500.0, 6001.0, 500.0)
_TOP_CLIMB_MPS = np.arange(-6.0, 6.01, 1.0)
_COURSE_DEG = np.arange(0.0, 360.01, 5.0)


@functools.lru_cache(maxsize=8)
def _top_speed_table(vehicle: Any) -> NDArray[np.float64]:
    """The vehicle's lean-limited top speed in still air (m/s) on the grid altitude x climb."""
    from terrafollow.vehicle.aero import climbing_top_speed_mps

    return np.stack([np.asarray(climbing_top_speed_mps(vehicle, _TOP_ALT_M, float(c)), float) for c in _TOP_CLIMB_MPS],
                    axis=1)


@functools.lru_cache(maxsize=8)
def _level_ground_table(vehicle: Any, speed_mps: float, from_deg: float, turbulence_mps: float) -> NDArray[np.float64]:
    """The reachable level ground speed (m/s) in the wind (the gusts' mean drag included) on the grid
    altitude x course (one solve)."""
    from terrafollow.vehicle.aero import max_level_speed_mps

    return np.asarray(max_level_speed_mps(vehicle, _TOP_ALT_M[:, None], Wind(speed_mps, from_deg, turbulence_mps),
                                          _COURSE_DEG[None, :]), float)


def _bilinear(table: NDArray[np.float64], gx: NDArray[np.float64], gy: NDArray[np.float64], x: ArrayLike,
              y: ArrayLike) -> NDArray[np.float64]:
    """``table`` on the regular grid ``gx`` x ``gy`` at (x, y), clipped to it; by hand, the controller asks it every
    period (a scipy interpolator costs ~50 us)."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    fx = (np.clip(x, gx[0], gx[-1]) - gx[0]) / (gx[1] - gx[0])
    fy = (np.clip(y, gy[0], gy[-1]) - gy[0]) / (gy[1] - gy[0])
    i = np.minimum(fx.astype(np.int64), gx.size - 2)
    j = np.minimum(fy.astype(np.int64), gy.size - 2)
    fx, fy = fx - i, fy - j
    return ((table[i, j] * (1.0 - fy) + table[i, j + 1] * fy) * (1.0 - fx)
            + (table[i + 1, j] * (1.0 - fy) + table[i + 1, j + 1] * fy) * fx)


def top_speed_mps(vehicle: Any, alt_amsl_m: ArrayLike, climb_mps: ArrayLike) -> NDArray[np.float64]:
    """Lean-limited top horizontal speed in still air (m/s) at ``alt_amsl_m`` while climbing at ``climb_mps``
    (same shape; < 0 descending), bilinear in the vehicle model's steady state
    (``vehicle.aero.climbing_top_speed_mps``; on the SITL model 10.2 m/s level, 12.2 climbing at 4.5 m/s,
    7.6 descending at 5 at 300 m)."""
    return _bilinear(_top_speed_table(vehicle), _TOP_ALT_M, _TOP_CLIMB_MPS, alt_amsl_m, climb_mps)


def wind_components_mps(wind: Wind | None, course_deg: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The steady wind along a track of ``course_deg`` (degrees from north, clockwise): (tailwind, crosswind)
    m/s; tailwind < 0 is a headwind, crosswind > 0 blows from the track's left to its right."""
    c = np.radians(np.asarray(course_deg, float))
    if wind is None:
        return np.zeros_like(c), np.zeros_like(c)
    wx, wy, _ = wind.velocity_enu_mps
    return wx * np.sin(c) + wy * np.cos(c), wx * np.cos(c) - wy * np.sin(c)


def triangle_ground_speed_mps(airspeed_mps: ArrayLike, tailwind_mps: ArrayLike,
                              crosswind_mps: ArrayLike) -> NDArray[np.float64]:
    """The wind triangle: the ground speed along the track at airspeed ``airspeed_mps`` with the crosswind
    compensated, ``tailwind + sqrt(Va^2 - crosswind^2)``; 0 where no airspeed holds the track (|crosswind| >= Va)
    or the headwind exceeds what is left of it."""
    va, tail, cross = np.broadcast_arrays(*(np.asarray(v, float) for v in (airspeed_mps, tailwind_mps, crosswind_mps)))
    along = np.sqrt(np.maximum(va * va - cross * cross, 0.0))
    return np.where(np.abs(cross) < va, np.maximum(tail + along, 0.0), 0.0)


class LeanLimit:
    """The reachable ground speed of ``vehicle`` in ``wind`` (its steady part and its gusts' mean drag; None
    still air), from tables."""

    def __init__(self, vehicle: Any, wind: Wind | None) -> None:
        self.vehicle = vehicle
        self.wind = None if wind is None or wind.calm else wind
        self._level = None if self.wind is None else _level_ground_table(vehicle, self.wind.speed_mps,
                                                                           self.wind.from_deg,
                                                                           self.wind.turbulence_mps)

    def ground_speed_mps(self, alt_amsl_m: ArrayLike, climb_mps: ArrayLike, course_deg: ArrayLike) -> NDArray[np.float64]:
        """The top ground speed (m/s) at ``alt_amsl_m`` climbing at ``climb_mps`` along ``course_deg`` (broadcast)."""
        top = top_speed_mps(self.vehicle, alt_amsl_m, climb_mps)
        if self.wind is None:
            return top
        course = np.mod(np.asarray(course_deg, float), 360.0)
        level = _bilinear(self._level, _TOP_ALT_M, _COURSE_DEG, alt_amsl_m, course)
        va = top_speed_mps(self.vehicle, alt_amsl_m, 0.0)
        _, cross = wind_components_mps(self.wind, course)
        # the airspeed a climb adds (a descent takes) moves the ground speed by the triangle's slope Va / along
        slope = va / np.maximum(np.sqrt(np.maximum(va * va - cross * cross, 0.0)), 1e-3)
        return np.where(level > 0, np.maximum(level + np.minimum(slope, 3.0) * (top - va), 0.0), 0.0)


@dataclass(frozen=True)
class LegSpeed:
    """One mission leg (WP``leg`` -> WP``leg + 1``) in the wind: its course (deg from north), the wind along it
    (``tailwind_mps`` < 0 a headwind) and across it, the altitude its reach is taken at (m AMSL, its lowest
    planned), the reachable ground speed (``reach_mps``, 0: no track held) and the commanded one (m/s)."""

    leg: int
    course_deg: float
    tailwind_mps: float
    crosswind_mps: float
    alt_amsl_m: float
    reach_mps: float
    speed_mps: float

    @property
    def headway(self) -> bool:
        """The vehicle makes useful headway along it (reach above ``MIN_HEADWAY_MPS``)."""
        return self.reach_mps > MIN_HEADWAY_MPS


def leg_speeds(vehicle: Any, wind: Wind | None, courses_deg: ArrayLike, alts_amsl_m: ArrayLike, speed_mps: float,
               margin: float = WIND_SPEED_MARGIN) -> tuple[LegSpeed, ...]:
    """Each leg's reach in ``wind`` (the exact balance, level, at its altitude) and commanded speed: the still-air
    command ``speed_mps`` or ``margin`` of the reach, whichever is lower."""
    from terrafollow.vehicle.aero import max_level_speed_mps

    courses = np.asarray(courses_deg, float).reshape(-1)
    alts = np.broadcast_to(np.asarray(alts_amsl_m, float), courses.shape)
    if courses.size == 0:
        return ()
    reach = np.asarray(max_level_speed_mps(vehicle, alts, wind, courses) if wind is not None
                       else max_level_speed_mps(vehicle, alts), float)
    tail, cross = wind_components_mps(wind, courses)
    return tuple(LegSpeed(leg=k, course_deg=float(courses[k]), tailwind_mps=float(tail[k]),
                          crosswind_mps=float(cross[k]), alt_amsl_m=float(alts[k]), reach_mps=float(reach[k]),
                          speed_mps=float(min(speed_mps, margin * reach[k]))) for k in range(courses.size))


def course_deg(east_m: ArrayLike, north_m: ArrayLike) -> NDArray[np.float64]:
    """The course (degrees from north, clockwise, [0, 360)) of a displacement (east, north)."""
    return np.mod(np.degrees(np.arctan2(np.asarray(east_m, float), np.asarray(north_m, float))), 360.0)


def changed(old: Wind | None, new: Wind | None, speed_mps: float = 1.0, direction_deg: float = 20.0,
            min_speed_mps: float = 3.0) -> bool:
    """Whether the wind estimate ``new`` differs enough from ``old`` to re-plan: the speed by more than
    ``speed_mps``, or the direction by more than ``direction_deg`` where either is at least ``min_speed_mps``."""
    a = 0.0 if old is None else old.speed_mps
    b = 0.0 if new is None else new.speed_mps
    if abs(a - b) > speed_mps:
        return True
    if max(a, b) < min_speed_mps or old is None or new is None:
        return False
    turn = abs((new.from_deg - old.from_deg + 180.0) % 360.0 - 180.0)
    return turn > direction_deg and not math.isclose(turn, direction_deg)
