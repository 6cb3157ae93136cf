"""Controllers side by side on one mission: simulated flights and the optimal-control bound.

``compare_controllers`` flies each named controller (any :class:`~terrafollow.control.ControllerSpec`)
over the same mission with the same vehicle and sensor seed, and solves the bound
(:mod:`terrafollow.analysis.bound`) at the flight time of a chosen one, so its RMS error is
compared at the same flight time. Figures: height above ground and ground speed over distance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from terrafollow.analysis.bound import (FINE_STEP_M, BoundError, BoundProblem, BoundSolution, solve_bound,
                                        trajectory_error_m)
from terrafollow.analysis.metrics import along_track_m, flight_metrics
from terrafollow.control import ControllerSpec, Route
from terrafollow.sim.simulator import simulate

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from terrafollow.mission import Mission
    from terrafollow.terrain import Terrain
    from terrafollow.vehicle import VehicleParams

BOUND = "bound"
ROW_FIELDS = ("agl_error_mean_m", "agl_error_std_m", "agl_error_rms_m", "agl_error_abs_p99_m", "agl_error_abs_max_m",
              "min_agl_m", "time_below_half_agl_s", "flight_time_s", "energy_wh", "vertical_distance_m")
_FORMAT = {"agl_error_mean_m": ".3f", "agl_error_std_m": ".3f", "agl_error_rms_m": ".3f", "agl_error_abs_p99_m": ".2f",
           "agl_error_abs_max_m": ".2f", "min_agl_m": ".2f", "energy_wh": ".0f", "vertical_distance_m": ".0f"}
"""Table precision of each field (the rest to 0.1): AGL errors to the millimetre, the bound's are millimetres."""


@dataclass(frozen=True)
class Flight:
    """One controller's (or the bound's) flight, as figures and as curves over distance flown.

    Curves (T,) are sampled every control period: ``distance_m`` flown, ``agl_m`` height above the DEM
    ground, ``speed_mps`` horizontal speed. ``figures`` maps each of :data:`ROW_FIELDS` to its value
    (energy NaN for the bound, which has no power model); ``completed`` False when the mission was not.
    """

    label: str
    figures: dict[str, float]
    distance_m: NDArray[np.float64]
    agl_m: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    completed: bool


def _figures(agl_m: NDArray[np.float64], target_agl_m: float, period_s: float, flight_time_s: float,
             vertical_m: float, energy_wh: float) -> dict[str, float]:
    e = agl_m - target_agl_m
    return {"agl_error_mean_m": float(np.mean(e)), "agl_error_std_m": float(np.std(e)),
            "agl_error_rms_m": float(np.sqrt(np.mean(e * e))),
            "agl_error_abs_p99_m": float(np.percentile(np.abs(e), 99.0)),
            "agl_error_abs_max_m": float(np.max(np.abs(e))), "min_agl_m": float(np.min(agl_m)),
            "time_below_half_agl_s": float(np.sum(agl_m[:-1] < 0.5 * target_agl_m) * period_s),
            "flight_time_s": float(flight_time_s), "energy_wh": float(energy_wh), "vertical_distance_m": float(vertical_m)}


def simulated_flight(label: str, terrain: Terrain, mission: Mission, params: ControllerSpec,
                     vehicle: VehicleParams | None, seed: int = 0) -> Flight:
    """``params`` flown over ``mission`` by the simulator, as a :class:`Flight`."""
    result = simulate(terrain, mission, params, vehicle, seed=seed)
    log = result.log
    agl = float(np.max(np.asarray(params.target_agl_m, float)))
    m = flight_metrics(log, agl)
    figs = _figures(log.agl_m, agl, params.period_s, m.flight_time_s, m.vertical_distance_m, m.energy_wh)
    return Flight(label, figs, along_track_m(log.east_m, log.north_m), log.agl_m,
                  np.hypot(log.v_east_mps, log.v_north_mps), result.completed)


def bound_flight(solution: BoundSolution, problem: BoundProblem, period_s: float = 0.2) -> Flight:
    """The bound's optimal flight resampled every ``period_s`` in time, as a :class:`Flight`."""
    t = np.arange(0.0, solution.flight_time_s + 1e-9, period_s)
    fine_t, fine_e = trajectory_error_m(problem, solution)  # along the trajectory, against the DEM between samples
    fine_s = problem.distance_m if problem.fine_distance_m is None else problem.fine_distance_m
    s = np.interp(t, fine_t, fine_s)
    agl = np.interp(t, fine_t, fine_e) + problem.target_agl_m
    h = solution.height_at_time_m(t)
    speed = np.interp(t, solution.time_s, solution.speed_mps)
    figs = _figures(agl, problem.target_agl_m, period_s, solution.flight_time_s,
                    float(np.sum(np.abs(np.diff(h)))), math.nan)
    figs["agl_error_rms_m"] = solution.rms_m
    return Flight(BOUND, figs, s, agl, speed, True)


@dataclass(frozen=True)
class Comparison:
    """Every flight on one mission; ``bound_at`` names the flight whose time the bound was given."""

    mission: str
    target_agl_m: float
    flights: tuple[Flight, ...]
    bound_at: str

    def flight(self, label: str) -> Flight:
        return next(f for f in self.flights if f.label == label)


def compare_controllers(terrain: Terrain, mission: Mission, controllers: Mapping[str, ControllerSpec],
                        vehicle: VehicleParams | None = None, *, bound_at: str | None = None, seed: int = 0,
                        bound_step_m: float = FINE_STEP_M, name: str | None = None) -> Comparison:
    """Fly every controller of ``controllers`` (label -> parameters) and solve the bound at the flight time
    of ``bound_at`` (default: the last controller); all with the same vehicle and sensor seed."""
    from terrafollow.geodesy import LocalFrame

    flights = [simulated_flight(label, terrain, mission, spec, vehicle, seed) for label, spec in controllers.items()]
    at = bound_at or list(controllers)[-1]
    ref = next(f for f in flights if f.label == at)
    spec = controllers[at]
    agl = float(np.max(np.asarray(spec.target_agl_m, float)))
    frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
    problem = BoundProblem.from_route(Route.from_mission(mission, frame), terrain.local_ground(frame), agl,
                                      vehicle=vehicle, step_m=bound_step_m)
    try:  # a climb raises the lean-limited speed: the bound may fly faster than level flight at the caps
        solution = solve_bound(problem, ref.figures["flight_time_s"])
    except BoundError:  # faster than any flight can be: the shortest level flight at the caps
        solution = solve_bound(problem, max(ref.figures["flight_time_s"], problem.min_time_s() * 1.0001))
    flights.append(bound_flight(solution, problem, spec.period_s))
    return Comparison(name or mission.path, agl, tuple(flights), at)


def comparison_markdown(comparisons: tuple[Comparison, ...]) -> str:
    """One table: a row per (mission, controller) with :data:`ROW_FIELDS`."""
    head = ("| mission | controller | AGL err mean (m) | std (m) | RMS (m) | p99 abs (m) | max abs (m) | min AGL (m) "
            "| below half AGL (s) | flight time (s) | energy (Wh) | vertical distance (m) |")
    lines = [head, "|---|---|" + "---:|" * len(ROW_FIELDS)]
    for c in comparisons:
        for f in c.flights:
            label = f.label + ("" if f.completed else " (NOT completed)")
            if f.label == BOUND:
                label = f"bound at {c.bound_at}'s time"
            cells = ["—" if math.isnan(f.figures[k]) else f"{f.figures[k]:{_FORMAT.get(k, '.1f')}}" for k in ROW_FIELDS]
            lines.append(f"| {c.mission} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def comparison_figure(c: Comparison) -> Figure:
    """Height above ground and horizontal speed over distance flown, every flight of ``c``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 6.0), dpi=130, layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax_v = fig.subplots(2, 1, sharex=True)
    for f in c.flights:
        style = {"ls": "--", "color": "k", "lw": 1.0} if f.label == BOUND else {"lw": 1.1}
        ax.plot(f.distance_m, f.agl_m, label=f.label, **style)
        ax_v.plot(f.distance_m, f.speed_mps, label=f.label, **style)
    ax.axhline(c.target_agl_m, color="#2a9d4b", lw=0.8, ls=":")
    ax.set_ylabel("height above DEM ground (m)")
    ax.set_title(f"{c.mission}: wanted {c.target_agl_m:g} m AGL")
    ax.legend(loc="best", fontsize=8)
    ax_v.set_ylabel("horizontal speed (m/s)")
    ax_v.set_xlabel("distance flown (m)")
    return fig


def front_figure(front: tuple[BoundSolution, ...], title: str, points: Mapping[str, tuple[float, float]] | None = None
                 ) -> Figure:
    """The Pareto front: RMS and max |AGL error| of the bound against flight time; ``points`` adds
    (flight time, RMS) of controllers."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.5), dpi=130, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    t = [f.flight_time_s for f in front]
    ax.plot(t, [f.rms_m for f in front], "o-", label="bound: RMS AGL error")
    ax.plot(t, [f.max_abs_m for f in front], "s--", label="bound: max |AGL error|")
    for label, (time_s, rms) in (points or {}).items():
        ax.plot([time_s], [rms], "x", ms=9, label=f"{label}: RMS")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("AGL error (m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return fig
