"""One flight, one configuration: the commanded speed, vertical limit and vehicle every command flies with.

``fly``, ``simulate``, ``check``, ``experiment`` and ``replay --closed-loop`` all call
:func:`configure_flight`, so that the same options give the same controller everywhere: a flight
``check`` plans is the flight ``simulate`` flies and ``fly`` commands. Its rules:

- **Speed.** The horizontal speed is at most ``speed_margin`` x the vehicle's lean-limited level
  speed at the start altitude (``vehicle.aero.max_level_speed_mps``): beyond the lean limit ArduCopter
  ignores direction changes (the attitude controller has no authority left to turn), and a gust or a
  climb eats the rest. 0.9 keeps 10 % for both; it is what `fly` has always commanded on SITL.
- **Vertical.** The controller's vertical limit is at most the hard climb and descent limits (the
  preview plans its climbs with it: a plan above the hard limit would be clipped in flight).
- **Steering.** Real flight follows the leg with cross-track correction (``require_leg``): ArduCopter
  ignores direction changes while lean-saturated, which waypoint steering relies on.
- **Wind.** In a ``wind`` each leg's reachable ground speed is the lean's along its course
  (:mod:`~terrafollow.control.wind_speed`: the drag on the airspeed, the crosswind compensated, the gusts' mean
  drag added), taken at the leg's lowest altitude (the densest air, the slowest); the command there is at most
  ``WIND_SPEED_MARGIN`` of it. The preview controller is given the wind and plans its speed sample by sample
  from it; the paper's controller flies one speed, so it flies the slowest leg's. A leg without headway is for
  ``check`` to refuse.

Applying it twice gives the same configuration (``fly.json`` records the result, and
``replay --closed-loop`` configures it again).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from terrafollow.control.interface import ControllerSpec
from terrafollow.control.wind_speed import SLOW_SHARE, WIND_SPEED_MARGIN, LegSpeed, leg_speeds
from terrafollow.errors import ConfigurationError
from terrafollow.vehicle.aero import max_level_speed_mps
from terrafollow.vehicle.params import VehicleParams
from terrafollow.vehicle.wind import Wind

SPEED_MARGIN = 0.9
DEFAULT_CROSS_TRACK_GAIN_PER_S = 0.2


@dataclass(frozen=True)
class FlightConfiguration:
    """The controller as built and the vehicle it flies.

    params: the controller's parameters with the speed and vertical limit applied; vehicle: the
    vehicle model; speed_mps: the commanded horizontal speed limit, m/s; reach_mps: the lean-limited
    level speed at ``start_alt_amsl_m``, m/s; wind: the steady wind planned for (None still air);
    legs: each mission leg's reach and command in it (empty without a wind); notes: what was changed and
    why, one line each.
    """

    params: ControllerSpec
    vehicle: VehicleParams
    speed_mps: float
    reach_mps: float
    start_alt_amsl_m: float
    speed_margin: float
    notes: tuple[str, ...] = ()
    wind: Wind | None = None
    legs: tuple[LegSpeed, ...] = ()


def configure_flight(params: ControllerSpec, vehicle: VehicleParams, start_alt_amsl_m: float, *,
                     speed_margin: float = SPEED_MARGIN, max_horizontal_mps: float = math.inf,
                     max_climb_mps: float = math.inf, max_descent_mps: float = math.inf,
                     require_leg: bool = False, wind: Wind | None = None, leg_courses_deg: Sequence[float] = (),
                     leg_alts_amsl_m: Sequence[float] = ()) -> FlightConfiguration:
    """The configuration ``params`` fly on ``vehicle`` from ``start_alt_amsl_m`` (m AMSL, sets the air
    density of the lean-limited speed), within the hard limits given (m/s), in a ``wind`` (steady, and the
    mean drag of its turbulence, which slows a vehicle at the lean) along legs of ``leg_courses_deg`` (deg from
    north) whose lowest altitudes are ``leg_alts_amsl_m`` (m AMSL)."""
    if not 0 < speed_margin <= 1:
        raise ConfigurationError(f"speed margin must be in (0, 1], got {speed_margin!r}")
    if not math.isfinite(start_alt_amsl_m):
        raise ConfigurationError(f"start altitude {start_alt_amsl_m!r} m is not a number")
    notes: list[str] = []
    reach = float(max_level_speed_mps(vehicle, start_alt_amsl_m))
    wanted = float(np.max(np.asarray(params.max_v_hor_mps, float)))
    speed = min(wanted, speed_margin * reach, max_horizontal_mps)
    if speed < wanted:
        notes.append(f"asked {wanted:g} m/s but the vehicle reaches {reach:.1f} m/s at ANGLE_MAX "
                     f"{vehicle.angle_max_deg:g} deg and {start_alt_amsl_m:.0f} m AMSL: commanding {speed:.1f} m/s "
                     f"({speed_margin:g}x; beyond the lean limit ArduCopter ignores direction changes)")
    v_ver = float(np.max(np.asarray(params.max_v_ver_mps, float)))
    vertical = min(v_ver, max_climb_mps, max_descent_mps)
    if vertical < v_ver:
        notes.append(f"vertical limit {v_ver:g} m/s bounded by the hard limits (climb {max_climb_mps:g}, "
                     f"descent {max_descent_mps:g} m/s): {vertical:g} m/s")
    if wind is not None and wind.calm:
        wind = None
    legs: tuple[LegSpeed, ...] = ()
    if wind is not None:
        if len(leg_courses_deg) == 0 or len(leg_courses_deg) != len(leg_alts_amsl_m):
            raise ConfigurationError("a wind needs the legs' courses and altitudes to plan the speed along them")
        legs = leg_speeds(vehicle, wind, leg_courses_deg, leg_alts_amsl_m, speed)
        notes.extend(_wind_notes(wind, legs, speed))
        if params.name == "preview":
            # the wind known before take-off, its gusts' mean drag included: a gust front (Wind.front) is not forecast
            changes_wind: dict[str, object] = {"wind": replace(wind, front=None)}
        else:
            slowest = min((leg.speed_mps for leg in legs if leg.headway), default=speed)   # check refuses the rest
            if slowest < speed:
                notes.append(f"the paper's controller flies one speed: {slowest:.1f} m/s, the slowest leg's in the wind")
            speed = min(speed, slowest)
            changes_wind = {}
    else:
        changes_wind = {}
    changes: dict[str, object] = {"max_v_hor_mps": _capped(params.max_v_hor_mps, speed),
                                  "max_v_ver_mps": _capped(params.max_v_ver_mps, vertical), **changes_wind}
    if require_leg and (params.steering != "leg" or getattr(params, "cross_track_gain_per_s", 0.0) <= 0):
        gain = getattr(params, "cross_track_gain_per_s", 0.0)
        gain = gain if gain > 0 else DEFAULT_CROSS_TRACK_GAIN_PER_S
        notes.append(f"flying steering='leg' with cross-track gain {gain:g} /s instead of steering="
                     f"{params.steering!r}: ArduCopter ignores direction changes while lean-saturated")
        changes.update(steering="leg", cross_track_gain_per_s=gain)
    return FlightConfiguration(params=replace(params, **changes), vehicle=vehicle, speed_mps=speed, reach_mps=reach,
                               start_alt_amsl_m=float(start_alt_amsl_m), speed_margin=speed_margin, notes=tuple(notes),
                               wind=wind, legs=legs)


def _wind_notes(wind: Wind, legs: tuple[LegSpeed, ...], speed_mps: float) -> list[str]:
    """One line naming the legs the wind slows (commanded below ``SLOW_SHARE`` of the still-air ``speed_mps``)."""
    slow = [f"leg {leg.leg} {leg.speed_mps:.1f} m/s (reach {leg.reach_mps:.1f})" for leg in legs
            if leg.speed_mps < SLOW_SHARE * speed_mps]
    if not slow:
        return []
    return [f"wind {wind.speed_mps:g} m/s from {wind.from_deg:g} deg: the lean-limited ground speed slows "
            + ", ".join(slow) + f" ({WIND_SPEED_MARGIN:g}x the reach, instead of {speed_mps:.1f} m/s)"]


def _capped(value, cap: float):
    """``value`` (scalar or (N,)) at most ``cap``, in the same shape."""
    return np.minimum(value, cap) if np.ndim(value) else min(float(value), cap)


def leg_geometry(terrain, mission, agl_m) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Each mission leg's course (deg from north) and lowest planned altitude (m AMSL: the DEM ground at its lower
    end plus the lowest of ``agl_m``; where the air is densest, the lean-limited speed lowest). ``terrain``: anything
    with ``height_m(lat, lon)``."""
    from terrafollow.control.terrain_following import Route
    from terrafollow.control.wind_speed import course_deg
    from terrafollow.geodesy import LocalFrame

    frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
    unit = Route.from_mission(mission, frame).leg_unit
    ground = np.array([_height_or_nan(terrain, la, lo) for la, lo in zip(mission.lat_deg, mission.lon_deg)])
    # a waypoint off the DEM (check reports it) takes the lowest ground known: the densest air, the slowest
    ground = np.where(np.isfinite(ground), ground, np.nanmin(ground) if np.isfinite(ground).any() else 0.0)
    lows = np.minimum(ground[1:], ground[:-1]) + float(np.min(np.asarray(agl_m, float)))
    return tuple(float(c) for c in course_deg(unit[:, 0], unit[:, 1])), tuple(float(a) for a in lows)


def legs_for_wind(terrain, mission, agl_m, wind: Wind | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """:func:`leg_geometry` where a ``wind`` needs it (``configure_flight``'s ``leg_courses_deg``,
    ``leg_alts_amsl_m``), none in still air, where the configuration does not use the legs."""
    return leg_geometry(terrain, mission, agl_m) if wind is not None else ((), ())


def _height_or_nan(terrain, lat_deg: float, lon_deg: float) -> float:
    """The DEM ground at a waypoint, NaN where the DEM has none."""
    from terrafollow.errors import TerrafollowError

    try:
        return float(terrain.height_m(float(lat_deg), float(lon_deg)))
    except TerrafollowError:
        return math.nan
