"""Real-time terrain following versus pre-planned AUTO missions, on the same terrain and route.

``modes_experiment(terrain, mission, agl_m, speed_mps, controllers=..., tolerances_m=...)`` flies

* each real-time controller in ``controllers`` (a :class:`RealTimeController`: a name and a function
  that flies the mission in simulation; :data:`PAPER` is the paper's controller in GUIDED), and
* the mission planned by ``terrafollow plan`` at each tolerance, flown in AUTO by ``simulate --auto``,

all at the same wanted AGL and horizontal speed on the same vehicle model, and reports per mode: AGL
RMS and worst error, minimum AGL, flight time, energy, and (planned) the number of waypoints. A
tolerance the planner refuses (below the DEM's uncertainty, more items than the storage) is a row
saying why. Adding a controller is adding one :class:`RealTimeController` to the list.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import TYPE_CHECKING

import numpy as np

from terrafollow.analysis.metrics import flight_metrics
from terrafollow.control import ControllerParams
from terrafollow.planning import PlanError, PlanParams, plan_mission, write_planned
from terrafollow.vehicle import VehicleParams
from terrafollow.vehicle.wpnav import WPNavParams

# CONTROLLERS is read to build `terrafollow experiment --help`: the mission readers (pymavlink) and
# the simulators are imported where an experiment runs.
if TYPE_CHECKING:
    from terrafollow.mission import Mission
    from terrafollow.sim.simulator import SimulationResult
    from terrafollow.terrain import Terrain

J_PER_WH = 3600.0

FlyFunction = Callable[["Terrain", "Mission", float, float, VehicleParams, int], "SimulationResult"]
"""``fly(terrain, mission, agl_m, speed_mps, vehicle, seed) -> SimulationResult``."""


@dataclass(frozen=True)
class RealTimeController:
    """A real-time terrain-following controller the experiment compares: its name and how it flies."""

    name: str
    fly: FlyFunction


def _paper(terrain, mission, agl_m, speed_mps, vehicle, seed) -> SimulationResult:
    from terrafollow.sim.simulator import simulate

    params = ControllerParams(target_agl_m=agl_m, max_v_hor_mps=speed_mps)
    return simulate(terrain, mission, params, vehicle, seed=seed)


def _preview(terrain, mission, agl_m, speed_mps, vehicle, seed) -> SimulationResult:
    from terrafollow.control.preview import PreviewParams
    from terrafollow.sim.simulator import simulate

    params = PreviewParams(target_agl_m=agl_m, max_v_hor_mps=speed_mps)
    return simulate(terrain, mission, params, vehicle, seed=seed)


PAPER = RealTimeController("paper (GUIDED, real time)", _paper)
PREVIEW = RealTimeController("preview (GUIDED, real time)", _preview)
CONTROLLERS: dict[str, RealTimeController] = {"paper": PAPER, "preview": PREVIEW}
"""The real-time controllers ``experiment modes --controllers`` can name."""


@dataclass(frozen=True)
class ModeRow:
    """One mode on one mission; figures NaN where the mode was refused (``note`` says why)."""

    mission: str
    mode: str
    tolerance_m: float | None
    waypoints: int | None
    agl_error_rms_m: float
    agl_error_max_abs_m: float
    min_agl_m: float
    flight_time_s: float
    energy_wh: float
    completed: bool
    note: str = ""


def _row(mission: Mission, mode: str, result: SimulationResult, agl_m: float, tolerance_m: float | None,
         waypoints: int | None) -> ModeRow:
    m = flight_metrics(result.log, agl_m)
    rms = float(np.sqrt(np.mean((result.log.agl_m - agl_m) ** 2)))
    return ModeRow(mission.name or mission.path, mode, tolerance_m, waypoints, rms, m.agl_error_abs_max_m,
                   m.min_agl_m, m.flight_time_s, m.energy_j / J_PER_WH, result.completed)


def modes_experiment(terrain: Terrain, mission: Mission, agl_m: float, speed_mps: float,
                     vehicle: VehicleParams | None = None, *, controllers: Sequence[RealTimeController] = (PAPER,),
                     tolerances_m: Sequence[float] = (2.0, 5.0, 10.0), plan_params: PlanParams | None = None,
                     workdir: str | Path | None = None, seed: int = 0) -> list[ModeRow]:
    """Rows for every controller, then every tolerance (see the module docstring).

    ``plan_params``: the planner's other settings (frame, clearance, storage...); the tolerance, AGL and
    speed are the experiment's. ``workdir``: where the planned missions are written (``plan-<tol>m.plan``,
    read back before flying, as ``simulate --auto`` would); None keeps them in memory only.
    """
    from terrafollow.mission import load_mission
    from terrafollow.sim.auto import simulate_auto

    vehicle = vehicle or VehicleParams()
    rows = [_row(mission, c.name, c.fly(terrain, mission, agl_m, speed_mps, vehicle, seed), agl_m, None, None)
            for c in controllers]
    base = plan_params or PlanParams()
    nav = WPNavParams.from_vehicle(vehicle, speed_mps=speed_mps)
    for tol in tolerances_m:
        mode = f"pre-planned +-{tol:g} m (AUTO)"
        try:
            planned = plan_mission(terrain, mission, replace(base, agl_m=agl_m, tolerance_m=tol, speed_mps=speed_mps),
                                   vehicle)
        except PlanError as exc:
            nan = float("nan")
            rows.append(ModeRow(mission.name or mission.path, mode, tol, None, nan, nan, nan, nan, nan, False,
                                f"refused: {exc}"))
            continue
        with TemporaryDirectory() as tmp:
            folder = Path(workdir) if workdir is not None else Path(tmp)
            flown = load_mission(write_planned(planned, folder / f"plan-{tol:g}m.plan"))
        result = simulate_auto(terrain, flown, agl_m, vehicle, nav=nav, seed=seed,
                               terrain_spacing_m=base.terrain_spacing_m)
        rows.append(_row(mission, mode, result, agl_m, tol, planned.n_waypoints))
    return rows


def modes_markdown(rows: Sequence[ModeRow]) -> str:
    """A Markdown table of the rows (one mission)."""
    head = ("| mode | waypoints | AGL RMS error (m) | worst AGL error (m) | min AGL (m) | flight time (s) | "
            "energy (Wh) | completed |\n|---|---:|---:|---:|---:|---:|---:|---|")
    lines = [head]
    for r in rows:
        if r.note:
            lines.append(f"| {r.mode} | - | {r.note} | | | | | no |")
            continue
        wp = "-" if r.waypoints is None else str(r.waypoints)
        lines.append(f"| {r.mode} | {wp} | {r.agl_error_rms_m:.2f} | {r.agl_error_max_abs_m:.2f} | {r.min_agl_m:.1f} | "
                     f"{r.flight_time_s:.0f} | {r.energy_wh:.1f} | {'yes' if r.completed else 'no'} |")
    return "\n".join(lines)
