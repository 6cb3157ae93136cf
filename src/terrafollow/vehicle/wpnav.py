"""ArduCopter AUTO: straight-line waypoint navigation as AC_WPNav does it, as position/velocity targets.

One :class:`WaypointNavigator` runs a mission of :class:`NavItem` s (TAKEOFF, WAYPOINT,
DO_CHANGE_SPEED, LAND, RTL) in a local east/north/up frame and gives, at each time, the target
position and velocity the position controller tracks. The vehicle model (``Multicopter``) is
driven through them (``velocity = target velocity + PSC_POS*_P x position error``); this module
has no physics of its own.

What it reproduces from AC_WPNav / SCurve (ArduCopter 4.x):

* every leg is a straight 3-D line, flown with a jerk-limited S-curve along it: speed, acceleration
  and jerk along the track are the largest whose components respect the horizontal limits
  (WPNAV_SPEED, WPNAV_ACCEL, PSC_JERK_XY) and the vertical ones (WPNAV_SPEED_UP / WPNAV_SPEED_DN,
  WPNAV_ACCEL_Z, PSC_JERK_Z): SCurve's ``kinematic_limit``. A steep leg is therefore flown slower
  horizontally, whatever WPNAV_SPEED says;
* "fast" waypoints (another waypoint follows): the next leg's S-curve starts when this one starts
  braking, and the two are added, so the vehicle passes through at speed (the corner blends) and
  the waypoint counts as reached when this leg's S-curve ends; the last waypoint is reached when
  its S-curve ends and the vehicle is within WPNAV_RADIUS;
* DO_CHANGE_SPEED (ground or air speed) sets WPNAV_SPEED for the following legs;
* TAKEOFF climbs vertically at the current position to its altitude (done at once when already
  above it); LAND descends at LAND_SPEED_HIGH (default WPNAV_SPEED_DN) down to LAND_ALT_LOW above
  the ground, then at LAND_SPEED; RTL climbs to RTL_ALT above home if lower, flies home, lands.

* terrain-frame waypoints (MAV_FRAME_GLOBAL_TERRAIN_ALT, ``NavItem.terrain``): the leg's S-curve runs
  in altitudes above terrain and the position target is raised by the terrain offset, the terrain
  height under the *vehicle* (``terrain(east, north)``, AP_Terrain's grid as a difference from home,
  :func:`terrafollow.terrain.ap_grid.flown_height_m`), input-shaped as ``AC_PosControl::
  update_pos_offset_z`` does (jerk-limited towards it within WPNAV_SPEED_UP/DN, WPNAV_ACCEL_Z,
  PSC_JERK_Z); while the vehicle is more than half WPNAV_TER_MARGIN (10 m) off the unshaped target
  the leg's progress slows (``pos_offset_z_scaler``, through a jerk-limited speed scale as
  AC_WPNav's ``vel_scaler_dt``, here at :data:`SCALE_ACCEL_FRACTION` of its limits and on
  terrain-frame legs only). A change of frame between legs
  converts the leg's origin with the terrain offset there and ends the corner blend (AC_WPNav only
  blends legs of one frame). Without terrain data the target stops advancing
  (``terrain_missing_s`` counts how long: ArduCopter's terrain failsafe acts after 5 s).

Simplifications: speed changes act on legs not yet started (ArduCopter also re-plans the current
leg), the corner blend starts at the beginning of braking (SCurve also checks the next leg's
acceleration time), yaw is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from terrafollow.errors import ConfigurationError
from terrafollow.vehicle.params import VehicleParams
from terrafollow.vehicle.shaping import SCALAR_OPS, shape_pos_vel_accel, shape_vel_accel

NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178

Vector = NDArray[np.float64]
SCALE_ACCEL_FRACTION = 0.5
"""The terrain-margin slow-down is shaped at this fraction of WPNAV_ACCEL and PSC_JERK_XY. AC_WPNav shapes it
at the full values, which ArduCopter's position controller follows with lean authority to spare; the
vehicle model follows velocity commands within WPNAV_ACCEL itself, and at the full values lags into a
limit cycle (+-40 m on Mulhacen's north face). At half, ``simulate --auto`` of the SITL recording
``mulhacen_ardupilot_native_default``'s mission gives AGL error mean -0.26 m, std 7.60 m, p99 15.0 m, min
AGL 17.8 m, max 58.4 m, 1134 s against the recording's -1.27, 7.73, 14.4, 18.3, 54.5 m, 1146 s."""


@dataclass(frozen=True)
class WPNavParams:
    """AUTO-mode parameters, SI (ArduCopter name and default in brackets).

    ``terrain_margin_m`` [WPNAV_TER_MARGIN 10 m], ``speed_mps`` [WPNAV_SPEED 1000 cm/s], ``speed_up_mps`` [WPNAV_SPEED_UP 250], ``speed_dn_mps``
    [WPNAV_SPEED_DN 150], ``accel_mps2`` [WPNAV_ACCEL 250 cm/s/s], ``accel_z_mps2`` [WPNAV_ACCEL_Z
    100], ``jerk_xy_mps3`` [PSC_JERK_XY 5], ``jerk_z_mps3`` [PSC_JERK_Z 5], ``radius_m``
    [WPNAV_RADIUS 200 cm], ``land_speed_mps`` [LAND_SPEED 50 cm/s], ``land_alt_low_m``
    [LAND_ALT_LOW 1000 cm], ``rtl_alt_m`` [RTL_ALT 1500 cm], ``pos_xy_p``/``pos_z_p`` [PSC_POSXY_P 1,
    PSC_POSZ_P 1]: the position-error gains that turn targets into velocity commands.
    """

    speed_mps: float = 10.0
    speed_up_mps: float = 2.5
    speed_dn_mps: float = 1.5
    accel_mps2: float = 2.5
    accel_z_mps2: float = 1.0
    jerk_xy_mps3: float = 5.0
    jerk_z_mps3: float = 5.0
    radius_m: float = 2.0
    land_speed_mps: float = 0.5
    land_alt_low_m: float = 10.0
    rtl_alt_m: float = 15.0
    pos_xy_p: float = 1.0
    pos_z_p: float = 1.0
    terrain_margin_m: float = 10.0

    def __post_init__(self) -> None:
        for name in ("speed_mps", "speed_up_mps", "speed_dn_mps", "accel_mps2", "accel_z_mps2", "jerk_xy_mps3",
                     "jerk_z_mps3", "radius_m", "land_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"WPNavParams.{name} must be > 0, got {value!r}")

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams, speed_mps: float = 10.0, radius_m: float = 2.0) -> WPNavParams:
        """The AUTO limits of a vehicle model (its WPNAV_* and PSC_* values)."""
        return cls(speed_mps=speed_mps, speed_up_mps=vehicle.wpnav_speed_up_mps, speed_dn_mps=vehicle.wpnav_speed_dn_mps,
                   accel_mps2=vehicle.wpnav_accel_mps2, accel_z_mps2=vehicle.wpnav_accel_z_mps2,
                   jerk_xy_mps3=vehicle.psc_jerk_xy_mps3, jerk_z_mps3=vehicle.psc_jerk_z_mps3, radius_m=radius_m,
                   pos_xy_p=vehicle.psc_posxy_p, pos_z_p=vehicle.psc_posz_p)


@dataclass(frozen=True)
class NavItem:
    """One mission item in the local frame: ``seq`` (mission sequence number), ``command`` (MAV_CMD),
    ``position_m`` (east, north, up in the DEM datum) or None where the item acts "here" (TAKEOFF,
    LAND without a position: then ``alt_m`` is its altitude, DEM datum), ``speed_mps`` for DO_CHANGE_SPEED;
    ``terrain``: up and ``alt_m`` are altitudes above terrain (frames 10 / 11)."""

    seq: int
    command: int
    position_m: tuple[float, float, float] | None = None
    alt_m: float | None = None
    speed_mps: float | None = None
    terrain: bool = False


def kinematic_limit(direction: Vector, max_xy: float, max_up: float, max_down: float) -> float:
    """Largest magnitude along the unit ``direction`` (E, N, U) whose horizontal part is at most ``max_xy``
    and whose vertical part at most ``max_up`` (climbing) / ``max_down`` (descending); SCurve's rule."""
    xy = math.hypot(direction[0], direction[1])
    up = direction[2]
    limit_z = max_up if up > 0 else max_down
    if xy < 1e-9:
        return limit_z
    if abs(up) < 1e-9:
        return max_xy / xy
    if abs(up / xy) < limit_z / max_xy:
        return max_xy / xy
    return abs(limit_z / up)


class _SCurve:
    """1-D jerk-limited rest-to-rest motion over ``length_m``: cruise ``v``, acceleration ``a``, jerk ``j``."""

    def __init__(self, length_m: float, v: float, a: float, j: float) -> None:
        self.length_m, self.a, self.j = length_m, a, j
        if length_m <= 0:
            self.v, self.t_acc, self.d_acc, self.t_total = 0.0, 0.0, 0.0, 0.0
            return
        if 2.0 * self._d_acc(v) > length_m:  # too short to reach v: the largest cruise that fits
            lo, hi = 0.0, v
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if 2.0 * self._d_acc(mid) <= length_m else (lo, mid)
            v = lo
        self.v = v
        self.t_acc = self._t_acc(v)
        self.d_acc = self._d_acc(v)
        self.t_total = 2.0 * self.t_acc + (length_m - 2.0 * self.d_acc) / v if v > 0 else 0.0

    def _t_acc(self, v: float) -> float:
        return v / self.a + self.a / self.j if v * self.j >= self.a ** 2 else 2.0 * math.sqrt(v / self.j)

    def _d_acc(self, v: float) -> float:
        return 0.5 * v * self._t_acc(v)

    def _first_half(self, tau: float) -> tuple[float, float]:
        """(s, v) in the first half of the acceleration phase (0 <= tau <= t_acc / 2)."""
        j = self.j
        tj = min(self.a / j, self.t_acc / 2.0)
        if tau <= tj:
            return j * tau ** 3 / 6.0, 0.5 * j * tau ** 2
        a = j * tj
        s1, v1 = j * tj ** 3 / 6.0, 0.5 * j * tj ** 2
        u = tau - tj
        return s1 + v1 * u + 0.5 * a * u * u, v1 + a * u

    def _accel_phase(self, tau: float) -> tuple[float, float]:
        if tau <= self.t_acc / 2.0:
            return self._first_half(tau)
        s_m, v_m = self._first_half(self.t_acc - tau)
        return self.v * tau - self.d_acc + s_m, self.v - v_m

    def state(self, t: float) -> tuple[float, float]:
        """(distance, speed) at time ``t`` s from the start (clamped to the end)."""
        if t <= 0 or self.t_total == 0:
            return 0.0, 0.0
        if t >= self.t_total:
            return self.length_m, 0.0
        if t < self.t_acc:
            return self._accel_phase(t)
        if t <= self.t_total - self.t_acc:
            return self.d_acc + self.v * (t - self.t_acc), self.v
        s, v = self._accel_phase(self.t_total - t)
        return self.length_m - s, v

    @property
    def brake_start_s(self) -> float:
        return self.t_total - self.t_acc


class _Leg:
    """A straight 3-D segment flown with an S-curve under the kinematic limits."""

    def __init__(self, start: Vector, end: Vector, p: WPNavParams, speed_mps: float, seq: int) -> None:
        self.start, self.end, self.seq = start.copy(), end.copy(), seq
        delta = end - start
        length = float(np.linalg.norm(delta))
        self.unit = delta / length if length > 0 else np.array([0.0, 0.0, 1.0])
        v = kinematic_limit(self.unit, speed_mps, p.speed_up_mps, p.speed_dn_mps)
        a = kinematic_limit(self.unit, p.accel_mps2, p.accel_z_mps2, p.accel_z_mps2)
        j = kinematic_limit(self.unit, p.jerk_xy_mps3, p.jerk_z_mps3, p.jerk_z_mps3)
        self.curve = _SCurve(length, v, a, j)
        self.t0 = 0.0

    def offset(self, t: float) -> tuple[Vector, Vector]:
        """(position offset from ``start``, velocity) at absolute time ``t``."""
        s, v = self.curve.state(t - self.t0)
        return self.unit * s, self.unit * v

    def finished(self, t: float) -> bool:
        return t - self.t0 >= self.curve.t_total

    def braking(self, t: float) -> bool:
        return t - self.t0 >= self.curve.brake_start_s


@dataclass(frozen=True)
class NavTarget:
    """The navigator's output at one time: target ``position_m`` and ``velocity_mps`` (3,) ENU,
    ``current_seq`` (the active navigation item, MISSION_CURRENT), ``reached`` (sequence numbers
    reached since the last call, MISSION_ITEM_REACHED), ``leg`` (start, end) of the active leg or
    None, ``landed`` and ``complete`` (no item left)."""

    position_m: Vector
    velocity_mps: Vector
    current_seq: int
    reached: tuple[int, ...]
    leg: tuple[Vector, Vector] | None
    landed: bool
    complete: bool

    def velocity_command(self, position_m: Vector, params: WPNavParams) -> Vector:
        """Velocity (3,) the position controller asks for: target velocity + P x position error."""
        err = self.position_m - position_m
        return self.velocity_mps + np.array([params.pos_xy_p * err[0], params.pos_xy_p * err[1], params.pos_z_p * err[2]])


def response_lead_s(vehicle: VehicleParams) -> float:
    """How far ahead (s) to take the targets when the vehicle model is driven by velocity commands.

    ArduCopter's AUTO hands AC_PosControl position, velocity and acceleration targets at once; the
    vehicle model takes a velocity target, reached after the command latency, the attitude time
    constant and the jerk-limited acceleration ramp (half of WPNAV_ACCEL / PSC_JERK_XY): the same
    dead time ``check``'s stopping bound uses. Targets taken that far ahead stand in for the
    acceleration feed-forward.
    """
    return vehicle.command_latency_s + vehicle.atc_input_tc_s + vehicle.wpnav_accel_mps2 / (2.0 * vehicle.psc_jerk_xy_mps3)


GroundFunction = Callable[[float, float], float]
TerrainFunction = Callable[[float, float], "float | None"]
"""``terrain(east, north)``: the terrain offset AUTO adds to terrain-frame altitudes there (the up frame's
metres: home altitude + grid rise from home), None where the autopilot has no terrain data."""


def _destination(item: NavItem, here: Vector) -> Vector:
    """Where a waypoint item leads: its position, or ``here`` at its altitude when it has none."""
    if item.position_m is not None:
        return np.asarray(item.position_m, float)
    return np.array([here[0], here[1], item.alt_m if item.alt_m is not None else here[2]])


class WaypointNavigator:
    """Runs ``items`` from ``position_m`` (3,) at time 0; ``update(t_s, position_m)`` each control step.

    ``lead_s``: the target velocity is taken that far ahead of ``t_s`` (a velocity-driven vehicle
    model's response time, :func:`response_lead_s`); the target position is the one at ``t_s``.

    ``home_m`` (3,): the home position (RTL's destination; its up is the home altitude).
    ``ground(east, north) -> m`` gives the ground height for LAND's two speeds and the landing
    detection (None: the home altitude everywhere). ``terrain``: the autopilot's terrain offset
    (:data:`TerrainFunction`) for terrain-frame items (None: no terrain data anywhere).
    """

    def __init__(self, items: Sequence[NavItem], params: WPNavParams, position_m: Vector, home_m: Vector,
                 ground: GroundFunction | None = None, lead_s: float = 0.0,
                 terrain: TerrainFunction | None = None) -> None:
        self.items = list(items)
        self.lead_s = float(lead_s)
        self.terrain = terrain or (lambda e, n: None)
        self.leg_terrain = False          # the active leg's altitudes are above terrain
        self.offset = [0.0, 0.0, 0.0]     # shaped terrain offset: position, velocity, acceleration (up)
        self.terrain_missing_s = 0.0      # how long the terrain offset has been unavailable
        self._lag_s = 0.0                 # trajectory time lost to the terrain-margin slow-down
        self._scale = [1.0, 0.0]          # leg-speed scale and its rate (vel_scaler_dt's shaping)
        self._t_real = None
        self._curve_z = float(position_m[2])
        self.p = params
        self.home = np.asarray(home_m, float).copy()
        self.ground = ground or (lambda e, n: float(self.home[2]))
        self.speed = params.speed_mps
        self.k = 0  # next item index
        self.leg: _Leg | None = None
        self.prev_leg: _Leg | None = None  # the leg just left, still braking, added to the current one
        self.hold = np.asarray(position_m, float).copy()
        self.current_seq = self.items[0].seq if self.items else 0
        self.landing = False
        self.landed = False
        self.land_xy: Vector | None = None
        self.complete = not self.items
        self.reached: list[int] = []
        self.t = 0.0
        self._t_prev = 0.0

    # -- item sequencing -------------------------------------------------------------------------
    def _next_nav(self, start: int) -> int | None:
        for i in range(start, len(self.items)):
            if self.items[i].command != DO_CHANGE_SPEED:
                return i
        return None

    def _run_do_items(self) -> None:
        while self.k < len(self.items) and self.items[self.k].command == DO_CHANGE_SPEED:
            item = self.items[self.k]
            if item.speed_mps is not None and item.speed_mps > 0:
                self.speed = item.speed_mps
            self.k += 1

    def _speed_for(self, index: int) -> float:
        """WPNAV_SPEED in force for item ``index``: the current one changed by the DO items before it."""
        speed = self.speed
        for i in range(self.k, index):
            if self.items[i].command == DO_CHANGE_SPEED and self.items[i].speed_mps:
                speed = self.items[i].speed_mps
        return speed

    def _start_item(self, t: float, position_m: Vector) -> None:
        self._run_do_items()
        if self.k >= len(self.items):
            self.complete = True
            self.leg = None
            return
        item = self.items[self.k]
        self.current_seq = item.seq
        here = self._leg_end_or(position_m)
        if item.terrain != self.leg_terrain:
            here = self._change_frame(here, position_m, item.terrain)
        if item.command == NAV_TAKEOFF:
            target = here.copy()
            target[2] = item.alt_m if item.alt_m is not None else here[2]
            self._set_leg(t, here, target if target[2] > here[2] else here, item.seq)
        elif item.command == NAV_WAYPOINT:
            self._set_leg(t, here, _destination(item, here), item.seq)
        elif item.command == NAV_LAND:
            self.land_xy = np.asarray(item.position_m[:2], float) if item.position_m is not None else here[:2].copy()
            target = here.copy()
            target[:2] = self.land_xy
            self._set_leg(t, here, target, item.seq)
            self.landing = False
        elif item.command == NAV_RETURN_TO_LAUNCH:
            climb = here.copy()
            climb[2] = max(here[2], self.home[2] + self.p.rtl_alt_m)
            # RTL: climb, then home at that altitude, then land there (expanded in place)
            self.items[self.k:self.k + 1] = [NavItem(item.seq, NAV_TAKEOFF, alt_m=float(climb[2])),
                                             NavItem(item.seq, NAV_WAYPOINT, (float(self.home[0]), float(self.home[1]),
                                                                             float(climb[2]))),
                                             NavItem(item.seq, NAV_LAND, (float(self.home[0]), float(self.home[1]), 0.0))]
            self._start_item(t, position_m)
        else:
            raise ConfigurationError(f"mission item {item.seq}: MAV_CMD {item.command} is not flown by the AUTO model")

    def _change_frame(self, here: Vector, position_m: Vector, terrain: bool) -> Vector:
        """A leg in the other altitude frame: its origin converted with the terrain offset at the vehicle
        (AC_WPNav ``set_wp_destination``), the shaped offset moved by as much so the target does not jump."""
        offset = self.terrain(float(position_m[0]), float(position_m[1])) if terrain or self.leg_terrain else 0.0
        if offset is None:
            offset = self.offset[0]   # no data: the last shaped offset (the target then stops, see update)
        here = here.copy()
        sign = 1.0 if terrain else -1.0
        here[2] -= sign * offset
        self.offset[0] += sign * offset
        self.leg_terrain = terrain
        self.prev_leg = None
        return here

    def _leg_end_or(self, position_m: Vector) -> Vector:
        return self.leg.end.copy() if self.leg is not None else np.asarray(position_m, float).copy()

    def _set_leg(self, t: float, start: Vector, end: Vector, seq: int) -> None:
        self.leg = _Leg(start, end, self.p, self.speed, seq)
        self.leg.t0 = t

    def _item_done(self, t: float, position_m: Vector) -> None:
        self.reached.append(self.items[self.k].seq)
        self.k += 1
        self._start_item(t, position_m)

    # -- stepping --------------------------------------------------------------------------------
    def update(self, t_s: float, position_m: Vector) -> NavTarget:
        """Advance to time ``t_s`` (s, non-decreasing) with the vehicle at ``position_m`` (3,)."""
        position_m = np.asarray(position_m, float)
        t_s = self._advance_terrain(t_s, position_m) + self.lead_s
        self._t_prev = self.t
        self.t = t_s
        if self.leg is None and not self.complete and not self.landing and not self.landed:
            self._start_item(t_s, position_m)
        self.reached = []
        for _ in range(len(self.items) + 4):  # several short items may complete within one step
            if self.complete or self.landed or self.leg is None:
                break
            item = self.items[self.k]
            if self.landing:
                break
            if item.command == NAV_WAYPOINT:
                nxt = self._next_nav(self.k + 1)
                fast = (nxt is not None and self.items[nxt].command == NAV_WAYPOINT
                        and self.items[nxt].terrain == item.terrain)
                if fast:
                    # SCurve: the next leg starts once this one brakes and its remaining time is no longer
                    # than the next leg's acceleration; the waypoint is reached then
                    nitem = self.items[nxt]
                    following = _Leg(self.leg.end, _destination(nitem, self.leg.end), self.p, self._speed_for(nxt), nitem.seq)
                    switch = self.leg.t0 + max(self.leg.curve.brake_start_s,
                                               self.leg.curve.t_total - following.curve.t_acc)
                    if t_s < switch:
                        break
                    following.t0 = max(switch, self._t_prev)
                    self.reached.append(item.seq)
                    self.k += 1
                    self._run_do_items()
                    self.prev_leg, self.leg = self.leg, following
                    self.current_seq = nitem.seq
                    continue
                if not self.leg.finished(t_s) or np.linalg.norm(self._in_leg_frame(position_m) - self.leg.end) > self.p.radius_m:
                    break
                self._item_done(t_s, position_m)
                continue
            if item.command == NAV_TAKEOFF:
                if not self.leg.finished(t_s):
                    break
                self._item_done(t_s, position_m)
                continue
            if item.command == NAV_LAND:
                if not self.leg.finished(t_s) or np.linalg.norm(position_m[:2] - self.leg.end[:2]) > self.p.radius_m:
                    break
                self.landing = True
                self.hold = self.leg.end.copy()
                break
            break
        return self._target(t_s, position_m)

    def _in_leg_frame(self, position_m: Vector) -> Vector:
        """The vehicle's position in the active leg's altitude frame (above terrain: less the raw offset)."""
        if not self.leg_terrain:
            return position_m
        offset = self.terrain(float(position_m[0]), float(position_m[1]))
        return position_m - np.array([0.0, 0.0, self.offset[0] if offset is None else offset])

    def _advance_terrain(self, t_s: float, position_m: Vector) -> float:
        """Shape the terrain offset to time ``t_s`` and return the trajectory time (``t_s`` less the time
        lost while the vehicle lagged the terrain-frame target, or waited for terrain data)."""
        dt = 0.0 if self._t_real is None else max(t_s - self._t_real, 0.0)
        self._t_real = t_s
        idle = not self.leg_terrain and self.offset == [0.0, 0.0, 0.0] and self._scale == [1.0, 0.0]
        if dt == 0.0 or idle:
            return t_s - self._lag_s
        p = self.p
        wanted = 0.0
        scale = 1.0
        if self.leg_terrain and not self.landing and not self.complete:
            offset = self.terrain(float(position_m[0]), float(position_m[1]))
            if offset is None:
                self.terrain_missing_s += dt
                self._lag_s += dt
                return t_s - self._lag_s
            wanted = offset
            # pos_offset_z_scaler: full speed within half the margin of the unshaped target, none at the margin
            half = 0.5 * p.terrain_margin_m
            error = abs(position_m[2] - (self._curve_z + offset))
            scale = min(max(1.0 - (error - half) / half, 0.01), 1.0)
        self.terrain_missing_s = 0.0
        pos, vel, acc = self.offset
        pos += vel * dt + 0.5 * acc * dt * dt
        vel += acc * dt
        acc = shape_pos_vel_accel(SCALAR_OPS, wanted, pos, vel, acc, -p.speed_dn_mps, p.speed_up_mps,
                                  -p.accel_z_mps2, p.accel_z_mps2, p.jerk_z_mps3, dt)
        self.offset = [pos, vel, acc]
        # vel_scaler_dt: the leg speed's scale follows the scaler within WPNAV_ACCEL and the jerk limit
        sv, sa = self._scale
        speed = max(self.speed, 1e-6)
        sv += sa * dt
        accel = SCALE_ACCEL_FRACTION * p.accel_mps2
        sa = shape_vel_accel(SCALAR_OPS, scale * speed, sv * speed, sa * speed, -accel, accel,
                             SCALE_ACCEL_FRACTION * p.jerk_xy_mps3, dt) / speed
        sv = min(max(sv, 0.0), 1.0)
        self._scale = [sv, sa]
        self._lag_s += dt * (1.0 - sv)
        return t_s - self._lag_s

    def _target(self, t: float, position_m: Vector) -> NavTarget:
        leg_pair = None
        if self.landing and not self.landed:
            ground = self.ground(float(self.hold[0]), float(self.hold[1]))
            height = position_m[2] - ground
            rate = self.p.speed_dn_mps if height > self.p.land_alt_low_m else self.p.land_speed_mps
            pos = np.array([self.hold[0], self.hold[1], position_m[2]])
            vel = np.array([0.0, 0.0, -rate])
            if height <= 0.05:
                self.landed = True
                self.reached.append(self.items[self.k].seq)
                self.k += 1
                self.complete = True
        elif self.leg is not None and not self.complete:
            off, vel = self.leg.offset(t)
            pos = self.leg.start + off
            if self.prev_leg is not None:
                if self.prev_leg.finished(t):
                    self.prev_leg = None
                else:
                    off0, vel0 = self.prev_leg.offset(t)
                    pos = pos + off0 - (self.prev_leg.end - self.prev_leg.start)
                    vel = vel + vel0
            leg_pair = (self.leg.start, self.leg.end)
            pos = pos - vel * self.lead_s
            self._curve_z = float(pos[2])
            vel = vel * min(max(self._scale[0] + self._scale[1] * self.lead_s, 0.0), 1.0)
            if self.leg_terrain or self.offset[0] != 0.0 or self.offset[1] != 0.0:
                off, v_off, a_off = self.offset
                pos = pos + np.array([0.0, 0.0, off])
                vel = vel + np.array([0.0, 0.0, v_off + a_off * self.lead_s])
                leg_pair = tuple(x + np.array([0.0, 0.0, off]) for x in leg_pair)
            self.hold = pos.copy()
        else:
            pos, vel = self.hold.copy(), np.zeros(3)
        if self.landed:
            pos, vel = np.array([self.hold[0], self.hold[1], position_m[2]]), np.zeros(3)
        return NavTarget(pos, vel, self.current_seq, tuple(self.reached), leg_pair, self.landed, self.complete)


_RELATIVE_FRAMES = frozenset({3, 6})
_AMSL_FRAMES = frozenset({0, 5})
_TERRAIN_FRAMES = frozenset({10, 11})


def nav_items(items: Sequence, frame, home_alt_m: float) -> list[NavItem]:
    """Mission items (objects with ``command``, ``frame``, ``params`` [7], numbered from 1) in ``frame``
    (a ``LocalFrame``), altitudes relative to home (frames 3/6) raised by ``home_alt_m``, AMSL
    ones (0/5) taken as the DEM datum, terrain ones (10/11) kept above terrain (``NavItem.terrain``:
    the navigator needs the autopilot's terrain). Items the AUTO model does not fly are refused, naming them."""
    out: list[NavItem] = []
    for seq, item in enumerate(items, start=1):
        cmd, fr, prm = int(item.command), int(item.frame), item.params
        if cmd == DO_CHANGE_SPEED:
            if int(prm[0]) in (0, 1) and prm[1] > 0:
                out.append(NavItem(seq, cmd, speed_mps=float(prm[1])))
            continue
        if cmd == NAV_RETURN_TO_LAUNCH:
            out.append(NavItem(seq, cmd))
            continue
        if cmd not in (NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND):
            raise ConfigurationError(f"mission item {seq}: MAV_CMD {cmd} is not flown by the AUTO model "
                                     "(WAYPOINT, TAKEOFF, LAND, RTL, DO_CHANGE_SPEED)")
        if fr in _RELATIVE_FRAMES:
            alt = float(prm[6]) + home_alt_m
        elif fr in _AMSL_FRAMES or fr in _TERRAIN_FRAMES:
            alt = float(prm[6])
        else:
            raise ConfigurationError(f"mission item {seq}: frame {fr} is not flown by the AUTO model "
                                     "(relative to home 3/6, AMSL 0/5, above terrain 10/11)")
        terrain = fr in _TERRAIN_FRAMES
        lat, lon = float(prm[4]), float(prm[5])
        if lat == 0.0 and lon == 0.0 or math.isnan(lat) or math.isnan(lon):
            out.append(NavItem(seq, cmd, None, alt, terrain=terrain))
        else:
            east, north = frame.to_local(lat, lon)
            out.append(NavItem(seq, cmd, (float(east), float(north), alt), alt, terrain=terrain))
    return out
