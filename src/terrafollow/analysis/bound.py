"""The physical limit of terrain following on a route: offline optimal control with full terrain knowledge.

What is the smallest AGL error any controller could achieve on this route, with this vehicle, in a
given flight time? The least-error flight of :mod:`terrafollow.control.optimal_flight` (direct
transcription over distance, IPOPT through CasADi) under the vehicle's own limits and nothing else: no
floor, no feedback margin, the lean limit as its tangent in the climb rate (never less speed than the
vehicle has). The formulation is stated in ``docs/bound.md``. Sweeping the time budget from the shortest
flight the speed caps allow to the shortest flight with (almost) no error traces the Pareto front of
error against flight time.

A solution's error is measured as a flight's is: its continuous trajectory (the cubic in time through its
heights and climb rates, constant horizontal acceleration within each interval) against the DEM under the
route every metre, not at the samples only (between them the bilinear DEM bends where the optimiser does
not look).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import NDArray

from terrafollow.control.optimal_flight import FlightLimits, OptimalFlight, OptimalFlightError, optimal_flight
from terrafollow.control.route_profile import RouteProfile
from terrafollow.control.speed_profile import accel_passes
from terrafollow.control.terrain_following import ControllerParams, GroundFunction, Route, _corner_speed2
from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.vehicle import VehicleParams, max_level_speed_mps
from terrafollow.vehicle.aero import climbing_top_speed_mps


FINE_STEP_M = 1.0
"""Spacing of the ground profile a solution's error is measured on, m."""


class BoundError(TerrafollowError):
    """The optimiser found no solution (infeasible limits, or IPOPT failed)."""


@dataclass(frozen=True)
class BoundProblem:
    """One route's optimal-control problem: arrays (K,) over distance samples ``step_m`` apart; ``fine_distance_m``
    and ``fine_ground_m`` (F,) the DEM under the route every metre, on which a solution's error is measured
    (None: at the samples only)."""

    distance_m: NDArray[np.float64]
    ground_m: NDArray[np.float64]
    speed_cap_mps: NDArray[np.float64]
    target_agl_m: float
    limits: FlightLimits
    fine_distance_m: NDArray[np.float64] | None = None
    fine_ground_m: NDArray[np.float64] | None = None
    command_cap_mps: NDArray[np.float64] | None = None
    lean_mps: NDArray[np.float64] | None = None
    lean_per_climb: NDArray[np.float64] | None = None

    @classmethod
    def from_route(cls, route: Route, ground: GroundFunction, target_agl_m: float, *,
                   vehicle: VehicleParams | None = None, limits: FlightLimits | None = None, step_m: float = FINE_STEP_M,
                   corners: ControllerParams | None = None) -> BoundProblem:
        """Sample ``route`` over ``ground``; speed caps from the vehicle's lean limit at ground + AGL and the
        corner rule of ``corners`` (default: the controllers' default corner rule, final waypoint free)."""
        vehicle = vehicle or VehicleParams()
        limits = limits or FlightLimits.from_vehicle(vehicle)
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
class BoundSolution(OptimalFlight):
    """An optimal flight (arrays (K,) over the problem's distance samples) and figures of its AGL error.

    ``agl_error_m`` is the error at the samples; ``rms_m`` and ``max_abs_m`` are measured along the
    continuous trajectory against the DEM between them (:func:`trajectory_error_m`)."""

    time_budget_s: float
    flight_time_s: float
    rms_m: float
    max_abs_m: float
    agl_error_m: NDArray[np.float64]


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
    wanted = problem.ground_m + problem.target_agl_m
    try:
        flight = optimal_flight(problem.distance_m, problem.ground_m, problem.mid_ground_m(), problem.target_agl_m,
                                problem.limits,
                                problem.speed_cap_mps if problem.lean_mps is None else problem.command_cap_mps,
                                lean_mps=problem.lean_mps, lean_per_climb=problem.lean_per_climb,
                                time_budget_s=time_budget_s, max_error_m=max_error_m, warm=warm,
                                guess_cap_mps=problem.speed_cap_mps, max_iter=max_iter)
    except OptimalFlightError as exc:
        raise BoundError(str(exc)) from None
    budget = float(time_budget_s) if time_budget_s is not None else float(flight.time_s[-1])
    solution = BoundSolution(**{f.name: getattr(flight, f.name) for f in fields(OptimalFlight)}, time_budget_s=budget,
                             flight_time_s=float(flight.time_s[-1]), rms_m=math.nan, max_abs_m=math.nan,
                             agl_error_m=flight.height_m - wanted)
    t_fine, e_fine = trajectory_error_m(problem, solution)
    rms = math.sqrt(float(np.sum(np.diff(t_fine) * (e_fine[1:] ** 2 + e_fine[:-1] ** 2) / 2) / max(t_fine[-1], 1e-9)))
    return replace(solution, rms_m=rms, max_abs_m=float(np.max(np.abs(e_fine))))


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
