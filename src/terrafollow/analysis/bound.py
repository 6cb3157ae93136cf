"""The physical limit of terrain following on a route: offline optimal control with full terrain knowledge.

What is the smallest AGL error any controller could achieve on this route, with this vehicle, in a
given flight time? Direct transcription over distance (the route is fixed, so distance is the
natural independent variable and time is the integral of ds / v), solved by IPOPT through CasADi.
The formulation is stated in ``docs/bound.md``; in short, on samples s_k every ``step_m``:

- states: altitude h_k, climb rate w_k, vertical acceleration a_k, horizontal speed v_k;
- time: dt_k = 2 ds / (v_k + v_k+1), T = sum dt_k;
- dynamics (trapezoidal): h_k+1 = h_k + dt_k (w_k + w_k+1) / 2, w_k+1 = w_k + dt_k (a_k + a_k+1) / 2;
- limits: -v_down <= w <= v_up (the controller's clamp); |a| <= WPNAV_ACCEL_Z and |a_k+1 - a_k| <=
  PSC_JERK_Z dt_k, both scaled by ArduCopter's overspeed gain (2 |w| / WPNAV_SPEED_UP or _DN above those
  rates; downward acceleration at most 7.5 m/s^2) taken at its least value over each interval (the climb
  rate nearest the hover), so the limits hold along the interval, not only at its ends;
  |v_k+1^2 - v_k^2| <= 2 WPNAV_ACCEL ds; 0 <= v_k <= cap_k (the lean-limited speed at the wanted
  altitude, the corner speeds of the controllers' corner rule); start in a hover at the wanted height
  (v_0 = w_0 = a_0 = 0);
- objective: the time-weighted mean square AGL error e = h - ground - AGL by Simpson's rule over each
  interval (its middle the cubic through the ends' heights and climb rates, against the DEM there),
  subject to T <= budget. Sweeping the budget from the shortest flight the speed caps allow to the
  shortest flight with (almost) no error traces the Pareto front of error against flight time.

A solution's error is measured as a flight's is: its continuous trajectory (that cubic in time, constant
horizontal acceleration within each interval) against the DEM under the route every metre, not at the
samples only (between them the bilinear DEM bends where the optimiser does not look).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from terrafollow.control.route_profile import RouteProfile
from terrafollow.control.terrain_following import ControllerParams, GroundFunction, Route, _corner_speed2
from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.vehicle import VehicleParams, max_level_speed_mps
from terrafollow.vehicle.aero import climbing_top_speed_mps
from terrafollow.vehicle.shaping import MAX_DECEL_Z_MPS2, OVERSPEED_GAIN_Z


FINE_STEP_M = 1.0
"""Spacing of the ground profile a solution's error is measured on, m."""
SMOOTH_CLIMB_MPS = 0.02
"""Smoothing of the least and greatest climb rate over an interval (the overspeed gain's argument), m/s."""


class BoundError(TerrafollowError):
    """The optimiser found no solution (infeasible limits, or IPOPT failed)."""


@dataclass(frozen=True)
class BoundLimits:
    """The vehicle's limits the bound respects (SI units).

    ``v_up_mps``/``v_down_mps``: climb and descent clamp (the controller's, 5 m/s); ``accel_z_mps2``
    (WPNAV_ACCEL_Z) raised by the overspeed gain above ``speed_up_mps``/``speed_dn_mps`` (WPNAV_SPEED_UP/DN);
    ``jerk_z_mps3`` (PSC_JERK_Z); ``accel_hor_mps2`` (WPNAV_ACCEL); ``max_v_hor_mps`` the commanded
    speed limit (the lean-limited speed also caps it along the route).
    """

    v_up_mps: float = 5.0
    v_down_mps: float = 5.0
    accel_z_mps2: float = 1.0
    speed_up_mps: float = 2.5
    speed_dn_mps: float = 1.5
    jerk_z_mps3: float = 5.0
    accel_hor_mps2: float = 2.5
    max_v_hor_mps: float = 15.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"bound limit {name} must be > 0, got {value!r}")

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams, max_v_ver_mps: float = 5.0, max_v_hor_mps: float = 15.0) -> BoundLimits:
        return cls(v_up_mps=max_v_ver_mps, v_down_mps=max_v_ver_mps, accel_z_mps2=vehicle.wpnav_accel_z_mps2,
                   speed_up_mps=vehicle.wpnav_speed_up_mps, speed_dn_mps=vehicle.wpnav_speed_dn_mps,
                   jerk_z_mps3=vehicle.psc_jerk_z_mps3, accel_hor_mps2=vehicle.wpnav_accel_mps2,
                   max_v_hor_mps=max_v_hor_mps)


@dataclass(frozen=True)
class BoundProblem:
    """One route's optimal-control problem: arrays (K,) over distance samples ``step_m`` apart; ``fine_distance_m``
    and ``fine_ground_m`` (F,) the DEM under the route every metre, on which a solution's error is measured
    (None: at the samples only)."""

    distance_m: NDArray[np.float64]
    ground_m: NDArray[np.float64]
    speed_cap_mps: NDArray[np.float64]
    target_agl_m: float
    limits: BoundLimits
    fine_distance_m: NDArray[np.float64] | None = None
    fine_ground_m: NDArray[np.float64] | None = None
    command_cap_mps: NDArray[np.float64] | None = None
    lean_mps: NDArray[np.float64] | None = None
    lean_per_climb: NDArray[np.float64] | None = None

    @classmethod
    def from_route(cls, route: Route, ground: GroundFunction, target_agl_m: float, *,
                   vehicle: VehicleParams | None = None, limits: BoundLimits | None = None, step_m: float = 5.0,
                   corners: ControllerParams | None = None) -> BoundProblem:
        """Sample ``route`` over ``ground``; speed caps from the vehicle's lean limit at ground + AGL and the
        corner rule of ``corners`` (default: the controllers' default corner rule, final waypoint free)."""
        vehicle = vehicle or VehicleParams()
        limits = limits or BoundLimits.from_vehicle(vehicle)
        prof = RouteProfile.sample(route, ground, step_m, cell_m=0.0, lateral_m=0.0)
        if not prof.valid.all():
            raise ConfigurationError(f"the route lacks valid terrain {prof.first_invalid_m:.0f} m along it: "
                                     "the bound needs the ground everywhere")
        wanted = prof.ground_m + target_agl_m
        lean = np.asarray(max_level_speed_mps(vehicle, wanted), float)
        # a climb adds thrust at the same lean, so speed: the tangent at level flight of the (concave) top speed
        # against the climb rate lies above it, so the bound never allows less than the vehicle has
        slope = (np.asarray(climbing_top_speed_mps(vehicle, wanted, 0.5), float)
                 - np.asarray(climbing_top_speed_mps(vehicle, wanted, -0.5), float))
        command = np.full(lean.size, limits.max_v_hor_mps)
        corner = np.sqrt(_corner_speed2(route, corners or ControllerParams()))
        corner[-1] = np.inf  # the flight ends on reaching the last waypoint, at any speed
        at_wp = np.clip(np.searchsorted(prof.distance_m, prof.waypoint_distance_m), 0, command.size - 1)
        np.minimum.at(command, at_wp, corner)
        # the shortest flight (min_time_s) follows the wanted height's climb (slope x speed, within the climb
        # limits) at the lean limit that climb gives: the fixed point of v = lean + k clip(slope v)
        grade = np.gradient(wanted, prof.distance_m) if wanted.size > 1 else np.zeros(1)
        cap = np.minimum(command, lean)
        for _ in range(20):
            climb = np.clip(grade * cap, -limits.v_down_mps, limits.v_up_mps)
            cap = np.minimum(command, lean + slope * climb)
        fine = RouteProfile.sample(route, ground, FINE_STEP_M, cell_m=0.0, lateral_m=0.0)
        return cls(prof.distance_m, prof.ground_m, cap, float(target_agl_m), limits, fine.distance_m, fine.ground_m,
                   command, lean, slope)

    def min_time_s(self) -> float:
        """Shortest flight the speed caps and horizontal acceleration allow, ignoring height (s)."""
        from terrafollow.control.preview import accel_passes

        v = np.sqrt(accel_passes(self.speed_cap_mps ** 2, self.distance_m, self.limits.accel_hor_mps2,
                                 self.limits.accel_hor_mps2, 0.0))
        return float(np.sum(2.0 * np.diff(self.distance_m) / np.maximum(v[1:] + v[:-1], 1e-9)))

    def mid_ground_m(self) -> NDArray[np.float64]:
        """The ground half-way along each sample interval (K-1,), m: the fine profile's, else the chord's."""
        mid = 0.5 * (self.distance_m[1:] + self.distance_m[:-1])
        if self.fine_distance_m is None:
            return 0.5 * (self.ground_m[1:] + self.ground_m[:-1])
        return np.interp(mid, self.fine_distance_m, self.fine_ground_m)


@dataclass(frozen=True)
class BoundSolution:
    """An optimal flight: arrays (K,) over the problem's distance samples, figures of its AGL error.

    ``agl_error_m`` is the error at the samples; ``rms_m`` and ``max_abs_m`` are measured along the
    continuous trajectory against the DEM between them (:func:`trajectory_error_m`)."""

    time_budget_s: float
    flight_time_s: float
    rms_m: float
    max_abs_m: float
    distance_m: NDArray[np.float64]
    time_s: NDArray[np.float64]
    height_m: NDArray[np.float64]
    agl_error_m: NDArray[np.float64]
    climb_mps: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    accel_up_mps2: NDArray[np.float64]

    def time_at_distance_s(self, distance_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """When the flight passes ``distance_m`` (s): constant horizontal acceleration within each interval, so
        ``v^2`` is linear in distance and ``dt = 2 (x - s_k) / (v_k + v(x))``, the transcription's ``dt_k`` at its end."""
        s, t, v = self.distance_m, self.time_s, self.speed_mps
        x = np.clip(np.asarray(distance_m, float), s[0], s[-1])
        k = np.clip(np.searchsorted(s, x, side="right") - 1, 0, s.size - 2)
        frac = (x - s[k]) / np.maximum(s[k + 1] - s[k], 1e-12)
        vx = np.sqrt(np.maximum(v[k] ** 2 + (v[k + 1] ** 2 - v[k] ** 2) * frac, 0.0))
        return t[k] + 2.0 * (x - s[k]) / np.maximum(v[k] + vx, 1e-9)

    def height_at_time_m(self, time_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The altitude at ``time_s`` (m): the cubic through each interval's heights and climb rates, the
        trajectory the trapezoidal dynamics describe."""
        from scipy.interpolate import CubicHermiteSpline

        t = np.clip(np.asarray(time_s, float), self.time_s[0], self.time_s[-1])
        keep = np.concatenate(([True], np.diff(self.time_s) > 0))
        return CubicHermiteSpline(self.time_s[keep], self.height_m[keep], self.climb_mps[keep])(t)


def trajectory_error_m(problem: BoundProblem, solution: BoundSolution) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(time s, AGL error m) of ``solution`` along its trajectory over the problem's fine ground profile
    (over the samples where it has none)."""
    x = problem.distance_m if problem.fine_distance_m is None else problem.fine_distance_m
    g = problem.ground_m if problem.fine_ground_m is None else problem.fine_ground_m
    t = solution.time_at_distance_s(x)
    return t, solution.height_at_time_m(t) - g - problem.target_agl_m


def solve_bound(problem: BoundProblem, time_budget_s: float | None = None, *, max_error_m: float | None = None,
                warm: BoundSolution | None = None, max_iter: int = 3000) -> BoundSolution:
    """Least mean-square AGL error with flight time <= ``time_budget_s``; with ``max_error_m`` instead
    (and no budget), the shortest flight whose |AGL error| stays within it at the samples. ``warm`` starts
    IPOPT from a previous solution. The solution's ``rms_m`` and ``max_abs_m`` are measured along its
    trajectory against the DEM between the samples (:func:`trajectory_error_m`)."""
    import casadi as ca

    if (time_budget_s is None) == (max_error_m is None):
        raise ConfigurationError("give either a time budget or a maximum error")
    lim = problem.limits
    s = problem.distance_m
    ds = np.diff(s)
    k = s.size
    wanted = problem.ground_m + problem.target_agl_m
    opti = ca.Opti()
    # the height as its deviation from the wanted one keeps the problem well scaled at any altitude
    e, w, a, v = opti.variable(k), opti.variable(k), opti.variable(k), opti.variable(k)
    h = wanted + e
    dt = 2.0 * ds / (v[1:] + v[:-1])
    total = opti.variable()  # the flight time as its own variable keeps the Hessian sparse
    opti.subject_to(total == ca.sum1(dt))
    opti.subject_to(h[1:] == h[:-1] + dt * (w[1:] + w[:-1]) / 2)
    opti.subject_to(w[1:] == w[:-1] + dt * (a[1:] + a[:-1]) / 2)
    # the overspeed gain is convex in w: over an interval its least value is at the climb rate nearest the hover
    # (1 where w changes sign), so the limits hold all along the interval, not only at the samples. The interval's
    # least and greatest climb rates are smoothed over SMOOTH_CLIMB_MPS (min/max with a kink at w_k = w_k+1 stall
    # IPOPT: 3000 iterations, 0.6 m RMS on Calicanto against 0.035 m in 60); that lowers the gain by at most
    # OVERSPEED_GAIN_Z * SMOOTH_CLIMB_MPS / (2 WPNAV_SPEED_DN), 0.013
    mean_w = (w[1:] + w[:-1]) / 2
    half_gap = ca.sqrt((w[1:] - w[:-1]) ** 2 + SMOOTH_CLIMB_MPS ** 2) / 2
    w_lo, w_hi = mean_w - half_gap, mean_w + half_gap
    gain = ca.fmax(1.0, ca.fmax(OVERSPEED_GAIN_Z * w_lo / lim.speed_up_mps,
                                -OVERSPEED_GAIN_Z * w_hi / lim.speed_dn_mps))   # (K-1,)
    jerk = lim.jerk_z_mps3 * gain * dt
    opti.subject_to(opti.bounded(-jerk, a[1:] - a[:-1], jerk))
    opti.subject_to(opti.bounded(-lim.v_down_mps, w, lim.v_up_mps))
    for ends in (a[:-1], a[1:]):
        opti.subject_to(ends <= lim.accel_z_mps2 * gain)
        opti.subject_to(ends >= -ca.fmin(lim.accel_z_mps2 * gain, MAX_DECEL_Z_MPS2))
    dv2 = v[1:] ** 2 - v[:-1] ** 2
    opti.subject_to(opti.bounded(-2.0 * lim.accel_hor_mps2 * ds, dv2, 2.0 * lim.accel_hor_mps2 * ds))
    if problem.lean_mps is None:
        opti.subject_to(opti.bounded(0.0, v, problem.speed_cap_mps))
    else:  # the command and corner caps, and the lean limit as the climb rate raises or lowers it
        opti.subject_to(opti.bounded(0.0, v, problem.command_cap_mps))
        opti.subject_to(v - problem.lean_per_climb * w <= problem.lean_mps)
    opti.subject_to(v[1:] >= 0.05)
    opti.subject_to(v[0] == 0.0)
    opti.subject_to(w[0] == 0.0)
    opti.subject_to(a[0] == 0.0)
    opti.subject_to(e[0] == 0.0)
    # Simpson over each interval, its middle the cubic through (h, w) at both ends at half the interval's time
    mid = (h[1:] + h[:-1]) / 2 + dt * (w[:-1] - w[1:]) / 8 - (problem.mid_ground_m() + problem.target_agl_m)
    mean_sq = ca.sum1(dt * (e[1:] ** 2 + 4 * mid ** 2 + e[:-1] ** 2) / 6) / total
    if time_budget_s is not None:
        opti.subject_to(total <= time_budget_s)
        opti.minimize(mean_sq)
    else:
        opti.subject_to(opti.bounded(-max_error_m, e, max_error_m))
        opti.minimize(total)
    _initial_guess(opti, problem, warm, e, w, a, v, total)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "max_iter": max_iter, "tol": 1e-7,
                                                 "acceptable_tol": 1e-4, "sb": "yes"})
    try:
        sol = opti.solve()
        get = sol.value
    except RuntimeError as exc:
        stats = opti.stats()
        if stats.get("return_status") not in ("Maximum_Iterations_Exceeded", "Solved_To_Acceptable_Level"):
            raise BoundError(f"IPOPT found no optimal flight ({stats.get('return_status', exc)})") from None
        get = opti.debug.value
    ev, wv, av, vv = (np.asarray(get(x), float).reshape(-1) for x in (e, w, a, v))
    dtv = 2.0 * ds / np.maximum(vv[1:] + vv[:-1], 1e-9)
    t = np.concatenate(([0.0], np.cumsum(dtv)))
    solution = BoundSolution(time_budget_s=float(time_budget_s) if time_budget_s is not None else float(t[-1]),
                             flight_time_s=float(t[-1]), rms_m=math.nan, max_abs_m=math.nan, distance_m=s, time_s=t,
                             height_m=wanted + ev, agl_error_m=ev, climb_mps=wv, speed_mps=vv, accel_up_mps2=av)
    t_fine, e_fine = trajectory_error_m(problem, solution)
    rms = math.sqrt(float(np.sum(np.diff(t_fine) * (e_fine[1:] ** 2 + e_fine[:-1] ** 2) / 2) / max(t_fine[-1], 1e-9)))
    return replace(solution, rms_m=rms, max_abs_m=float(np.max(np.abs(e_fine))))


def _initial_guess(opti, problem: BoundProblem, warm: BoundSolution | None, e, w, a, v, total) -> None:
    if warm is not None:
        for var, val in ((e, warm.agl_error_m), (w, warm.climb_mps), (a, warm.accel_up_mps2), (v, warm.speed_mps)):
            opti.set_initial(var, val)
        opti.set_initial(total, warm.flight_time_s)
        return
    from terrafollow.control.preview import accel_passes

    lim = problem.limits
    speed = np.sqrt(accel_passes(problem.speed_cap_mps ** 2, problem.distance_m, lim.accel_hor_mps2,
                                 lim.accel_hor_mps2, 0.0))
    speed[1:] = np.maximum(speed[1:], 0.5)
    wanted = problem.ground_m + problem.target_agl_m
    opti.set_initial(e, np.zeros_like(wanted))
    opti.set_initial(w, np.clip(np.gradient(wanted, problem.distance_m) * speed, -lim.v_down_mps, lim.v_up_mps))
    opti.set_initial(a, np.zeros_like(wanted))
    opti.set_initial(v, speed)
    opti.set_initial(total, problem.min_time_s())


def pareto_front(problem: BoundProblem, points: int = 6, *, zero_error_m: float = 0.25) -> tuple[BoundSolution, ...]:
    """Least-error flights for ``points`` time budgets from the shortest possible flight to the shortest one
    whose |AGL error| can stay within ``zero_error_m`` (the end of the trade-off), shortest first."""
    if points < 2:
        raise ConfigurationError(f"a Pareto front needs >= 2 points, got {points}")
    t_min = problem.min_time_s()
    exact = solve_bound(problem, max_error_m=zero_error_m)
    t_max = max(exact.flight_time_s, t_min * 1.001)
    budgets = t_min + (t_max - t_min) * np.linspace(0.0, 1.0, points)[:-1] ** 1.5
    front: list[BoundSolution] = []
    warm = exact
    for budget in budgets[::-1]:
        warm = solve_bound(problem, float(budget) * (1.0 + 1e-6), warm=warm)
        front.append(warm)
    return tuple(front[::-1]) + (solve_bound(problem, t_max * (1.0 + 1e-6), warm=exact),)


def rms_at_time(front: tuple[BoundSolution, ...], flight_time_s: float) -> float:
    """The front's RMS error at ``flight_time_s`` (linear between its points; beyond them, the end value)."""
    t = np.array([f.flight_time_s for f in front])
    r = np.array([f.rms_m for f in front])
    order = np.argsort(t)
    return float(np.interp(flight_time_s, t[order], r[order]))
