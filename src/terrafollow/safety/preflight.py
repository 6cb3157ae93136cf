"""Pre-flight check: may this mission be flown at this height above ground over this DEM?

``check_mission(terrain, mission, limits, vehicle) -> Verdict``. Findings are ``error`` (the
flight is refused), ``warning`` (flyable, but the controller will intervene) or ``info``
(the figures measured). Every finding names the place (leg, distance along the route, lat/lon).

Checks
------
(a) **Coverage.** The route, extended past both ends and buffered sideways (and around every
    waypoint) by ``margin_m = look_ahead + acceptance radius + GNSS error``, must lie on valid
    DEM cells: the controller reads the ground there. The first failing point in route order is
    reported, as outside the DEM or on a void.
(b) **Climb and descent rates.** The ground profile (sampled every ``step_m``, slope taken over
    ``slope_window_m``) times the planned horizontal speed (capped at the vehicle's lean-limited
    top speed, see (d); on climbs the top speed while climbing at the stop threshold, which the
    climb's extra thrust raises) gives the vertical rate the terrain demands. Where it exceeds
    ``stop_fraction`` of the limit the paper's stop rule halts horizontal motion: a warning with
    the share of the route affected. The stop rule makes any slope flyable *once stopped*; two
    things it cannot undo are hard failures (errors), with ``min_clearance_m`` (default 5 m: the
    paper's 99.7 % tracking-error bound) as the margin:

    * ``reference-below-ground``: the reference is the ground ``look_ahead_m`` *ahead* plus the
      AGL. Where the ground drops more than the AGL within the look-ahead, a vehicle stopped
      there (the stop rule fires on fast descents too) descends into the ground under it.
    * ``terrain-too-steep``, a **stopping bound**: at every point the vehicle is assumed as low as
      the controller lets it be while still moving (reference minus ``stop_fraction * max_climb /
      kp``, the error at which the PD output reaches the stop threshold), starting from zero
      vertical speed, from the top speed it can have while climbing, reacting after one control
      period, the command latency, the attitude lag and the velocity loop's lag (1 / PSC_VELXY_P),
      braking at ``WPNAV_ACCEL`` (jerk-limited) while climbing at ``WPNAV_ACCEL_Z`` up to the climb
      limit. Against the vehicle model braking from 9.9-11.4 m/s (31.8-39.8 m from the command
      on) this stopping distance, control period included, is 2-3 % shorter (without the velocity
      loop's lag it was 17-19 % shorter); SITL's is longer still (41.5 m from 11.6 m/s, where this
      gives 40.3 m): a margin, not a bound, which ``min_clearance_m`` covers. The
      conservative ground (highest bilinear DEM height within the GNSS error) along that stopping
      path must stay ``min_clearance_m`` below it.
(c) **Legal ceiling.** The wanted AGL must be at most the ceiling (error otherwise; a warning
    when within ``min_clearance_m`` of it). The mirror of the stopping bound gives how high the
    vehicle can get: starting as high as the controller lets it while moving (reference from the
    conservative ground, plus the stop-threshold error), descending as fast as its limits allow
    while it brakes. The legal measure (EU 2019/947: 120 m from the closest point of the Earth's
    surface) is taken as the distance to the nearest ground point of the route profile, an
    over-estimate (terrain beside the route can only be closer). Beyond the ceiling less the
    ``min_clearance_m`` tracking margin -> error (the stop-threshold error is not a strict bound:
    the PD's derivative term lets the error grow past it while the output stays below the threshold).
    A mission whose file states terrain-relative heights different from the wanted AGL gets a
    warning saying which one is used.
(d) **Speed.** A planned speed above ``max_level_speed_mps`` at the route's altitudes (the
    lean-limited top speed, lowest over the route's altitude range) is a warning: the command
    will be capped; (b) and (c) use the capped speed, the climb side of (b) the top speed while
    climbing at the stop threshold (the thrust that holds a 4.5 m/s climb also pushes harder
    forward at the lean limit: 12.0 against 9.9 m/s level at 150 m AMSL, 13.5 against 11.4 m/s at
    3000 m; ArduCopter SITL 13.9 m/s under a 5 m/s climb).

The bounds in (b) and (c) assume the vertical stop rule of the controller
(``stop_fraction < 1``); with ``stop_fraction = 1`` the clamped command never triggers it and
the check refuses to give a verdict (``ConfigurationError``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from terrafollow.errors import ConfigurationError, NoDataError, OutsideCoverageError
from terrafollow.vehicle.aero import climbing_top_speed_mps, max_level_speed_mps
from terrafollow.vehicle.params import VehicleParams

# PreflightLimits is read to build `terrafollow check --help`: the geodesy (PROJ), mission (pymavlink)
# and profile (matplotlib) modules are imported where a check runs.
if TYPE_CHECKING:
    from terrafollow.analysis.profile import RouteSamples
    from terrafollow.control import ControllerParams
    from terrafollow.mission import Mission

PAPER_ERROR_BOUND_M = 5.0  # paper, scenario A: 99.7 % of the tracking errors were below 5 m
LEGAL_CEILING_AGL_M = 120.0


class Severity(str, Enum):
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


@dataclass(frozen=True)
class Finding:
    """One result of the check.

    ``code``: stable identifier (e.g. ``"outside-dem"``); ``message``: one line naming the place;
    ``distance_m``: along the route from the first waypoint (negative before it);
    ``leg``: index i of the leg from waypoint i to i + 1; ``figures``: (name, value) pairs measured,
    names carrying their unit suffix.
    """

    severity: Severity
    code: str
    message: str
    distance_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    leg: int | None = None
    figures: tuple[tuple[str, float], ...] = ()

    def line(self) -> str:
        return f"{self.severity.value.upper():<7} {self.code}: {self.message}"


@dataclass(frozen=True)
class Verdict:
    """``ok`` is True when no finding is an error; ``reasons`` holds every finding, errors first."""

    ok: bool
    reasons: tuple[Finding, ...]

    @property
    def errors(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.reasons if f.severity is Severity.ERROR)

    @property
    def warnings(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.reasons if f.severity is Severity.WARNING)

    def codes(self, severity: Severity | None = None) -> tuple[str, ...]:
        return tuple(f.code for f in self.reasons if severity is None or f.severity is severity)

    def lines(self) -> list[str]:
        """One line per finding, then the verdict."""
        out = [f.line() for f in self.reasons]
        out.append("VERDICT: safe to fly" + (" (with warnings)" if self.warnings else "") if self.ok
                   else f"VERDICT: REFUSED ({len(self.errors)} error(s))")
        return out


@dataclass(frozen=True)
class PreflightLimits:
    """What the flight will be asked to do and the margins of the check (SI units).

    ``max_climb_mps``/``max_descent_mps``: the controller's vertical clamp (max_v_ver, paper 5 m/s);
    ``kp`` and ``stop_fraction`` and ``period_s`` as in ``ControllerParams``; ``gnss_error_m``:
    horizontal position error budget (conservative ground radius and coverage margin);
    ``step_m``: profile sampling; ``slope_window_m``: distance over which slopes are taken
    (default: the larger of the look-ahead and two steps).
    """

    target_agl_m: float = 40.0
    speed_mps: float = 15.0
    look_ahead_m: float = 8.0
    ceiling_agl_m: float = LEGAL_CEILING_AGL_M
    max_climb_mps: float = 5.0
    max_descent_mps: float = 5.0
    kp: float = 1.5
    stop_fraction: float = 0.9
    period_s: float = 0.2
    acceptance_radius_m: float = 2.0
    gnss_error_m: float = 3.0
    min_clearance_m: float = PAPER_ERROR_BOUND_M
    step_m: float = 5.0
    slope_window_m: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigurationError(f"pre-flight {f.name} must be a finite number, got {value!r}")
        positive = ("target_agl_m", "speed_mps", "ceiling_agl_m", "max_climb_mps", "max_descent_mps", "kp",
                    "period_s", "step_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigurationError(f"pre-flight {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("look_ahead_m", "acceptance_radius_m", "gnss_error_m", "min_clearance_m"):
            if getattr(self, name) < 0:
                raise ConfigurationError(f"pre-flight {name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.stop_fraction < 1:
            raise ConfigurationError(
                f"pre-flight check needs the controller's horizontal stop rule (0 < stop_fraction < 1), "
                f"got {self.stop_fraction!r}: with 1 the clamped vertical command never triggers it")
        if self.slope_window_m is not None and not self.slope_window_m > 0:
            raise ConfigurationError(f"pre-flight slope_window_m must be > 0, got {self.slope_window_m!r}")

    @property
    def margin_m(self) -> float:
        """Coverage margin around the route: look-ahead + acceptance radius + GNSS error, m."""
        return self.look_ahead_m + self.acceptance_radius_m + self.gnss_error_m

    @property
    def window_m(self) -> float:
        return self.slope_window_m if self.slope_window_m is not None else max(self.look_ahead_m, 2 * self.step_m)

    @classmethod
    def from_controller(cls, params: ControllerParams, ceiling_agl_m: float = LEGAL_CEILING_AGL_M,
                        gnss_error_m: float = 3.0, min_clearance_m: float = PAPER_ERROR_BOUND_M) -> PreflightLimits:
        """Limits of one (scalar) controller configuration; per-vehicle arrays are refused."""
        def scalar(name: str) -> float:
            value = np.asarray(getattr(params, name), dtype=float)
            if value.ndim:
                raise ConfigurationError(f"pre-flight check needs one controller, got {name} of shape {value.shape}")
            return float(value)

        v_ver = scalar("max_v_ver_mps")
        return cls(target_agl_m=scalar("target_agl_m"), speed_mps=scalar("max_v_hor_mps"),
                   look_ahead_m=scalar("look_ahead_m"), ceiling_agl_m=ceiling_agl_m, max_climb_mps=v_ver,
                   max_descent_mps=v_ver, kp=scalar("kp"), stop_fraction=params.stop_fraction,
                   period_s=params.period_s, acceptance_radius_m=params.acceptance_radius_m,
                   gnss_error_m=gnss_error_m, min_clearance_m=min_clearance_m)


# ---------------------------------------------------------------------------------------------


def _fmt_pos(lat: float, lon: float) -> str:
    return f"({lat:.6f}, {lon:.6f})"


def _where(s: RouteSamples, k: int, n_waypoints: int) -> str:
    leg = int(s.leg_index[k])
    return (f"leg {leg} (WP{leg}->WP{min(leg + 1, n_waypoints - 1)}), {s.distance_m[k]:.0f} m along the route "
            f"{_fmt_pos(s.lat_deg[k], s.lon_deg[k])}")


def _finding(severity: Severity, code: str, message: str, s: RouteSamples | None = None, k: int | None = None,
             **figures: float) -> Finding:
    if s is None or k is None:
        return Finding(severity, code, message, figures=tuple((n, float(v)) for n, v in figures.items()))
    return Finding(severity, code, message, distance_m=float(s.distance_m[k]), lat_deg=float(s.lat_deg[k]),
                   lon_deg=float(s.lon_deg[k]), leg=int(s.leg_index[k]),
                   figures=tuple((n, float(v)) for n, v in figures.items()))


@dataclass(frozen=True)
class _Probe:
    lat_deg: NDArray[np.float64]
    lon_deg: NDArray[np.float64]
    sample: NDArray[np.int64]  # index of the route sample each probe belongs to
    offset_m: NDArray[np.float64]  # distance from the route sample (0 on the route)
    what: tuple[str, ...]  # description of each kind
    kind: NDArray[np.int64]


def _leg_azimuths(s: RouteSamples, lat: NDArray[np.float64], lon: NDArray[np.float64]) -> NDArray[np.float64]:
    """Forward azimuth (deg) of the leg each sample lies on."""
    from terrafollow.geodesy import GEOD

    legs = np.clip(s.leg_index, 0, max(len(lat) - 2, 0))
    if len(lat) < 2:
        return np.zeros_like(s.distance_m)
    az, _, _ = GEOD.inv(lon[legs], lat[legs], lon[legs + 1], lat[legs + 1])
    return np.asarray(az, float)


def _coverage_probes(s: RouteSamples, lat: NDArray[np.float64], lon: NDArray[np.float64], margin_m: float,
                     step_m: float) -> _Probe:
    """Route samples, sideways margin points, points past both ends and around each waypoint."""
    from terrafollow.geodesy import GEOD

    k_all = np.arange(s.distance_m.size)
    az = _leg_azimuths(s, lat, lon)
    la, lo, idx, off, kind = [s.lat_deg], [s.lon_deg], [k_all], [np.zeros(k_all.size)], [np.zeros(k_all.size, int)]
    if margin_m > 0:
        for side, code in ((90.0, 1), (-90.0, 2)):
            plo, pla, _ = GEOD.fwd(s.lon_deg, s.lat_deg, az + side, np.full(k_all.size, margin_m))
            la.append(np.asarray(pla)); lo.append(np.asarray(plo)); idx.append(k_all)
            off.append(np.full(k_all.size, margin_m)); kind.append(np.full(k_all.size, code))
        ext = np.arange(step_m, margin_m + step_m, step_m).clip(max=margin_m)
        for k, sign, code in ((0, -1.0, 3), (k_all.size - 1, 1.0, 4)):
            base = az[k] if sign > 0 else az[k] + 180.0
            plo, pla, _ = GEOD.fwd(np.full(ext.size, s.lon_deg[k]), np.full(ext.size, s.lat_deg[k]),
                                   np.full(ext.size, base), ext)
            la.append(np.asarray(pla)); lo.append(np.asarray(plo)); idx.append(np.full(ext.size, k))
            off.append(ext); kind.append(np.full(ext.size, code))
        wp_k = np.searchsorted(s.distance_m, s.waypoint_distance_m).clip(max=k_all.size - 1)
        bearings = np.arange(0.0, 360.0, 30.0)
        for k in np.unique(wp_k):
            plo, pla, _ = GEOD.fwd(np.full(bearings.size, s.lon_deg[k]), np.full(bearings.size, s.lat_deg[k]),
                                   bearings, np.full(bearings.size, margin_m))
            la.append(np.asarray(pla)); lo.append(np.asarray(plo)); idx.append(np.full(bearings.size, k))
            off.append(np.full(bearings.size, margin_m)); kind.append(np.full(bearings.size, 5))
    what = ("on the route", "m right of the route", "m left of the route", "m before the first waypoint",
            "m past the last waypoint", "m from a waypoint")
    return _Probe(np.concatenate(la), np.concatenate(lo), np.concatenate(idx), np.concatenate(off), what,
                  np.concatenate(kind))


def _check_coverage(terrain, s: RouteSamples, mission: Mission, limits: PreflightLimits) -> tuple[list[Finding], bool]:
    """(a): findings, and whether the route itself (not only its margin) is fully on valid data."""
    p = _coverage_probes(s, mission.lat_deg, mission.lon_deg, limits.margin_m, limits.step_m)
    _, valid = terrain.heights_m(p.lat_deg, p.lon_deg, with_mask=True)
    valid = np.asarray(valid, bool)
    n_wp = len(mission.waypoints)
    if np.all(valid):
        return [_finding(Severity.INFO, "coverage",
                         f"route and a {limits.margin_m:g} m margin (look-ahead {limits.look_ahead_m:g} + acceptance "
                         f"{limits.acceptance_radius_m:g} + GNSS {limits.gnss_error_m:g} m) lie on valid DEM data "
                         f"({valid.size} points checked)", margin_m=limits.margin_m, points=valid.size)], True
    bad = np.flatnonzero(~valid)
    # route order: by route sample, then points before the start first
    order = np.lexsort((p.offset_m[bad], s.distance_m[p.sample[bad]] - np.where(p.kind[bad] == 3, p.offset_m[bad], 0)))
    findings: list[Finding] = []
    seen: set[str] = set()
    for i in bad[order]:
        try:
            terrain.height_m(float(p.lat_deg[i]), float(p.lon_deg[i]))
            code, what = "no-dem-data", "no usable DEM data (bilinear support incomplete)"
        except OutsideCoverageError:
            code, what = "outside-dem", "outside the DEM coverage"
        except NoDataError:
            code, what = "dem-void", "on a DEM void (no-data cell)"
        if code in seen:
            continue
        seen.add(code)
        k = int(p.sample[i])
        kind = int(p.kind[i])
        place = (f"the route at {_where(s, k, n_wp)}" if kind == 0 else
                 f"{_fmt_pos(p.lat_deg[i], p.lon_deg[i])}, {p.offset_m[i]:.0f} {p.what[kind]} at {_where(s, k, n_wp)}")
        n_same = int(np.sum(~valid))
        findings.append(Finding(
            Severity.ERROR, code,
            f"{place} is {what}; {n_same} of {valid.size} route/margin points lack valid ground "
            f"(margin {limits.margin_m:g} m)",
            distance_m=float(s.distance_m[k]), lat_deg=float(p.lat_deg[i]), lon_deg=float(p.lon_deg[i]),
            leg=int(s.leg_index[k]), figures=(("invalid_points", float(n_same)), ("checked_points", float(valid.size)),
                                              ("margin_m", limits.margin_m))))
    route_ok = bool(np.all(valid[p.kind == 0]))
    return findings, route_ok


@dataclass(frozen=True)
class _Reaction:
    """Kinematics from the moment the controller must react: arrays (M,) over time since then."""

    t_s: NDArray[np.float64]
    x_m: NDArray[np.float64]  # horizontal distance travelled while braking
    z_m: NDArray[np.float64]  # vertical distance gained toward the needed side


def _reaction(speed_mps: float, v_limit_mps: float, limits: PreflightLimits, vehicle: VehicleParams) -> _Reaction:
    """Brake from ``speed_mps`` (jerk-limited WPNAV_ACCEL) while accelerating vertically to ``v_limit_mps``."""
    a_h = vehicle.wpnav_accel_mps2
    # the velocity loop (PSC_VELXY_P) leaves the vehicle 1 / P behind its shaped velocity target
    dead_h = (limits.period_s + vehicle.command_latency_s + vehicle.atc_input_tc_s + 1.0 / vehicle.psc_velxy_p
              + a_h / (2.0 * vehicle.psc_jerk_xy_mps3))
    t_stop = dead_h + speed_mps / a_h
    t = np.linspace(0.0, t_stop, max(int(math.ceil(t_stop / 0.05)), 2) + 1)
    u = np.clip(t - dead_h, 0.0, None)
    x = speed_mps * np.minimum(t, dead_h) + speed_mps * u - 0.5 * a_h * u**2
    a_v = vehicle.wpnav_accel_z_mps2
    dead_v = (limits.period_s + vehicle.command_latency_s + vehicle.vertical_response_lag_s
              + a_v / (2.0 * vehicle.psc_jerk_z_mps3))
    w = np.clip(t - dead_v, 0.0, None)
    t_ramp = v_limit_mps / a_v
    z = np.where(w < t_ramp, 0.5 * a_v * w**2, 0.5 * a_v * t_ramp**2 + v_limit_mps * (w - t_ramp))
    return _Reaction(t, x, z)


def conservative_ground(terrain, s: RouteSamples, ground: NDArray[np.float64], radius_m: float) -> NDArray[np.float64]:
    """Highest bilinear DEM height at each sample and at 8 points ``radius_m`` around it, m (K,).

    ``Terrain.max_height_m`` bounds every bilinear height of every cell quad in reach, i.e. the
    highest *cell* near the point: on a 90 m SRTM grid over a slope that is tens of metres above
    any height the controller will read, and would refuse nearly every mountain route. The vehicle
    reads bilinear heights at its (GNSS-erroneous) position, so the conservative ground here is
    the highest of those within the GNSS error.
    """
    from terrafollow.geodesy import GEOD

    if radius_m <= 0:
        return ground
    k = ground.size
    best = ground.copy()
    for bearing in np.arange(0.0, 360.0, 45.0):
        lo, la, _ = GEOD.fwd(s.lon_deg, s.lat_deg, np.full(k, bearing), np.full(k, radius_m))
        h, ok = terrain.heights_m(np.asarray(la), np.asarray(lo), with_mask=True)
        best = np.where(np.asarray(ok, bool), np.fmax(best, np.asarray(h, float)), best)
    return best


def _stretches(mask: NDArray[np.bool_]) -> int:
    return int(np.sum(np.diff(np.concatenate(([0], mask.astype(np.int8)))) == 1))


def _share_m(mask: NDArray[np.bool_], d: NDArray[np.float64]) -> float:
    """Route length (m) where mask holds, each sample weighted by half its neighbouring intervals."""
    w = np.zeros_like(d)
    seg = np.diff(d)
    w[:-1] += seg / 2
    w[1:] += seg / 2
    return float(np.sum(w[mask]))


def _mission_altitudes(mission: Mission, limits: PreflightLimits) -> list[Finding]:
    from terrafollow.mission import AltitudeFrame

    terrain_alts = [(i, w.alt_m) for i, w in enumerate(mission.waypoints)
                    if w.alt_frame is AltitudeFrame.TERRAIN and w.alt_m is not None]
    other = sorted({w.alt_frame.value for w in mission.waypoints
                    if w.alt_frame is not AltitudeFrame.TERRAIN and w.alt_m is not None})
    out = []
    differing = [(i, a) for i, a in terrain_alts if abs(a - limits.target_agl_m) > 0.01]
    if differing:
        i, a = differing[0]
        out.append(_finding(Severity.WARNING, "mission-agl-differs",
                            f"the mission file asks {a:g} m above terrain at WP{i} ({mission.waypoints[i].source}) "
                            f"and at {len(differing) - 1} other waypoint(s); the wanted AGL used is {limits.target_agl_m:g} m",
                            mission_agl_m=a, used_agl_m=limits.target_agl_m))
    elif terrain_alts:
        out.append(_finding(Severity.INFO, "mission-agl",
                            f"the mission's terrain-relative altitudes ({terrain_alts[0][1]:g} m) match the wanted AGL"))
    if other:
        out.append(_finding(Severity.INFO, "mission-altitudes-ignored",
                            f"the mission's {'/'.join(other)} altitudes are not used: terrain following holds "
                            f"{limits.target_agl_m:g} m above the DEM ground"))
    return out


def check_mission(terrain, mission: Mission, limits: PreflightLimits = PreflightLimits(),
                  vehicle: VehicleParams | None = None) -> Verdict:
    """Check ``mission`` over ``terrain`` (a ``Terrain``) against ``limits``; see the module docstring.

    ``vehicle`` (default ``VehicleParams()``) gives the lean-limited top speed and the braking and
    vertical accelerations of the stopping bound. Raises ``ConfigurationError`` for limits that
    cannot describe a flight; terrain errors other than missing coverage propagate.
    """
    from terrafollow.analysis.profile import datum_name, sample_route

    vehicle = vehicle or VehicleParams()
    findings: list[Finding] = []
    n_wp = len(mission.waypoints)

    # (c) static ceiling
    if limits.target_agl_m > limits.ceiling_agl_m:
        findings.append(_finding(Severity.ERROR, "agl-above-ceiling",
                                 f"wanted AGL {limits.target_agl_m:g} m is above the legal ceiling of "
                                 f"{limits.ceiling_agl_m:g} m AGL", target_agl_m=limits.target_agl_m,
                                 ceiling_agl_m=limits.ceiling_agl_m))
    elif limits.target_agl_m > limits.ceiling_agl_m - limits.min_clearance_m:
        findings.append(_finding(Severity.WARNING, "agl-near-ceiling",
                                 f"wanted AGL {limits.target_agl_m:g} m leaves less than the {limits.min_clearance_m:g} m "
                                 f"tracking-error margin below the {limits.ceiling_agl_m:g} m ceiling"))
    findings.extend(_mission_altitudes(mission, limits))

    s = sample_route(mission.lat_deg, mission.lon_deg, limits.step_m)
    if s.distance_m[-1] <= 0.0:
        raise ConfigurationError(f"{mission.path}: the route has zero length (all waypoints coincide)")
    datum = datum_name(terrain)

    # (a) coverage
    cov, route_ok = _check_coverage(terrain, s, mission, limits)
    findings.extend(cov)
    if not route_ok:
        findings.append(_finding(Severity.INFO, "terrain-checks-skipped",
                                 "climb-rate, stopping and ceiling checks not run: the route itself lacks valid ground"))
        return _verdict(findings)

    ground = np.asarray(terrain.heights_m(s.lat_deg, s.lon_deg, with_mask=True)[0], float)
    cons = conservative_ground(terrain, s, ground, limits.gnss_error_m)
    d = s.distance_m
    lo, hi = int(np.argmin(ground)), int(np.argmax(ground))
    findings.append(_finding(Severity.INFO, "profile",
                             f"route {d[-1]:.0f} m, {n_wp} waypoints; ground {ground[lo]:.1f} m at {d[lo]:.0f} m to "
                             f"{ground[hi]:.1f} m at {d[hi]:.0f} m ({datum})",
                             length_m=d[-1], ground_min_m=ground[lo], ground_max_m=ground[hi]))

    # (d) speed: lean-limited top speed at the route's altitudes
    alts = np.array([ground[lo], ground[hi]]) + limits.target_agl_m
    tops = np.asarray(max_level_speed_mps(vehicle, alts), float)
    v_top, alt_top = float(np.min(tops)), float(alts[int(np.argmin(tops))])
    speed = min(limits.speed_mps, v_top)
    climb_stop_mps = limits.stop_fraction * limits.max_climb_mps
    v_climb = float(np.min(climbing_top_speed_mps(vehicle, alts, climb_stop_mps)))
    speed_up = min(limits.speed_mps, v_climb)
    if limits.speed_mps > v_top:
        findings.append(_finding(Severity.WARNING, "speed-capped",
                                 f"planned speed {limits.speed_mps:g} m/s is above the vehicle's lean-limited top speed "
                                 f"{v_top:.1f} m/s (ANGLE_MAX {vehicle.angle_max_deg:g} deg at {alt_top:.0f} m, {datum}): "
                                 f"the command will be capped; checks below use {speed:.1f} m/s, climbs "
                                 f"{speed_up:.1f} m/s (the top speed while climbing at {climb_stop_mps:.1f} m/s)",
                                 planned_speed_mps=limits.speed_mps, top_speed_mps=v_top,
                                 climbing_top_speed_mps=v_climb))

    # (b) demanded vertical rates
    w = limits.window_m
    slope = (np.interp(np.clip(d + w / 2, 0, d[-1]), d, ground) - np.interp(np.clip(d - w / 2, 0, d[-1]), d, ground)) \
        / np.maximum(np.clip(d + w / 2, 0, d[-1]) - np.clip(d - w / 2, 0, d[-1]), 1e-9)
    for sign, name, limit, v_h in ((1.0, "climb", limits.max_climb_mps, speed_up),
                                   (-1.0, "descent", limits.max_descent_mps, speed)):
        demanded = sign * slope * v_h
        k = int(np.argmax(demanded))
        threshold = limits.stop_fraction * limit
        over = demanded > threshold
        figs = dict(max_demanded_mps=max(demanded[k], 0.0), slope_pct=100 * abs(slope[k]),
                    slope_deg=math.degrees(math.atan(abs(slope[k]))), limit_mps=limit, speed_mps=v_h)
        if np.any(over):
            share = _share_m(over, d)
            first = int(np.argmax(over))
            findings.append(_finding(
                Severity.WARNING, f"stop-rule-{name}",
                f"the terrain demands {name} faster than {threshold:.1f} m/s ({limits.stop_fraction:g} x {limit:g}) on "
                f"{share:.0f} m ({100 * share / d[-1]:.1f} % of the route, {_stretches(over)} stretch(es)): the controller "
                f"will stop horizontally there; first at {_where(s, first, n_wp)}; worst {demanded[k]:.1f} m/s "
                f"(slope {100 * abs(slope[k]):.0f} %, {figs['slope_deg']:.0f} deg over {w:g} m) at {_where(s, k, n_wp)}",
                s, k, share_m=share, share_pct=100 * share / d[-1], **figs))
        elif demanded[k] <= 0.0:
            findings.append(_finding(Severity.INFO, f"{name}-rate", f"the route never demands a {name}", **figs))
        else:
            findings.append(_finding(
                Severity.INFO, f"{name}-rate",
                f"steepest {name} demands {max(demanded[k], 0.0):.2f} m/s at {v_h:.1f} m/s (slope "
                f"{100 * abs(slope[k]):.0f} % over {w:g} m), within the {threshold:.1f} m/s stop threshold, "
                f"at {_where(s, k, n_wp)}", s, k, **figs))

    # (b) the reference under a drop, the stopping bound against the ground; (c) against the ceiling
    findings.extend(_ground_clearance(s, ground, cons, speed_up, limits, vehicle, n_wp))
    if limits.target_agl_m <= limits.ceiling_agl_m:  # otherwise the static error above already refuses
        findings.append(_ceiling(s, ground, cons, speed, limits, vehicle, n_wp))
    return _verdict(findings)


def _ground_clearance(s: RouteSamples, ground: NDArray[np.float64], cons: NDArray[np.float64], speed: float,
                      limits: PreflightLimits, vehicle: VehicleParams, n_wp: int) -> list[Finding]:
    """(b) hard limits: the settled reference against the ground, and the climb stopping bound."""
    d = s.distance_m
    out: list[Finding] = []
    ref = np.interp(np.clip(d + limits.look_ahead_m, 0, d[-1]), d, ground) + limits.target_agl_m
    settled = ref - cons  # clearance of a vehicle holding the reference at each sample
    k = int(np.argmin(settled))
    if settled[k] < limits.min_clearance_m:
        drop = float(cons[k] - (ref[k] - limits.target_agl_m))
        out.append(_finding(
            Severity.ERROR, "reference-below-ground",
            f"the ground drops {drop:.0f} m within the {limits.look_ahead_m:g} m look-ahead at {_where(s, k, n_wp)}: "
            f"the reference (ground ahead + {limits.target_agl_m:g} m) lies "
            f"{f'{-settled[k]:.1f} m below' if settled[k] < 0 else f'only {settled[k]:.1f} m above'} the ground under "
            f"the vehicle (>= {limits.min_clearance_m:g} m above needed); stopped there by the descent rule, it would "
            f"descend into the ground. Shorten the look-ahead or fly higher", s, k, settled_clearance_m=settled[k], drop_m=drop,
            required_clearance_m=limits.min_clearance_m))
    e_move = limits.stop_fraction * limits.max_climb_mps / limits.kp
    climb = _reaction(speed, limits.max_climb_mps, limits, vehicle)
    reach = np.clip(d[:, None] + climb.x_m[None, :], 0, d[-1])  # (K, M)
    clearance = (ref - e_move)[:, None] + climb.z_m[None, :] - np.interp(reach, d, cons)
    clearance[settled < limits.min_clearance_m] = np.inf  # reported above
    kk, mm = np.unravel_index(int(np.argmin(clearance)), clearance.shape)
    c_min = float(clearance[kk, mm])
    stop_m = float(climb.x_m[-1])
    if not np.isfinite(c_min):
        return out
    rise = float(np.interp(reach[kk, mm], d, cons) - ground[kk])
    figs = dict(min_clearance_bound_m=c_min, stopping_distance_m=stop_m, ground_rise_m=rise,
                required_clearance_m=limits.min_clearance_m)
    if c_min < limits.min_clearance_m:
        out.append(_finding(
            Severity.ERROR, "terrain-too-steep",
            f"the ground rises {rise:.0f} m within {climb.x_m[mm]:.0f} m after {_where(s, kk, n_wp)}: braking from "
            f"{speed:.1f} m/s needs {stop_m:.0f} m while climbing at most {limits.max_climb_mps:g} m/s, leaving "
            f"{c_min:.1f} m clearance (< {limits.min_clearance_m:g} m required)", s, kk, **figs))
    else:
        out.append(_finding(
            Severity.INFO, "clearance-bound",
            f"worst-case clearance while stopping ({stop_m:.0f} m from {speed:.1f} m/s) is {c_min:.1f} m "
            f"(>= {limits.min_clearance_m:g} m) at {_where(s, kk, n_wp)}", s, kk, **figs))
    return out


def _ceiling(s: RouteSamples, ground: NDArray[np.float64], cons: NDArray[np.float64], speed: float,
             limits: PreflightLimits, vehicle: VehicleParams, n_wp: int) -> Finding:
    """(c) the highest the vehicle can get above the surface while braking and descending.

    The vehicle starts as high as it can be while moving (reference from the conservative ground
    plus the stop-threshold error). The legal measure (EU 2019/947: 120 m from the closest point of
    the Earth's surface) is the distance to the nearest ground point along the route profile; the
    sideways terrain, ignored, could only be closer, so this over-estimates it.
    """
    d = s.distance_m
    e_move = limits.stop_fraction * limits.max_descent_mps / limits.kp
    start_high = np.interp(np.clip(d + limits.look_ahead_m, 0, d[-1]), d, cons) + limits.target_agl_m + e_move
    descend = _reaction(speed, limits.max_descent_mps, limits, vehicle)
    reach = np.clip(d[:, None] + descend.x_m[None, :], 0, d[-1])
    alt = start_high[:, None] - descend.z_m[None, :]
    agl_below = alt - np.interp(reach, d, ground)
    worst_below = float(np.max(agl_below))
    allowed = limits.ceiling_agl_m - limits.min_clearance_m  # keep the tracking-error margin below it too
    over = np.argwhere(agl_below > allowed)
    slant_max, where = -np.inf, None
    if over.size:
        offsets = np.arange(-limits.ceiling_agl_m, limits.ceiling_agl_m + limits.step_m / 2, limits.step_m / 2)
        for chunk in np.array_split(over, max(1, over.shape[0] // 4096)):
            p = reach[chunk[:, 0], chunk[:, 1]]
            q = np.clip(p[:, None] + offsets[None, :], 0, d[-1])
            slant = np.hypot(q - p[:, None], alt[chunk[:, 0], chunk[:, 1]][:, None] - np.interp(q, d, ground)).min(axis=1)
            i = int(np.argmax(slant))
            if slant[i] > slant_max:
                slant_max, where = float(slant[i]), (int(chunk[i, 0]), int(chunk[i, 1]))
    figs = dict(max_agl_below_bound_m=worst_below, ceiling_agl_m=limits.ceiling_agl_m)
    if where is not None and slant_max > allowed:
        kk, mm = where
        return _finding(
            Severity.ERROR, "ceiling-exceeded",
            f"{descend.x_m[mm]:.0f} m after {_where(s, kk, n_wp)} the vehicle can be {slant_max:.0f} m from the nearest "
            f"ground ({agl_below[kk, mm]:.0f} m above the ground below), beyond the {limits.ceiling_agl_m:g} m ceiling "
            f"less the {limits.min_clearance_m:g} m tracking margin: "
            f"the reference {limits.look_ahead_m:g} m ahead is {start_high[kk] - e_move - limits.target_agl_m - ground[kk]:+.0f} m "
            f"from the ground here and the descent is limited to {limits.max_descent_mps:g} m/s",
            s, kk, max_surface_distance_m=slant_max, **figs)
    k = int(np.unravel_index(int(np.argmax(agl_below)), agl_below.shape)[0])
    note = (f"; where the ground below is farther, the nearest ground along the route stays within "
            f"{slant_max:.1f} m" if where is not None else "")
    return _finding(Severity.INFO, "ceiling-bound",
                    f"highest bound above the ground below {worst_below:.1f} m (<= {allowed:g} m: ceiling "
                    f"{limits.ceiling_agl_m:g} m less the {limits.min_clearance_m:g} m tracking margin) at "
                    f"{_where(s, k, n_wp)}{note}", s, k,
                    **figs, **({"max_surface_distance_m": slant_max} if where is not None else {}))


def _verdict(findings: list[Finding]) -> Verdict:
    rank = {Severity.ERROR: 0, Severity.WARNING: 1, Severity.INFO: 2}
    ordered = tuple(sorted(findings, key=lambda f: rank[f.severity]))
    return Verdict(ok=not any(f.severity is Severity.ERROR for f in findings), reasons=ordered)
