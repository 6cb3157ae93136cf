"""A preview terrain follower: it plans over the DEM ahead instead of reacting to one point.

The paper's controller (``terrain_following``) sees the ground at one point a few metres ahead and
stops horizontally while its vertical command saturates. The route is known, so this controller
reads the whole ground profile along it once (:class:`~terrafollow.control.route_profile.RouteProfile`)
and, every control period:

0. **Flown path** (once, :func:`rounded_route`): each inner corner becomes the arc tangent to both legs
   that passes ``corner_error_m`` inside the waypoint; the plan reads the ground along the path the
   vehicle can fly, and it keeps ``sqrt(a R)`` on the arc instead of nearly stopping at the waypoint.
1. **Speed caps** (once): at every sample the horizontal speed at which the wanted height smoothed over
   ``smoothing_m`` (a moving average, lifted above the floor) and the ground climb or descend within
   ``climb_fraction * max_v_ver_mps`` (``v <= v_up / slope``), with vertical acceleration within ``accel_z_mps2``
   (``h'' v^2 <= a_z``), the arc speeds, the lean-limited speed of the vehicle at the planned altitude and the
   climb the plan flies there (:func:`top_speed_mps`: a climb adds thrust at the same lean, a descent takes it),
   the final-waypoint speed, and zero a stand-off before the first sample without valid terrain. Speeding up or
   braking on a slope changes the climb by ``slope x acceleration``: there the horizontal acceleration is cut to
   keep that within half of ``accel_z_mps2``. The caps' own speed profile sets the plan's flight time.
2. **Plan** (fixed by the route, computed once): height and speed optimised together
   (:mod:`~terrafollow.control.optimal_flight`, IPOPT): the least time-weighted mean-square deviation from the
   wanted ``ground + AGL`` within the speed caps, ``climb_fraction`` of the climb limit, the vertical acceleration
   and jerk limits (raised by ArduCopter's overspeed gain at the climb it flies) and the horizontal acceleration,
   from a hover at the start, in no more time than the caps' profile takes, and never below a floor: the DEM
   ground plus ``floor_fraction * AGL`` and the clearance envelope (the highest the ground between DEM cells can
   be, see :mod:`~terrafollow.control.route_profile`). It slows where the terrain is hard to follow and spends
   less time where it is easy. Its speed becomes the caps. With terrain missing along the route (or no optimal
   flight) the plan is the height alone at the caps' speed profile, which stops before the gap
   (:mod:`~terrafollow.control.height_plan`, a sparse QP, Clarabel); ``plan_method`` says which. The control
   period reads the plan's height and slope on a 1 m grid (``FINE_STEP_M``).
3. **Speed profile** (every period, over a horizon sized from the stopping distance from the
   highest cap): a backward pass (braking ``decel_hor_mps2``) and a forward pass (acceleration
   ``accel_hor_mps2``), the classic velocity planner, both as cumulative minima
   (``v_k^2 = min_j (cap_j^2 + 2 a |s_j - s_k|)``), so a period is array slicing and two
   ``minimum.accumulate``. The command is the planned speed where the vehicle will be
   ``speed_lead_s`` ahead (the autopilot's horizontal lag, :func:`horizontal_lag_s`; off the leg,
   counted from its real distance to the target waypoint; speeding up, half of it, the square-root
   controller's ``1 / gain``, and where a slope cuts the acceleration no more than that share of it above the
   current speed), and never more than ``LEAN_COMMAND_MARGIN`` above the lean-limited speed at the climb the
   feed-forward asks: the vehicle slows smoothly before a steep stretch and accelerates back after it.
4. **Tracking**: climb rate = feed-forward (the plan's slope ``ff_lead_s`` ahead times the current
   ground speed: the plan's climb when the command takes effect, :func:`vertical_lead_s`) + ``kp`` x (planned
   height where the sensed altitude belongs, ``sensing_lag_s`` back, minus the sensed altitude), clamped to
   ``max_v_ver_mps``. Off the route by more than three times the vehicle's position noise (after a corner) the
   plan is shifted by the ground under the vehicle minus the route's (one DEM query in such periods; the paper's
   controller makes one every period).

Waypoint sequencing and steering (leg following, final-waypoint speed) are the paper controller's, which
this class extends, along the flown path; on an arc the command points where the path will point
``turn_lead_s`` ahead. Safe degradation: no terrain ahead -> the speed caps stop the vehicle before it
and the vertical command never descends while missing terrain lies within the horizon.

Batched over N vehicles like the paper's controller; the parameters marked (N,) may be per-vehicle
arrays (one plan is computed per distinct combination), so a tuning grid is one object. The ground
speed is estimated from successive positions blended with the speed commanded (the observation
carries no velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.control.fusion import FusionParams, FusionStatus, MapFusion, beam_along_m
from terrafollow.control.height_plan import optimal_height_m
from terrafollow.control.optimal_flight import FlightLimits, OptimalFlight, OptimalFlightError, optimal_flight
from terrafollow.control.pd import PAPER_MAX_V_VER_MPS, PAPER_PERIOD_S
from terrafollow.control.rounded_route import arc_heading, rounded_route
from terrafollow.control.route_profile import RouteProfile
from terrafollow.control.speed_profile import accel_passes
from terrafollow.control.wind_speed import WIND_SPEED_MARGIN, LeanLimit, top_speed_mps
from terrafollow.control.terrain_following import (
    Command,
    ControllerParams,
    GroundFunction,
    Observation,
    Route,
    Steering,
    TerrainFollowingController,
    _corner_speed2,
)
from terrafollow.errors import ConfigurationError
from terrafollow.vehicle.wind import Wind

_PER_VEHICLE = ("target_agl_m", "max_v_ver_mps", "max_v_hor_mps", "climb_fraction", "accel_z_mps2", "smoothing_m",
                "floor_fraction", "kp", "ff_lead_s", "sensing_lag_s")
_PLAN_KEYS = ("target_agl_m", "max_v_ver_mps", "max_v_hor_mps", "climb_fraction", "accel_z_mps2", "smoothing_m",
              "floor_fraction")
FINE_STEP_M = 1.0
"""Spacing of the plan's tables the control period reads, m."""
LEAN_COMMAND_MARGIN = 0.01
"""The speed command stays within this share above the lean-limited speed at the climb the vehicle is about to fly.
At the lean limit ArduCopter's speed follows the thrust (more on a climb, less on a descent): the ground speed, and
with it the climb the plan asks, then wanders with the vertical command; a command a share above the limit saturates
the lean. 1 % keeps the square-root controller's approach to it quick (it nears a command only asymptotically)."""
DEFAULT_CELL_M = 30.0
"""DEM cell size assumed for the clearance envelope when neither the caller nor the parameters give one, m."""


@dataclass(frozen=True)
class PreviewParams:
    """Parameters of the preview controller (SI units); (N,) marks fields that may be per-vehicle arrays.

    Attributes
    ----------
    target_agl_m (N,) : wanted height above the DEM ground, m.
    max_v_ver_mps (N,) : vertical command clamp, m/s (the paper's 5).
    max_v_hor_mps (N,) : horizontal speed limit, m/s; the vehicle's lean-limited speed also caps it.
    period_s : control period, s.
    climb_fraction (N,) : share of ``max_v_ver_mps`` the plan may demand (the rest is feedback margin).
    accel_z_mps2 (N,) : vertical acceleration the plan may demand, m/s^2 (ArduCopter's WPNAV_ACCEL_Z is 1).
    smoothing_m (N,) : width of the moving average of the wanted height whose climbs set the speed profile the
        height plan is made for, m.
    floor_fraction (N,) : the plan stays above the DEM ground plus this share of the wanted AGL.
    dem_cell_m : DEM cell size for the clearance envelope, m (None: the DEM's own, 30 m if unknown).
    envelope_margin_m : the plan also stays this far above the clearance envelope, m.
    lateral_margin_m : the envelope also covers this far either side of the route (position error), m.
    accel_hor_mps2, decel_hor_mps2 : horizontal acceleration and braking the speed plan uses, m/s^2.
    speed_fraction : share of the lean-limited speed commanded where the terrain allows full speed; a
        little above 1 asks the autopilot for its full lean, so it reaches that speed as soon as the
        paper's 15 m/s command does (ArduCopter caps it at the lean limit).
    step_m : route profile sample spacing, m.
    kp (N,) : feedback gain on the height error, (m/s)/m.
    ff_lead_s (N,) : the feed-forward is the plan's climb this far ahead, s (None: when the command takes effect,
        :func:`vertical_lead_s`).
    sensing_lag_s (N,) : delay of the sensed altitude: the error compares it with the plan this far back, s
        (None: the vehicle's sensing delay plus its altitude-filter lag).
    speed_lead_s : the speed command is the plan this far ahead, s (None: the autopilot's horizontal lag,
        :func:`horizontal_lag_s`: it brakes for a corner or a steep stretch on time instead of late).
    turn_lead_s : on a corner's arc the command points where the path will point this far ahead, s (None: the same lag).
    acceptance_radius_m, steering, cross_track_gain_per_s, approach_accel_mps2, corner_error_m :
        waypoint sequencing and steering, as :class:`~terrafollow.control.ControllerParams` (the approach
        and corner budget is WPNAV_ACCEL, the braking the speed plan uses).
    fusion : the rangefinder fusion (:mod:`~terrafollow.control.fusion`: the plan corrected by the map's error
        measured online, the surface held above); None flies the map alone, whatever the observations carry.
    wind : the wind the plan's speed is made for (:mod:`~terrafollow.control.wind_speed`: the ground speed the
        lean reaches along the track in its steady part and its gusts' mean drag, ``WIND_SPEED_MARGIN`` of it);
        None still air.
        :meth:`PreviewController.set_wind` re-plans the speed for a new estimate in flight.
    """

    name: ClassVar[str] = "preview"
    target_agl_m: ArrayLike = 40.0
    max_v_ver_mps: ArrayLike = PAPER_MAX_V_VER_MPS
    max_v_hor_mps: ArrayLike = 15.0
    period_s: float = PAPER_PERIOD_S
    climb_fraction: ArrayLike = 0.9
    accel_z_mps2: ArrayLike = 1.0
    smoothing_m: ArrayLike = 20.0
    floor_fraction: ArrayLike = 0.8
    dem_cell_m: float | None = None
    envelope_margin_m: float = 0.0
    lateral_margin_m: float = 3.0
    accel_hor_mps2: float = 2.5
    decel_hor_mps2: float = 2.5
    speed_fraction: float = 1.05
    step_m: float = 2.5
    kp: ArrayLike = 1.0
    ff_lead_s: ArrayLike | None = None
    sensing_lag_s: ArrayLike | None = None
    speed_lead_s: float | None = None
    turn_lead_s: float | None = None
    acceptance_radius_m: float = 2.0
    steering: Steering = "leg"
    cross_track_gain_per_s: float = 0.2
    approach_accel_mps2: float = 2.5
    corner_error_m: float = 3.0
    fusion: FusionParams | None = None
    wind: Wind | None = None

    def __post_init__(self) -> None:
        for name in _PER_VEHICLE:
            if getattr(self, name) is None:
                continue
            value = np.asarray(getattr(self, name), dtype=float)
            if value.ndim > 1 or not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ConfigurationError(f"preview controller {name} must be finite, >= 0 and scalar or (N,), "
                                         f"got {value!r}")
        for name in ("target_agl_m", "max_v_ver_mps", "max_v_hor_mps", "climb_fraction", "accel_z_mps2"):
            if np.any(np.asarray(getattr(self, name), float) <= 0):
                raise ConfigurationError(f"preview controller {name} must be > 0")
        if np.any(np.asarray(self.climb_fraction, float) > 1) or np.any(np.asarray(self.floor_fraction, float) > 1):
            raise ConfigurationError("preview controller climb_fraction and floor_fraction must be <= 1")
        for name in ("envelope_margin_m", "lateral_margin_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"preview controller {name} must be >= 0, got {value!r}")
        for name in ("period_s", "accel_hor_mps2", "decel_hor_mps2", "speed_fraction", "step_m",
                     "acceptance_radius_m", "corner_error_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"preview controller {name} must be > 0, got {value!r}")
        if self.speed_fraction > 1.2:
            raise ConfigurationError(f"preview controller speed_fraction must be <= 1.2, got {self.speed_fraction!r}")
        if self.dem_cell_m is not None and not (math.isfinite(self.dem_cell_m) and self.dem_cell_m >= 0):
            raise ConfigurationError(f"preview controller dem_cell_m must be >= 0, got {self.dem_cell_m!r}")
        if self.steering not in ("waypoint", "leg"):
            raise ConfigurationError(f"controller steering must be 'waypoint' or 'leg', got {self.steering!r}")
        if any(v is not None and not (math.isfinite(v) and v >= 0) for v in (self.speed_lead_s, self.turn_lead_s)) \
                or self.cross_track_gain_per_s < 0 or self.approach_accel_mps2 < 0:
            raise ConfigurationError("preview controller speed_lead_s, turn_lead_s, cross_track_gain_per_s and "
                                     "approach_accel_mps2 must be >= 0")

    def build(self, route: Route, ground: GroundFunction, n: int = 1, *, vehicle: Any = None,
              cell_m: float | None = None) -> PreviewController:
        return PreviewController(self, route, ground, n, vehicle=vehicle, cell_m=cell_m)

    def hold_altitude(self) -> ControllerParams:
        """The plain autopilot of a "without adjustment" flight: this one's horizontal behaviour, no vertical law."""
        return self.sequencing()

    def sequencing(self) -> ControllerParams:
        """The paper-controller parameters of this one's waypoint sequencing and steering (no vertical law)."""
        return ControllerParams(target_agl_m=self.target_agl_m, kp=0.0, kd=0.0, look_ahead_m=0.0,
                                max_v_ver_mps=self.max_v_ver_mps, max_v_hor_mps=self.max_v_hor_mps,
                                period_s=self.period_s, stop_fraction=1.0, acceptance_radius_m=self.acceptance_radius_m,
                                steering=self.steering, cross_track_gain_per_s=self.cross_track_gain_per_s,
                                approach_accel_mps2=self.approach_accel_mps2, corner_error_m=self.corner_error_m)


@dataclass(frozen=True)
class RoutePlan:
    """The whole route as the controller plans it from a hover at the start; arrays (K,).

    ``height_m`` planned altitude (DEM datum), ``speed_mps`` planned horizontal speed, ``time_s``
    planned time of arrival, ``clearance_m`` planned height above the clearance envelope,
    ``cap_mps`` the speed cap before the acceleration passes (the optimal flight's speed where the plan is
    one), ``climb_mps`` the planned climb rate,
    ``floor_m`` the floor the plan keeps above (ground plus the floor share of the AGL, or the envelope).
    """

    distance_m: NDArray[np.float64]
    ground_m: NDArray[np.float64]
    envelope_m: NDArray[np.float64]
    height_m: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    cap_mps: NDArray[np.float64]
    climb_mps: NDArray[np.float64]
    time_s: NDArray[np.float64]
    clearance_m: NDArray[np.float64]

    @property
    def flight_time_s(self) -> float:
        return float(self.time_s[-1])


def _box(x: NDArray[np.float64], size: int) -> NDArray[np.float64]:
    from scipy.ndimage import uniform_filter1d

    return uniform_filter1d(x, size=size, mode="nearest") if size > 1 else x


def _fill_invalid(x: NDArray[np.float64], valid: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Invalid samples take the nearest valid sample's value (the plan needs a height everywhere)."""
    if valid.all() or not valid.any():
        return np.where(valid, x, 0.0) if not valid.any() else x
    idx = np.arange(x.size)
    good = np.flatnonzero(valid)
    nearest = good[np.clip(np.searchsorted(good, idx), 0, good.size - 1)]
    before = good[np.clip(np.searchsorted(good, idx) - 1, 0, good.size - 1)]
    pick = np.where(np.abs(before - idx) < np.abs(nearest - idx), before, nearest)
    return x[pick]


def _arrival_s(distance_m: NDArray[np.float64], speed_mps: NDArray[np.float64]) -> NDArray[np.float64]:
    """When each sample is passed (s) at ``speed_mps`` (constant acceleration between samples); inf past a stop."""
    mean = 0.5 * (speed_mps[1:] + speed_mps[:-1])
    dt = np.where(mean > 0, np.diff(distance_m) / np.maximum(mean, 1e-9), np.inf)
    return np.concatenate(([0.0], np.cumsum(dt)))


def horizontal_lag_s(vehicle: Any) -> float:
    """How far (s) ArduCopter's horizontal velocity trails a changing command: WPNAV_ACCEL / PSC_JERK_XY to build
    the acceleration at the jerk limit, and as much again for the square-root controller whose gain is
    PSC_JERK_XY / WPNAV_ACCEL (1 s on the default parameters)."""
    return 2.0 * float(vehicle.wpnav_accel_mps2) / float(vehicle.psc_jerk_xy_mps3)


def vertical_lead_s(vehicle: Any) -> float:
    """How far (s) the vehicle's climb rate trails a climb command: the command latency, AC_PosControl's shaping
    (the desired climb follows a ramp WPNAV_ACCEL_Z / PSC_JERK_Z behind, the square-root controller's 1 / gain)
    and the climb's response to its target (``VehicleParams.vertical_response_lag_s``): 0.43 s on the defaults.
    The feed-forward is the plan's climb that far ahead."""
    return float(vehicle.command_latency_s + vehicle.wpnav_accel_z_mps2 / vehicle.psc_jerk_z_mps3
                 + vehicle.vertical_response_lag_s)


class PreviewController(TerrainFollowingController):
    """The preview controller for N vehicles sharing one route; see the module docstring.

    Parameters
    ----------
    params : PreviewParams
    route : Route
    ground : GroundFunction
        Terrain height at local points, DEM datum; read once, for the whole route, at construction.
    n : int
        Number of vehicles, N.
    vehicle : VehicleParams, optional
        Gives the lean-limited speed at each planned altitude (default: ``VehicleParams()``).
    cell_m : float, optional
        DEM cell size, m; half of it is the clearance-envelope radius unless the parameters set one.
    """

    _SPEED_BLEND = 0.2  # weight of the position-derived speed in the ground-speed estimate

    def __init__(self, params: PreviewParams, route: Route, ground: GroundFunction, n: int = 1, *,
                 vehicle: Any = None, cell_m: float | None = None) -> None:
        from terrafollow.vehicle import VehicleParams

        self._fusion = None if params.fusion is None else MapFusion(params.fusion, n)
        self.rounded = rounded_route(route, params.corner_error_m, params.approach_accel_mps2)
        super().__init__(params.sequencing(), self.rounded.route, ground, n)
        self.mission_route = route
        self.preview = params
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        for name in _PER_VEHICLE:
            size = np.size(getattr(params, name))
            if np.ndim(getattr(params, name)) and size not in (1, self.n):
                raise ConfigurationError(f"preview controller {name} has {size} values for {self.n} vehicles")
        cell = params.dem_cell_m if params.dem_cell_m is not None else (cell_m or DEFAULT_CELL_M)
        # off the route by more than 3 sigma of the position noise the plan follows the ground under the vehicle
        self._off_route_m = 3.0 * float(self.vehicle.gnss_noise_m)
        flown = RouteProfile.sample(self.rounded.route, ground, params.step_m, cell, params.lateral_margin_m)
        self._arc_cap = self.rounded.arc_cap_mps[flown.leg] if flown.leg.size else np.zeros(0)
        heading = arc_heading(self.rounded)[flown.leg] if flown.leg.size else np.zeros(0)   # (K,) rad
        self._course_deg = np.mod(90.0 - np.degrees(heading), 360.0)   # (K,) the track, deg from north
        self._lean = LeanLimit(self.vehicle, params.wind)   # the plan's; _wind_lean: the estimate's in flight
        self._wind_lean = self._lean
        # the profile reports the mission's legs (check names them); the controller steps along the flown ones
        self.profile = replace(flown, leg=self.rounded.leg_of[flown.leg] if self.rounded.leg_of.size else flown.leg)
        lead = horizontal_lag_s(self.vehicle)
        self._speed_lead = lead if params.speed_lead_s is None else float(params.speed_lead_s)
        self._turn_lead = lead if params.turn_lead_s is None else float(params.turn_lead_s)
        derived = {"sensing_lag_s": self.vehicle.sensing_delay_s + self.vehicle.sensing_lag_s,
                   "ff_lead_s": vertical_lead_s(self.vehicle)}
        per = {name: np.broadcast_to(np.asarray(derived[name] if getattr(params, name) is None
                                                else getattr(params, name), float), (self.n,))
               for name in _PER_VEHICLE}
        self._kp, self._ff_lead, self._lag = per["kp"], per["ff_lead_s"], per["sensing_lag_s"]
        self._vmax_ver_n = per["max_v_ver_mps"]
        self._climb_limit = per["climb_fraction"] * per["max_v_ver_mps"]   # (N,) the plan's share of the climb
        keys = np.column_stack([per[k] for k in _PLAN_KEYS])
        unique, self._cfg = np.unique(keys, axis=0, return_inverse=True)
        self._cfg = self._cfg.reshape(-1)
        d = self.profile
        # what the control period reads (plan height and slope, floor, ground, arc heading) on a 1 m grid: on the
        # profile's samples the piecewise-linear height made the reference's climb jump at every one
        self._fine_m = np.append(np.arange(0.0, d.distance_m[-1], FINE_STEP_M), d.distance_m[-1]) \
            if d.distance_m[-1] > 0 else d.distance_m.copy()
        plans = [self._plan_config(dict(zip(_PLAN_KEYS, row))) for row in unique]
        self.plan_method = tuple(p[4] for p in plans)       # (C,) "optimal" or "qp", what each plan is
        self._height = np.stack([p[0] for p in plans])      # (C, F) on the fine grid
        self._slope = np.stack([np.gradient(h, self._fine_m) if h.size > 1 else np.zeros(1)
                                for h in self._height])     # (C, F) dh/ds
        self._cap = np.stack([p[1] for p in plans])         # (C, K) m/s, on the profile's samples
        self._plan_cap = self._cap.copy()                   # (C, K) the plan's, in the wind it was made for
        self._plan_climb = unique[:, _PLAN_KEYS.index("climb_fraction")] * unique[:, _PLAN_KEYS.index("max_v_ver_mps")]
        self._plan_v_hor = unique[:, _PLAN_KEYS.index("max_v_hor_mps")]
        self._floor = np.stack([self._fine(p[2]) for p in plans])  # (C, F) raw floor: envelope + floor share of AGL
        self._effective = np.stack([p[3] for p in plans])   # (C, K) distance at full horizontal acceleration, m
        self._ground = self._fine(_fill_invalid(d.ground_m, d.valid))[None, :].repeat(len(plans), axis=0)
        self._heading = self._fine(heading)[None, :] if flown.leg.size else np.zeros((1, 0))
        v_top = float(np.max(self._cap)) if self._cap.size else 0.0
        if params.wind is not None:   # a calmer estimate may raise the caps in flight (set_wind)
            v_top = max(v_top, float(np.max(self._plan_v_hor)))
        reach = v_top * v_top / (2.0 * params.decel_hor_mps2) + v_top * (self._speed_lead + 2 * params.period_s)
        self.horizon_m = reach + 2.0 * d.step_m
        self._h = int(math.ceil(self.horizon_m / d.step_m)) + 2
        self._offsets = np.arange(self._h)
        self._cum = d.waypoint_distance_m

    # ----------------------------------------------------------------------------------- planning
    def _plan_config(self, c: dict[str, float]) -> tuple[Any, ...]:
        """One parameter set's plan: height on the fine grid (F,), speed caps, floor and effective distance on the
        profile's samples (K,), and which plan it is ("optimal" or "qp")."""
        from scipy.ndimage import maximum_filter1d

        p, d = self.preview, self.profile
        ground = _fill_invalid(d.ground_m, d.valid)
        envelope = _fill_invalid(d.envelope_m, d.valid)
        size = max(1, int(round(c["smoothing_m"] / d.step_m)) | 1)
        wanted = _box(ground + c["target_agl_m"], size)
        floor = np.maximum(ground + c["floor_fraction"] * c["target_agl_m"], envelope + p.envelope_margin_m)
        smooth_floor = _box(floor, size)
        # a moving average cuts below a crest: lift it by the deficit, spread so that it stays >= the floor
        deficit = np.maximum(floor - smooth_floor, 0.0)
        smooth_floor = smooth_floor + _box(maximum_filter1d(deficit, size=size, mode="nearest"), size)
        average = np.maximum(wanted, smooth_floor)
        grade = np.abs(np.gradient(ground, d.distance_m)) if ground.size > 1 else np.zeros(1)
        v_climb = c["climb_fraction"] * c["max_v_ver_mps"]
        # the climb limit holds on the ground's own slope, which the height plan follows, not the average's
        with np.errstate(divide="ignore"):
            cap = np.minimum(self._speed_caps(average, c), np.where(grade > 0, v_climb / grade, np.inf))
        # speeding up or braking on a slope changes the climb rate: slope x acceleration stays within accel_z
        share = np.minimum(1.0, 0.5 * c["accel_z_mps2"] / (max(p.accel_hor_mps2, p.decel_hor_mps2)
                                                     * np.maximum(np.maximum(grade[1:], grade[:-1]), 1e-9)))
        effective = np.concatenate(([0.0], np.cumsum(share * np.diff(d.distance_m))))
        # the caps' own speed profile sets the flight time; within it height and speed are optimised together
        time = _arrival_s(d.distance_m, np.sqrt(accel_passes(cap ** 2, effective, p.accel_hor_mps2,
                                                               p.decel_hor_mps2, 0.0)))
        flight = self._optimal_flight(c, ground, floor, cap, time) if d.valid.all() else None
        if flight is not None:   # its speed profile is the plan's; the vehicle may start at the caps' speed
            return self._fine_flight(flight), np.concatenate((cap[:1], flight.speed_mps[1:])), floor, effective, \
                "optimal"
        # terrain missing ahead (or no optimal flight): the QP's height at the caps' speed profile, which stops
        # before the gap
        veh = self.vehicle
        height = optimal_height_m(d.distance_m, ground + c["target_agl_m"], floor, time, v_climb, c["accel_z_mps2"],
                                  float(veh.psc_jerk_z_mps3), speed_up_mps=veh.wpnav_speed_up_mps,
                                  speed_dn_mps=veh.wpnav_speed_dn_mps)
        return self._fine(height), cap, floor, effective, "qp"

    def _optimal_flight(self, c: dict[str, float], ground: NDArray[np.float64], floor: NDArray[np.float64],
                        cap: NDArray[np.float64], time: NDArray[np.float64]) -> OptimalFlight | None:
        """Height and speed optimised together (:mod:`~terrafollow.control.optimal_flight`) within the speed caps,
        the plan's share of the climb limit and the floor, in no more time than the caps' own speed profile takes
        (``time`` (K,), s); None where IPOPT finds none or stops at its iteration limit (the QP plan at the caps'
        speed stands in)."""
        p, d, veh = self.preview, self.profile, self.vehicle
        if not math.isfinite(float(time[-1])) or d.distance_m.size < 3 or np.any(cap[1:] <= 0.05):
            return None
        v_climb = c["climb_fraction"] * c["max_v_ver_mps"]
        limits = replace(FlightLimits.from_vehicle(veh, v_climb, c["max_v_hor_mps"]), accel_z_mps2=c["accel_z_mps2"],
                         accel_hor_mps2=min(p.accel_hor_mps2, p.decel_hor_mps2))
        try:
            flight = optimal_flight(d.distance_m, ground, self._mid_ground(), c["target_agl_m"], limits, cap,
                                    floor_m=floor, time_budget_s=float(time[-1]) * (1.0 + 1e-6))
        except OptimalFlightError:
            return None
        return flight if flight.converged else None   # a plan must keep every limit

    def _mid_ground(self) -> NDArray[np.float64]:
        """The ground half-way between the profile's samples (K-1,), m (the optimal flight's Simpson rule)."""
        d = self.profile
        east, north = 0.5 * (d.east_m[1:] + d.east_m[:-1]), 0.5 * (d.north_m[1:] + d.north_m[:-1])
        here, ok = self.ground(east, north)
        here = np.asarray(here, float)
        chord = 0.5 * (d.ground_m[1:] + d.ground_m[:-1])
        return np.where(np.asarray(ok, bool) & np.isfinite(here), here, chord)

    def _fine(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """A profile array (K,) on the fine grid (F,), linear between the samples."""
        return np.interp(self._fine_m, self.profile.distance_m, x)

    def _fine_flight(self, flight: OptimalFlight) -> NDArray[np.float64]:
        """The optimal flight's altitude on the fine grid (F,), m: its cubic in time where it passes each point."""
        return flight.height_at_time_m(flight.time_at_distance_s(self._fine_m))

    def _speed_caps(self, height: NDArray[np.float64], c: dict[str, float]) -> NDArray[np.float64]:
        """The speed cap (K,) at each sample flying ``height``: climb, vertical acceleration, lean limit at that
        climb, arcs, waypoints, and a stop a stand-off before missing terrain."""
        from scipy.ndimage import maximum_filter1d

        p, d = self.preview, self.profile
        ds = d.step_m
        slope = np.gradient(height, d.distance_m) if height.size > 1 else np.zeros(1)
        curvature = np.abs(np.gradient(slope, d.distance_m)) if height.size > 1 else np.zeros(1)
        curvature = maximum_filter1d(curvature, size=3, mode="nearest")
        v_climb = c["climb_fraction"] * c["max_v_ver_mps"]
        with np.errstate(divide="ignore"):
            cap = np.minimum.reduce([
                np.full(height.size, c["max_v_hor_mps"]),
                np.where(slope != 0, v_climb / np.abs(slope), np.inf),
                np.where(curvature > 0, np.sqrt(c["accel_z_mps2"] / curvature), np.inf),
                self._arc_cap,
            ])
        # the lean-limited speed depends on the climb the plan flies there (slope x speed): more on a climb, less
        # on a descent; a fixed point from the level speed (the top speed changes by ~0.5 m/s per m/s of climb)
        lean = self._lean_cap(self._lean, height, np.zeros_like(height))
        for _ in range(4):
            lean = self._lean_cap(self._lean, height, slope * np.minimum(cap, lean))
        cap = np.minimum(cap, lean)
        corner = np.sqrt(_corner_speed2(self.route, self.params))
        # the mission is complete on entering the acceptance radius: brake to a stop there, not before
        corner[-1] = math.sqrt(2.0 * p.decel_hor_mps2 * p.acceptance_radius_m)
        at_wp = np.minimum(np.rint(d.waypoint_distance_m / ds).astype(np.int64), height.size - 1)  # nearest sample
        np.minimum.at(cap, at_wp, corner)
        bad = d.first_invalid_m
        if math.isfinite(bad):
            standoff = 0.5 * d.cell_m + p.acceptance_radius_m + 2 * ds
            cap[d.distance_m >= bad - standoff] = 0.0
        return cap

    def _lean_cap(self, lean: LeanLimit, alt_m: NDArray[np.float64], climb_mps: NDArray[np.float64]) -> NDArray[np.float64]:
        """The speed cap the lean sets (K,) at altitudes ``alt_m`` and climbs ``climb_mps`` along the profile: in
        still air ``speed_fraction`` of the top speed (the full lean), in a wind ``WIND_SPEED_MARGIN`` of the
        reachable ground speed (at the lean it is the top airspeed less the headwind, too sensitive to plan on)."""
        if lean.wind is None:
            return self.preview.speed_fraction * top_speed_mps(self.vehicle, alt_m, climb_mps)
        return WIND_SPEED_MARGIN * lean.ground_speed_mps(alt_m, climb_mps, self._course_deg)

    def set_wind(self, wind: Wind | None) -> None:
        """Re-plan the speed for a new estimate of the steady wind (in flight: array work over the profile, a few
        ms). The height plan is kept; the speed caps become the plan's where the plan was below the lean for the
        terrain, a corner or missing ground (lowered only, if the new lean is slower), and the new lean-limited
        ground speed where the lean limited it, within the horizontal limit and the climb the plan's slope allows
        (``climb_fraction`` of the vertical limit)."""
        new = LeanLimit(self.vehicle, wind)
        d = self.profile
        for c in range(self._cap.shape[0]):
            height = np.interp(d.distance_m, self._fine_m, self._height[c])
            slope = np.interp(d.distance_m, self._fine_m, self._slope[c])
            base = self._plan_cap[c]
            was = self._lean_cap(self._lean, height, slope * base)
            now = self._lean_cap(new, height, slope * base)
            for _ in range(3):   # the climb at the new speed (a fixed point, as the plan's caps)
                now = self._lean_cap(new, height, slope * np.minimum(base, now))
            with np.errstate(divide="ignore"):
                climb_cap = np.where(slope != 0, self._plan_climb[c] / np.abs(slope), np.inf)
            free = np.minimum.reduce([now, climb_cap, np.full_like(now, self._plan_v_hor[c])])
            self._cap[c] = np.where((base >= 0.98 * was) & (base > 0), free, np.minimum(base, now))
        self._wind_lean = new

    @property
    def wind(self) -> Wind | None:
        """The steady wind the speed is planned for now (the parameters', or the last :meth:`set_wind`)."""
        return self._wind_lean.wind

    def plan(self, i: int = 0) -> RoutePlan:
        """Vehicle ``i``'s whole-route plan from a hover at the first waypoint (what ``check`` reports)."""
        d, p = self.profile, self.preview
        c = int(self._cfg[i])
        v2 = accel_passes(self._cap[c] ** 2, self._effective[c], p.accel_hor_mps2, p.decel_hor_mps2, 0.0)
        speed = np.sqrt(v2)
        time = _arrival_s(d.distance_m, speed)
        # the climb rate in time along the plan (slope x speed at a sample overstates it where the speed changes)
        height = np.interp(d.distance_m, self._fine_m, self._height[c])
        climb = np.interp(d.distance_m, self._fine_m, self._slope[c]) * speed
        reached = np.flatnonzero(np.isfinite(time))
        if reached.size > 1:
            k = reached[-1] + 1
            climb[:k] = np.gradient(height[:k], time[:k])
        return RoutePlan(distance_m=d.distance_m, ground_m=d.ground_m, envelope_m=d.envelope_m,
                         height_m=height, speed_mps=speed, cap_mps=self._cap[c],
                         climb_mps=climb, time_s=time, clearance_m=height - d.envelope_m)

    # ----------------------------------------------------------------------------------- control
    def set_sensing_lag(self, lag_s: ArrayLike) -> None:
        """Compare the sensed altitude with the plan ``lag_s`` back from now on (a measured lag,
        :mod:`terrafollow.link.sensing`); the plan does not depend on it and is kept."""
        self._lag = np.broadcast_to(np.asarray(lag_s, float), (self.n,)).copy()

    @property
    def fusion_status(self) -> FusionStatus | None:
        """What the rangefinder fusion did in the last period (None without fusion or before the first)."""
        return None if self._fusion is None else self._fusion.status

    def reset(self) -> None:
        super().reset()
        if self._fusion is not None:
            self._fusion.reset()
        self._s_prev: NDArray[np.float64] | None = None
        self._v_est = np.zeros(self.n)
        self._v_cmd = np.zeros(self.n)

    def _along(self, east: NDArray[np.float64], north: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance along the route of each vehicle's projection on its current leg, m; on the leg before while it
        has not reached the current one's start (the target advances within the acceptance radius, as long as an
        arc's chords: on the current leg alone the distance would stall at its start, the plan with it)."""
        legs = self._leg_len.shape[0]
        if legs == 0:
            return np.zeros(self.n)
        leg = np.minimum(np.maximum(self._target - 1, 0), legs - 1)
        before = np.maximum(leg - 1, 0)
        proj = (east - self._wp_e[leg]) * self._unit_e[leg] + (north - self._wp_n[leg]) * self._unit_n[leg]
        back = (east - self._wp_e[before]) * self._unit_e[before] + (north - self._wp_n[before]) * self._unit_n[before]
        s = np.where((proj < 0) & (leg > 0), self._cum[before] + np.minimum(np.maximum(back, 0.0), self._leg_len[before]),
                     self._cum[leg] + np.minimum(np.maximum(proj, 0.0), self._leg_len[leg]))
        return np.where(self._complete, self._cum[-1], s)

    def _at(self, table: NDArray[np.float64], s: NDArray[np.float64],
            rows: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
        """Linear interpolation of each vehicle's fine-grid row ``table[rows]`` (default: its parameter set's,
        ``table[cfg]``) at distances ``s`` (N,)."""
        grid = self._fine_m
        rows = self._cfg if rows is None else rows
        last = grid.size - 1
        if last == 0:
            return table[rows, 0]
        x = np.minimum(np.maximum(s / FINE_STEP_M, 0.0), float(last))
        k = np.minimum(x.astype(np.int64), last - 1)
        w = np.minimum(np.maximum((s - grid[k]) / (grid[k + 1] - grid[k]), 0.0), 1.0)
        return table[rows, k] * (1.0 - w) + table[rows, k + 1] * w

    def step(self, obs: Observation) -> Command:
        """One control period: observation (arrays (N,)) -> command (arrays (N,))."""
        p, d = self.preview, self.profile
        period = p.period_s
        east, north, alt = (self._vector(v) for v in (obs.east_m, obs.north_m, obs.alt_m))
        self._advance_waypoints(east, north)
        s = self._along(east, north)
        if self._s_prev is None:
            v_est = np.zeros(self.n)
        else:
            pred = self._v_est + np.minimum(np.maximum(self._v_cmd - self._v_est, -p.decel_hor_mps2 * period),
                                            p.accel_hor_mps2 * period)
            measured = (s - self._s_prev) / period
            v_est = np.maximum(pred + self._SPEED_BLEND * (measured - pred), 0.0)
        self._s_prev, self._v_est = s, v_est

        # speed profile over the horizon: backward and forward passes from the current speed, from where the
        # vehicle is along the route or, off the leg, as far before the target waypoint as it really is
        t = self._target
        de, dn = self._wp_e[t] - east, self._wp_n[t] - north
        dist_wp = np.hypot(de, dn)
        s_speed = np.maximum(np.minimum(s, self._cum[t] - dist_wp), 0.0)
        k_last = d.distance_m.size - 1
        idx = np.minimum((s_speed // d.step_m).astype(np.int64)[:, None] + self._offsets, k_last)     # (N, H)
        dist = d.distance_m[idx]
        v2 = accel_passes(self._cap[self._cfg[:, None], idx] ** 2, self._effective[self._cfg[:, None], idx],
                          p.accel_hor_mps2, p.decel_hor_mps2)
        rows = np.arange(self.n)

        def planned(lead_s: float) -> NDArray[np.float64]:
            q = (s_speed + v_est * lead_s - dist[:, 0]) / d.step_m   # the plan where the vehicle is soon
            j = np.minimum(np.maximum(q.astype(np.int64), 0), self._h - 2)
            w = np.minimum(np.maximum(q - j, 0.0), 1.0)
            return np.sqrt(v2[rows, j] * (1.0 - w) + v2[rows, j + 1] * w)

        # braking leads by the whole lag; a ramp up by half of it, the square-root controller's 1 / gain
        # (at the whole lag the command ran twice the planned acceleration ahead of the vehicle)
        v_plan = np.minimum(planned(self._speed_lead), planned(0.5 * self._speed_lead))
        # speeding up on a slope: no faster than the share of the acceleration the climb leaves (the square-root
        # controller of gain PSC_JERK_XY / WPNAV_ACCEL accelerates at gain x the speed error)
        eff = self._effective[self._cfg[:, None], idx[:, :2]]
        share = np.where(dist[:, 1] > dist[:, 0], (eff[:, 1] - eff[:, 0]) / np.maximum(dist[:, 1] - dist[:, 0], 1e-9), 1.0)
        v_plan = np.where(share < 1.0, np.minimum(v_plan, v_est + share * p.accel_hor_mps2 * 0.5 * self._speed_lead),
                          v_plan)

        # horizontal: the paper's steering direction at the planned speed
        cross, ue, un = self._cross_track(east, north)
        v_e, v_n = self._horizontal(de, dn, dist_wp, cross, ue, un)
        if self._turn_lead > 0:  # on an arc, steer where the path will point when the autopilot has turned
            one = np.zeros(self.n, np.int64)  # one heading row, whatever the vehicle's parameter set
            turn = self._at(self._heading, s + v_est * self._turn_lead, one) - self._at(self._heading, s, one)
            cos_t, sin_t = np.cos(turn), np.sin(turn)
            v_e, v_n = v_e * cos_t - v_n * sin_t, v_e * sin_t + v_n * cos_t
        norm = np.hypot(v_e, v_n)
        # no faster than the lean allows at the climb the plan asks where the command takes effect (the vertical
        # feed-forward's): a saturated lean couples the ground speed to the vertical command
        climb_ahead = self._at(self._slope, s + v_est * self._ff_lead) * v_est
        planned_here = self._at(self._height, s)
        alt_here = np.where(np.isfinite(alt), alt, planned_here)
        if self._wind_lean.wind is None:
            lean = top_speed_mps(self.vehicle, alt_here, climb_ahead)
        else:
            course = 90.0 - np.degrees(self._at(self._heading, s, np.zeros(self.n, np.int64)))
            lean = self._wind_lean.ground_speed_mps(alt_here, climb_ahead, course)
        speed = np.minimum(np.minimum(v_plan, (1.0 + LEAN_COMMAND_MARGIN) * lean), norm)
        ahead_valid = d.valid[idx].all(axis=1)
        valid_here = d.valid[np.minimum(np.rint(s / d.step_m).astype(np.int64), k_last)] & np.isfinite(alt)
        move = ~self._complete & valid_here
        scale = np.where(norm > 0, speed / np.maximum(norm, 1e-12), 0.0) * move
        v_e, v_n = v_e * scale, v_n * scale
        self._v_cmd = speed * move

        # vertical: feed-forward of the planned climb at the current speed plus feedback
        # off the route (after a corner, in wind) the ground under the vehicle is not the route's: shift the plan,
        # only beyond the position noise (on the leg it would feed GNSS noise times the side slope to the climb)
        noise = self._off_route_m
        weight = (np.abs(cross) > 0) if noise == 0 else np.minimum(np.maximum(np.abs(cross) - noise, 0.0) / noise, 1.0)
        offset = np.zeros(self.n)
        if np.any(weight > 0):  # one DEM query, only when some vehicle is off the route
            here_m, here_ok = self.ground(east, north)
            here_m = np.asarray(here_m, float)
            ok = np.asarray(here_ok, bool) & np.isfinite(here_m)
            offset = np.where(ok, here_m - self._at(self._ground, s), 0.0) * weight
        floor_here = self._at(self._floor, s) + offset
        if self._fusion is not None:   # the map's error measured by the rangefinder (the map where its beam hit)
            hit_m = self._at(self._ground, s + beam_along_m(obs, ue, un, self.n)) + offset
            fused = self._fusion.correct(s, alt, obs.range_m, hit_m, planned_here + offset, floor_here, climb_ahead,
                                         self._climb_limit, period)
            offset, floor_here = offset + fused.height_m, floor_here + fused.floor_m
            climb_ahead = climb_ahead + fused.rate_mps
        reference = planned_here + offset
        behind = self._at(self._height, s - v_est * self._lag) + offset
        feedback_error = behind - alt
        v_up = climb_ahead + self._kp * np.where(np.isfinite(feedback_error), feedback_error, 0.0)
        v_up = np.minimum(np.maximum(v_up, -self._vmax_ver_n), self._vmax_ver_n)
        no_descent = ~ahead_valid | ~valid_here | (alt < floor_here) | (self._fusion is not None and fused.hold)
        v_up = np.where(no_descent, np.maximum(v_up, 0.0), v_up)
        look = np.minimum(s + v_est * self._ff_lead, d.distance_m[-1])
        kl = np.minimum(np.rint(look / d.step_m).astype(np.int64), k_last)
        return Command(
            v_east_mps=v_e, v_north_mps=v_n, v_up_mps=v_up,
            error_m=reference - alt, reference_m=reference, lookahead_east_m=d.east_m[kl], lookahead_north_m=d.north_m[kl],
            waypoint_index=self.rounded.waypoint_of[t], horizontal_stop=(speed < 0.05) & move, complete=self._complete.copy(),
            terrain_valid=valid_here, cross_track_m=cross,
        )
