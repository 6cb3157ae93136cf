"""Terrain-adjusted AUTO missions: the fewest 3-D waypoints that keep straight legs in an AGL band.

``plan_mission(terrain, mission, PlanParams(...)) -> PlannedMission``.

The horizontal route is the source mission's (its waypoints are kept as corners); along it the
ground is sampled every ``step_m`` (default: the smaller of 2 m and half the DEM cell), bilinear.
The autopilot flies a straight 3-D line between waypoints (AC_WPNav: altitude linear in the
horizontal distance along the leg), so the planned altitude is a piecewise-linear function of the
distance along the route. At every sample it must lie in

* the **band**: ``ground + agl - tolerance .. ground + agl + tolerance`` (bilinear ground), and
* above the **clearance floor**: the conservative ground of ``check`` (the highest bilinear height
  within the GNSS error, :func:`terrafollow.safety.preflight.conservative_ground`) plus
  ``min_clearance_m`` (default the paper's 5 m tracking-error bound, as ``check``);

both narrowed at each sample by how far the ground between two samples can bulge from their chord
(half the local second difference, see ``_bulge_m``), so that the band also holds between samples.

Breakpoints are chosen greedily: from the last waypoint the leg is extended sample by sample while
a slope exists that stays in the band (the intersection of the slopes allowed by every sample
passed); it ends at the farthest such sample, at the end altitude (within the slope interval) from
which the next leg reaches farthest, with one step of look-ahead. Source waypoints always end a leg
(they are corners). This is not guaranteed minimal, but it never places a waypoint a longer leg
could have skipped from the same start.

Climb and descent: ArduCopter flies a leg at the horizontal speed unless its vertical component
would exceed WPNAV_SPEED_UP / WPNAV_SPEED_DN (AC_WPNav / SCurve ``kinematic_limit``). Legs are first
planned no steeper than those rates allow at the leg's speed; a leg the band forces steeper is
flown slower, announced by a DO_CHANGE_SPEED item (speed = the vertical limit / grade).

Refusals (:class:`PlanError`, nothing is written): the route leaving the DEM or crossing a void;
a band narrower than the DEM's own uncertainty (``tolerance_m`` below :func:`dem_uncertainty_m`);
a clearance floor above the band (AGL too low for the tolerance and the clearance); more mission
items than the autopilot stores (``max_items``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from terrafollow.analysis.profile import RouteSamples, datum_name, sample_route
from terrafollow.errors import TerrafollowError
from terrafollow.mission import EndAction, Mission
from terrafollow.planning.params import DEFAULT_SPEED_MPS, PlanError, PlanParams
from terrafollow.safety.preflight import conservative_ground
from terrafollow.vehicle.params import VehicleParams

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10

@dataclass(frozen=True)
class Item:
    """One MAVLink mission item as it will be uploaded (MISSION_ITEM_INT semantics, lat/lon in degrees).

    ``params``: param1..param7 (param5/6/7 = lat, lon, alt in ``frame``); ``source``: why it is there.
    """

    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]
    source: str

    @property
    def lat_deg(self) -> float:
        return self.params[4]

    @property
    def lon_deg(self) -> float:
        return self.params[5]

    @property
    def alt_m(self) -> float:
        return self.params[6]


@dataclass(frozen=True)
class LegCheck:
    """Straight 3-D legs sampled against the DEM: the figures ``plan`` prints and the tests re-check.

    ``worst_deviation_m``: largest |AGL - wanted| (m) and where (``worst_lat_deg``/``worst_lon_deg``,
    ``worst_distance_m`` along the route); ``min_clearance_m``: smallest height above the
    conservative ground (m) and where; ``samples``: points checked.
    """

    worst_deviation_m: float
    worst_distance_m: float
    worst_lat_deg: float
    worst_lon_deg: float
    min_clearance_m: float
    min_clearance_distance_m: float
    samples: int


@dataclass(frozen=True)
class PlannedMission:
    """A terrain-adjusted mission.

    ``items``: in upload order after home (seq 1..); ``home``: (lat, lon, alt in the DEM datum);
    ``waypoint_*``: the NAV_WAYPOINTs (n,) with absolute altitudes (DEM datum), the ground under
    them and their distance along the route; ``params``: what was asked; ``vertical_datum``: of every
    absolute height; ``check``: the legs re-sampled every 2 m; ``dem_uncertainty_m``: see
    :func:`dem_uncertainty_m`; ``notes``: what the user should know (added items, datum warnings).
    """

    items: tuple[Item, ...]
    home: tuple[float, float, float]
    waypoint_lat_deg: NDArray[np.float64]
    waypoint_lon_deg: NDArray[np.float64]
    waypoint_alt_m: NDArray[np.float64]
    waypoint_ground_m: NDArray[np.float64]
    waypoint_distance_m: NDArray[np.float64]
    leg_speed_mps: NDArray[np.float64]
    params: PlanParams
    speed_mps: float
    vertical_datum: str
    source: str
    name: str
    check: LegCheck
    dem_uncertainty_m: float
    notes: tuple[str, ...] = field(default=())

    @property
    def n_waypoints(self) -> int:
        return int(self.waypoint_lat_deg.size)

    @property
    def frame(self) -> int:
        return {"relative": MAV_FRAME_GLOBAL_RELATIVE_ALT, "terrain": MAV_FRAME_GLOBAL_TERRAIN_ALT}.get(
            self.params.frame, MAV_FRAME_GLOBAL)


def _fmt(lat: float, lon: float) -> str:
    return f"(lat {lat:.6f}, lon {lon:.6f})"


def _ground(terrain, s: RouteSamples, what: str) -> NDArray[np.float64]:
    """Bilinear ground at the samples; PlanError naming the first point off the DEM or on a void."""
    h, valid = terrain.heights_m(s.lat_deg, s.lon_deg, with_mask=True)
    valid = np.asarray(valid, bool)
    if not valid.all():
        k = int(np.flatnonzero(~valid)[0])
        leg = int(s.leg_index[k])
        raise PlanError(f"{what}: the route leaves the DEM or crosses a void on leg {leg} (WP{leg}->WP{leg + 1}), "
                        f"{s.distance_m[k]:.0f} m along it {_fmt(s.lat_deg[k], s.lon_deg[k])}: no ground to plan over")
    return np.asarray(h, float)


def _bulge_m(ground: NDArray[np.float64]) -> NDArray[np.float64]:
    """How far the ground between neighbouring samples can leave their chord, m (K,).

    Bilinear ground along a line is piecewise quadratic with slope kinks at cell edges. A kink of
    slope change s at fraction f of an interval h leaves the chord by s h f (1 - f) <= s h / 4,
    while the second differences at the interval's two ends are s h (1 - f) and s h f, the larger
    at least s h / 2: half the larger second difference bounds it (and a curvature's h^2 g'' / 8).
    Each sample takes the largest over the intervals touching it."""
    second = np.zeros_like(ground)
    if ground.size >= 3:
        second[1:-1] = np.abs(ground[2:] - 2.0 * ground[1:-1] + ground[:-2]) / 2.0
    out = second.copy()
    out[1:] = np.maximum(out[1:], second[:-1])
    out[:-1] = np.maximum(out[:-1], second[1:])
    return out


def cell_size_m(terrain) -> float:
    """The finest DEM cell of the terrain's files, m."""
    return float(min(min(i.resolution_m) for i in terrain.info()))


def dem_uncertainty_m(terrain, mission: Mission, accuracy_m: float = 0.0) -> float:
    """The DEM's own height uncertainty along the route (1-sigma, m).

    A grid knows the ground only at its nodes: between them bilinear interpolation misses the
    curvature by about |second difference over one cell| / 8 (the linear-interpolation error bound
    h^2 |g''| / 8 with h the cell size). Its RMS along the route, combined (root sum of squares)
    with the product's stated vertical accuracy ``accuracy_m`` (not in the file, hence an input).
    """
    cell = cell_size_m(terrain)
    s = sample_route(mission.lat_deg, mission.lon_deg, cell)
    g = _ground(terrain, s, mission.path)
    interp = np.abs(g[2:] - 2.0 * g[1:-1] + g[:-2]) / 8.0 if g.size >= 3 else np.zeros(1)
    return float(math.hypot(float(np.sqrt(np.mean(interp ** 2))), accuracy_m))


SLOW_SPEED_STEP_MPS = 0.5
"""Slowed legs fly at a multiple of this below the speed their grade allows, so that consecutive steep
legs share one DO_CHANGE_SPEED item instead of one each."""


def _slow_speed(allowed_mps: float) -> float:
    return max(math.floor(allowed_mps / SLOW_SPEED_STEP_MPS) * SLOW_SPEED_STEP_MPS, SLOW_SPEED_STEP_MPS)


def _leg_speeds(mission: Mission, default: float) -> NDArray[np.float64]:
    """Horizontal speed in force on each source leg i -> i + 1 (the file's, else ``default``)."""
    wps = mission.waypoints
    return np.array([wps[i + 1].speed_mps or default for i in range(len(wps) - 1)], float)


def _breakpoints(d: NDArray[np.float64], lower: NDArray[np.float64], upper: NDArray[np.float64],
                 wanted: NDArray[np.float64], corners: NDArray[np.int64], climb_grade: NDArray[np.float64],
                 descent_grade: NDArray[np.float64]) -> tuple[list[int], list[float], list[bool]]:
    """Greedy farthest-reach piecewise-linear fit in [lower, upper] (arrays (K,) over samples at distances d).

    From each breakpoint the leg goes to the farthest sample some slope reaches while staying in the
    band; of the end altitudes that slope range allows (5 spread over it, and the one nearest the
    wanted height), the one from which the next leg reaches farthest is taken (ties: nearest the
    wanted height). Returns sample indices of the breakpoints, their altitudes and, per leg, whether
    it is steeper than the grade limits (``climb_grade``/``descent_grade``, per sample).
    """
    is_corner = np.zeros(d.size, bool)
    is_corner[corners] = True
    last = d.size - 1

    def reach(k0: int, z0: float) -> tuple[int, float, float, bool] | None:
        for use_limits in (True, False):
            lo, hi = (-descent_grade[k0 + 1], climb_grade[k0 + 1]) if use_limits else (-np.inf, np.inf)
            best = None
            for j in range(k0 + 1, d.size):
                dd = d[j] - d[k0]
                if dd <= 0:
                    continue
                lo = max(lo, (lower[j] - z0) / dd)
                hi = min(hi, (upper[j] - z0) / dd)
                if lo > hi:
                    break
                best = (j, lo, hi, use_limits)
                if is_corner[j]:
                    break
            if best is not None:
                return best
        return None

    ks = [0]
    zs = [float(np.clip(wanted[0], lower[0], upper[0]))]
    steep: list[bool] = []
    k0 = 0
    while k0 < last:
        z0 = zs[-1]
        found = reach(k0, z0)
        if found is None:
            raise PlanError(f"no straight leg from {d[k0]:.0f} m along the route stays in the band to the next "
                            f"sample {d[k0 + 1] - d[k0]:.2f} m on")
        j, lo, hi, limited = found
        dd = d[j] - d[k0]
        centred = float(np.clip((wanted[j] - z0) / dd, lo, hi))
        slopes = [centred] if j == last or not np.isfinite(hi - lo) else [centred, *np.linspace(lo, hi, 5)]
        best_key, z_end = None, z0 + centred * dd
        for slope in slopes:
            z = z0 + slope * dd
            nxt = reach(j, z) if j < last else None
            key = (nxt[0] if nxt is not None else (last if j == last else -1), -abs(z - wanted[j]))
            if best_key is None or key > best_key:
                best_key, z_end = key, z
        ks.append(j)
        zs.append(float(z_end))
        steep.append(not limited)
        k0 = j
    return ks, zs, steep


def check_legs(terrain, lat_deg: NDArray[np.float64], lon_deg: NDArray[np.float64], alt_m: NDArray[np.float64],
               agl_m: float, gnss_error_m: float = 3.0, step_m: float = 2.0) -> LegCheck:
    """Sample the straight 3-D legs through the waypoints (altitudes ``alt_m`` in the DEM datum) every
    ``step_m``: worst |AGL - ``agl_m``| against the bilinear ground, and the smallest height above the
    conservative ground (``check``'s, within ``gnss_error_m``). PlanError if a leg leaves the DEM."""
    s = sample_route(lat_deg, lon_deg, step_m)
    g = _ground(terrain, s, "plan")
    z = np.interp(s.distance_m, s.waypoint_distance_m, np.asarray(alt_m, float))
    return flown_check(terrain, s, g, z, agl_m, gnss_error_m)


def flown_check(terrain, s: RouteSamples, g: NDArray[np.float64], z: NDArray[np.float64], agl_m: float,
                gnss_error_m: float) -> LegCheck:
    """The :class:`LegCheck` of altitudes ``z`` flown over the samples ``s`` of bilinear ground ``g`` (DEM datum)."""
    cons = conservative_ground(terrain, s, g, gnss_error_m)
    dev = np.abs(z - g - agl_m)
    clear = z - cons
    k, m = int(np.argmax(dev)), int(np.argmin(clear))
    return LegCheck(float(dev[k]), float(s.distance_m[k]), float(s.lat_deg[k]), float(s.lon_deg[k]),
                    float(clear[m]), float(s.distance_m[m]), int(s.distance_m.size))


def plan_mission(terrain, mission: Mission, params: PlanParams = PlanParams(),
                 vehicle: VehicleParams | None = None) -> PlannedMission:
    """Plan ``mission`` over ``terrain`` (a ``Terrain``); see the module docstring. Raises PlanError."""
    vehicle = vehicle or VehicleParams()
    p = params
    if len(mission.waypoints) < 2 or mission.length_m <= 0.0:
        raise PlanError(f"{mission.path}: the route needs two distinct waypoints to plan legs along")
    if p.frame == "terrain":
        from terrafollow.planning.terrain_frame import plan_terrain_frame

        return plan_terrain_frame(terrain, mission, p)
    uncertainty = dem_uncertainty_m(terrain, mission, p.dem_accuracy_m)
    if p.tolerance_m < uncertainty:
        raise PlanError(
            f"{mission.path}: tolerance {p.tolerance_m:g} m is below the DEM's own uncertainty along the route, "
            f"{uncertainty:.2f} m (interpolation between {cell_size_m(terrain):.1f} m cells"
            + (f" and the stated accuracy {p.dem_accuracy_m:g} m" if p.dem_accuracy_m else "")
            + "): the band would be narrower than what the DEM knows about the ground")
    step = p.step_m if p.step_m is not None else min(2.0, cell_size_m(terrain) / 2.0)
    s = sample_route(mission.lat_deg, mission.lon_deg, step)
    d = s.distance_m
    g = _ground(terrain, s, mission.path)
    cons = conservative_ground(terrain, s, g, p.gnss_error_m)
    bulge = _bulge_m(g)
    upper = g + p.agl_m + p.tolerance_m - bulge
    lower = np.maximum(g + p.agl_m - p.tolerance_m, cons + p.min_clearance_m) + bulge
    bad = lower > upper
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise PlanError(
            f"{mission.path}: at {d[k]:.0f} m along the route {_fmt(s.lat_deg[k], s.lon_deg[k])} the clearance floor "
            f"(ground within the {p.gnss_error_m:g} m GNSS error {cons[k]:.1f} m + {p.min_clearance_m:g} m) lies above the "
            f"band {p.agl_m:g} +- {p.tolerance_m:g} m over the ground {g[k]:.1f} m: fly higher or widen the tolerance")

    speed = float(p.speed_mps or mission.waypoints[1].speed_mps or mission.default_speed_mps or DEFAULT_SPEED_MPS)
    source_speeds = _leg_speeds(mission, speed)
    if p.speed_mps is not None:
        source_speeds = np.full(source_speeds.shape, speed)
    sample_speed = source_speeds[np.clip(s.leg_index, 0, source_speeds.size - 1)]
    climb_grade = vehicle.wpnav_speed_up_mps / sample_speed
    descent_grade = vehicle.wpnav_speed_dn_mps / sample_speed
    corners = np.searchsorted(d, s.waypoint_distance_m).clip(max=d.size - 1)
    ks, zs, _ = _breakpoints(d, lower, upper, g + p.agl_m, corners, climb_grade, descent_grade)
    ks_arr = np.asarray(ks)
    z = np.asarray(zs)
    lat, lon = s.lat_deg[ks_arr], s.lon_deg[ks_arr]

    # speed of each planned leg: the source leg's, slowed where the grade exceeds the vertical limits
    leg_speed = np.empty(len(ks) - 1)
    for i in range(len(ks) - 1):
        v = float(sample_speed[ks[i] + 1])
        grade = (z[i + 1] - z[i]) / (d[ks[i + 1]] - d[ks[i]])
        limit = vehicle.wpnav_speed_up_mps if grade > 0 else vehicle.wpnav_speed_dn_mps
        leg_speed[i] = v if abs(grade) * v <= limit * (1 + 1e-9) else _slow_speed(limit / abs(grade))

    notes: list[str] = []
    take_lat, take_lon, home_alt = take_off_point(terrain, mission)
    datum = datum_name(terrain)
    offset = home_alt if p.frame == "relative" else 0.0
    frame = MAV_FRAME_GLOBAL_RELATIVE_ALT if p.frame == "relative" else MAV_FRAME_GLOBAL
    if p.frame == "amsl":
        notes.append(f"altitudes are AMSL in the DEM's vertical datum ({datum}); the autopilot's AMSL comes from "
                     "GNSS (ellipsoid-based, corrected by the receiver's own geoid model): check the two agree at "
                     "the take-off point before flying, or plan relative to home")
    else:
        notes.append(f"altitudes are relative to home: home is the DEM height at the take-off point, "
                     f"{home_alt:.1f} m ({datum}); the vehicle must take off there")

    items = start_items(mission, float(z[0] - home_alt), speed, notes)
    current = speed
    for i in range(len(ks)):
        if i > 0 and abs(leg_speed[i - 1] - current) > 1e-6:
            current = float(leg_speed[i - 1])
            why = "leg steeper than WPNAV_SPEED_UP/DN allow at the mission speed" if current < sample_speed[ks[i - 1] + 1] \
                else "speed of the source mission's leg"
            items.append(Item(MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, (1.0, current, -1.0, 0.0, 0.0, 0.0, 0.0), why))
        items.append(Item(MAV_CMD_NAV_WAYPOINT, frame, (0.0, 0.0, 0.0, 0.0, float(lat[i]), float(lon[i]),
                                                         float(z[i] - offset)),
                          f"planned waypoint {i} at {d[ks[i]]:.0f} m along the route"))
    finish_items(mission, items, len(ks), p.max_items)

    z_written = np.array([it.alt_m for it in items if it.command == MAV_CMD_NAV_WAYPOINT]) + offset
    check = check_legs(terrain, lat, lon, z_written, p.agl_m, p.gnss_error_m)
    return PlannedMission(
        items=tuple(items), home=(float(take_lat), float(take_lon), home_alt),
        waypoint_lat_deg=lat, waypoint_lon_deg=lon, waypoint_alt_m=z_written, waypoint_ground_m=g[ks_arr],
        waypoint_distance_m=d[ks_arr], leg_speed_mps=leg_speed, params=p, speed_mps=speed, vertical_datum=datum,
        source=mission.path, name=mission.name or "terrafollow plan", check=check, dem_uncertainty_m=uncertainty,
        notes=tuple(notes))


def take_off_point(terrain, mission: Mission) -> tuple[float, float, float]:
    """(lat, lon, DEM height) of home: the mission's home, else its first waypoint; PlanError off the DEM."""
    lat, lon = ((mission.home.lat_deg, mission.home.lon_deg) if mission.home is not None
                else (float(mission.lat_deg[0]), float(mission.lon_deg[0])))
    try:
        return float(lat), float(lon), float(terrain.height_m(lat, lon))
    except TerrafollowError as exc:
        raise PlanError(f"{mission.path}: take-off point {_fmt(lat, lon)}: {exc}") from None


def start_items(mission: Mission, first_rel_alt_m: float, speed_mps: float, notes: list[str]) -> list[Item]:
    """TAKEOFF (the source's, else a climb at home to ``first_rel_alt_m`` above it) and the mission speed."""
    if mission.takeoff_alt_m is not None:
        takeoff = Item(MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(mission.takeoff_alt_m)), "take-off item of the source mission")
    else:
        takeoff = Item(MAV_CMD_NAV_TAKEOFF, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, round(first_rel_alt_m, 2)),
                       "take-off added: climb above home to the first waypoint's altitude")
        notes.append("the source mission has no take-off item: one was added (climb at home to the first "
                     "waypoint's altitude), as ArduCopter's AUTO needs one to start from the ground")
    return [takeoff, Item(MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, (1.0, speed_mps, -1.0, 0.0, 0.0, 0.0, 0.0),
                          "mission speed")]


def finish_items(mission: Mission, items: list[Item], n_waypoints: int, max_items: int) -> None:
    """Append the source mission's end item (RTL / LAND); PlanError when the autopilot cannot store the plan."""
    if mission.end_action is EndAction.RETURN_TO_LAUNCH:
        items.append(Item(MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_FRAME_MISSION, (0.0,) * 7, "end item of the source mission (RTL)"))
    elif mission.end_action is EndAction.LAND:
        items.append(Item(MAV_CMD_NAV_LAND, MAV_FRAME_GLOBAL_RELATIVE_ALT, (0.0,) * 7,
                          "end item of the source mission (land at the last waypoint)"))
    if len(items) + 1 > max_items:
        raise PlanError(f"{mission.path}: the plan needs {len(items) + 1} mission items (home included, "
                        f"{n_waypoints} waypoints) but the autopilot stores {max_items} (--max-items; ArduCopter's limit "
                        "depends on the board's storage): widen the tolerance or split the route")
