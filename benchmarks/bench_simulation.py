"""Simulation speed: one Mulhacen mission (6.2 km), and throughput for batches of 1, 100 and 1000 vehicles.

Prints wall times and simulated vehicle-seconds per wall-second. Goals (issue): a single mission
well under a second, >= 1e5 vehicle-seconds per second for large batches. The paper's ArduSim
runs about 100 vehicles in near real time (~1e2 vehicle-s/s). Uses ../shared/data when present,
else the built-in Jacksboro scenario.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from terrafollow.control import ControllerParams
from terrafollow.mission import load_mission
from terrafollow.scenario import builtin_mission
from terrafollow.sim.simulator import simulate, simulate_batch
from terrafollow.terrain import Terrain, builtin_terrain

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def scenario():
    dem, kml = SHARED / "dem" / "N37W004.hgt", SHARED / "missions" / "mulhacen_mountain.kml"
    if dem.exists() and kml.exists():
        return "Mulhacen (N37W004.hgt)", Terrain.open(dem), load_mission(kml)
    return "built-in Jacksboro", builtin_terrain(), builtin_mission()


def main() -> None:
    name, terrain, mission = scenario()
    params = ControllerParams(target_agl_m=40.0, look_ahead_m=4.0)
    with terrain:
        simulate(terrain, mission, params)  # warm the DEM cache and imports
        t0 = time.perf_counter()
        flight = simulate(terrain, mission, params)
        wall = time.perf_counter() - t0
        sim_s = float(flight.log.t_s[-1])
        print(f"{name}: {mission.length_m:.0f} m mission, {sim_s:.0f} s simulated in {wall:.3f} s wall "
              f"({sim_s / wall:.0f}x real time) -> goal < 1 s: {'PASS' if wall < 1.0 else 'FAIL'}")
        base = None
        for n in (1, 100, 1000):
            look = np.linspace(0.0, 20.0, n)
            t0 = time.perf_counter()
            result = simulate_batch(terrain, mission, ControllerParams(target_agl_m=40.0, look_ahead_m=look),
                                    n=n, max_time_s=120.0, record=False)
            wall = time.perf_counter() - t0
            vs = n * 120.0 if not result.summary.completed.any() else float(np.nansum(
                np.where(result.summary.completed, result.summary.flight_time_s, 120.0)))
            rate = vs / wall
            base = base or rate
            print(f"N={n:5d}: {vs:9.0f} vehicle-s in {wall:6.2f} s wall = {rate:10.0f} vehicle-s/s "
                  f"({rate / base:6.1f}x N=1)")
        print(f"large-batch goal >= 1e5 vehicle-s/s: {'PASS' if rate >= 1e5 else 'FAIL'}")


if __name__ == "__main__":
    main()
