"""Closed-loop fidelity: re-fly a real flight's mission in simulation with the flight's settings.

The real flight's figures come from its terrafollow log (rows with ``state == follow``: the mission
leg); the simulation starts from the logged state at the start of that leg and uses the command
latency the flight's logs measured (see :meth:`FlightRecord.latency_at`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from terrafollow.analysis.metrics import FlightMetrics, flight_metrics
from terrafollow.control import ControllerParams
from terrafollow.errors import TerrafollowError
from terrafollow.replay.records import FlightRecord, RecordError
from terrafollow.sim.log import FlightLog
from terrafollow.sim.simulator import simulate_batch
from terrafollow.vehicle import VehicleParams

FIGURES = (("AGL error mean", "agl_error_mean_m", "m"), ("AGL error std", "agl_error_std_m", "m"),
           ("AGL |error| p99", "agl_error_abs_p99_m", "m"), ("AGL |error| max", "agl_error_abs_max_m", "m"),
           ("minimum AGL", "min_agl_m", "m"), ("time in horizontal stop", "horizontal_stop_time_s", "s"),
           ("flight time", "flight_time_s", "s"), ("vertical distance", "vertical_distance_m", "m"))


def read_flight_log(path: str | Path) -> FlightLog:
    """The mission leg (``state == follow`` rows, all rows where the log has no state) of a terrafollow log."""
    path = Path(path)
    try:
        log = FlightLog.read_csv(path)
    except TerrafollowError as exc:
        raise RecordError(str(exc)) from None
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        col = header.index("state") if "state" in header else None
        leg = np.array([col is None or (row[col] if col < len(row) else "") == "follow" for row in reader], bool)
    if leg.sum() < 2:
        raise RecordError(f"{path}: fewer than two mission-leg rows (state 'follow')")
    return FlightLog(**{f.name: getattr(log, f.name)[leg] for f in fields(FlightLog)})


def mean_ground_speed_mps(log: FlightLog) -> float:
    return float(np.mean(np.hypot(log.v_east_mps, log.v_north_mps)))


@dataclass(frozen=True)
class ClosedLoop:
    """The recorded flight and its simulation, with their metrics and mean ground speeds (m/s)."""

    recorded: FlightLog
    simulated: FlightLog
    recorded_metrics: FlightMetrics
    simulated_metrics: FlightMetrics
    recorded_speed_mps: float
    simulated_speed_mps: float
    latency_mean_s: float

    def table(self) -> str:
        """Both flights' figures side by side, with the simulation's relative difference."""
        lines = [f"{'':26s} {'recorded':>10s} {'simulated':>10s} {'difference':>10s}"]
        rows = [(label, getattr(self.recorded_metrics, attr), getattr(self.simulated_metrics, attr), unit)
                for label, attr, unit in FIGURES]
        rows.append(("mean ground speed", self.recorded_speed_mps, self.simulated_speed_mps, "m/s"))
        for label, a, b, unit in rows:
            diff = f"{100 * (b - a) / abs(a):+.1f} %" if abs(a) > 1e-9 else "-"
            lines.append(f"{label:26s} {a:10.2f} {b:10.2f} {diff:>10s}  {unit}")
        lines.append(f"(simulated with the recorded command latency, mean {1e3 * self.latency_mean_s:.0f} ms)")
        return "\n".join(lines)


def closed_loop(terrain, mission, params: ControllerParams, vehicle: VehicleParams, flown: FlightLog,
                record: FlightRecord | None = None) -> ClosedLoop:
    """Simulate ``mission`` from the state ``flown`` starts its mission leg in, with the record's latency."""
    latency = record.latency_at(vehicle.command_latency_s) if record is not None else (lambda t: vehicle.command_latency_s)
    target = float(np.max(np.asarray(params.target_agl_m, float)))
    result = simulate_batch(terrain, mission, params, vehicle, latency_s=latency, start_agl_m=float(flown.agl_m[0]),
                            start_velocity_mps=(float(flown.v_east_mps[0]), float(flown.v_north_mps[0]),
                                                float(flown.v_up_mps[0])))
    sim = result.log(0)
    lat = np.array([latency(t) for t in sim.t_s])
    return ClosedLoop(recorded=flown, simulated=sim, recorded_metrics=flight_metrics(flown, target),
                      simulated_metrics=flight_metrics(sim, target), recorded_speed_mps=mean_ground_speed_mps(flown),
                      simulated_speed_mps=mean_ground_speed_mps(sim), latency_mean_s=float(lat.mean()))
