"""Simulation speed, compiled (after) against the NumPy reference vehicle and controller (before), same run.

- Mulhacen (two-tile SRTM mosaic, 6.2 km), one vehicle, full simulation + flight metrics after warm-up
  (goal, issue 14: < 0.2 s wall), also through the simulator's Python loop on the compiled models;
- batches of 1, 100 and 1000 vehicles, 120 s each (goal: >= 1e6 vehicle-s per wall-s at N = 1000),
  and 10 000 vehicles for 20 s with the peak memory;
- a 100-configuration mission sweep (5 kp x 5 kd x 4 look-ahead on two 1 km built-in routes);
- the fly loop's compute per control period for one vehicle: controller + terrain (goal < 0.2 ms).

Each compiled figure is the best and the median of 3 runs; wall and process CPU time are both
printed, with the load average: on a shared machine the wall time carries other jobs' load.
Uses ../shared/data when present, else the built-in Jacksboro scenario.

    .venv/bin/python benchmarks/bench_simulation.py
"""

from __future__ import annotations

import resource
import tracemalloc
from pathlib import Path

import numpy as np
from _compare import machine, python_loop, reference_models, runs

from terrafollow.analysis.metrics import flight_metrics
from terrafollow.control import ControllerParams, Observation, Route, TerrainFollowingController
from terrafollow.geodesy import LocalFrame
from terrafollow.mission import load_mission
from terrafollow.scenario import builtin_mission
from terrafollow.sim.simulator import simulate, simulate_batch
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.tuning.autotune import mission_sweep
from terrafollow.tuning.missions import BUILTIN_DEM, MissionSetup, random_routes
from terrafollow.tuning.sweep import Grid

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def scenario():
    dems = [SHARED / "dem" / "N37W004.hgt", SHARED / "dem" / "N36W004.hgt"]
    kml = SHARED / "missions" / "mulhacen_mountain.kml"
    if all(p.exists() for p in (*dems, kml)):
        return "Mulhacen (N37W004 + N36W004)", Terrain.open(dems), load_mission(kml)
    return "built-in Jacksboro", builtin_terrain(), builtin_mission()


def main() -> None:
    print(machine())
    name, terrain, mission = scenario()
    params = ControllerParams(target_agl_m=40.0, look_ahead_m=4.0)

    def one():
        flight = simulate(terrain, mission, params)
        return flight, flight_metrics(flight.log, 40.0)

    with terrain:
        one()  # warm the DEM cache, imports and the compiled kernel
        wall, median, cpu, (flight, _) = runs(one)
        with python_loop():
            wall1, _, _, _ = runs(one, 1)
        with reference_models():
            wall0, _, cpu0, _ = runs(one, 1)
        sim_s = float(flight.log.t_s[-1])
        print(f"{name}: {mission.length_m:.0f} m, {sim_s:.0f} s simulated + metrics: {wall:.3f} s wall best, "
              f"{median:.3f} s median ({cpu:.3f} s CPU, {sim_s / wall:.0f}x real time); Python loop on the compiled "
              f"models {wall1:.3f} s ({wall1 / wall:.1f}x); NumPy {wall0:.3f} s ({cpu0:.3f} s CPU): {wall0 / wall:.1f}x; "
              f"goal < 0.2 s: {'PASS' if wall < 0.2 else 'FAIL'}")

        for n in (1, 100, 1000):
            look = np.linspace(0.0, 20.0, n)
            run = lambda: simulate_batch(terrain, mission, ControllerParams(target_agl_m=40.0, look_ahead_m=look),  # noqa: E731
                                         n=n, max_time_s=120.0, record=False)
            wall, median, cpu, result = runs(run)
            with reference_models():
                wall0, _, _, _ = runs(run, 1)
            s = result.summary
            vs = float(np.sum(np.where(s.completed, s.flight_time_s, 120.0)))
            print(f"N={n:5d}: {vs:9.0f} vehicle-s in {wall:6.2f} s wall best, {median:6.2f} s median ({cpu:6.2f} s CPU) "
                  f"= {vs / wall:9.0f} vehicle-s/s vs NumPy {vs / wall0:9.0f}: {wall0 / wall:4.1f}x"
                  + (f"; goal >= 1e6: {'PASS' if vs / wall >= 1e6 else 'FAIL'}" if n == 1000 else ""))

        n = 10_000
        look = np.linspace(0.0, 20.0, n)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        tracemalloc.start()
        wall, _, cpu, _ = runs(lambda: simulate_batch(terrain, mission, ControllerParams(target_agl_m=40.0, look_ahead_m=look),
                                                      n=n, max_time_s=20.0, record=False), 1)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(f"N={n}: {n * 20.0:9.0f} vehicle-s in {wall:6.2f} s wall ({cpu:6.2f} s CPU) = {n * 20.0 / wall:9.0f} "
              f"vehicle-s/s; peak traced memory {peak / 2**20:.0f} MiB ({peak / n / 1024:.1f} KiB per vehicle), "
              f"process peak RSS {rss0 / 1024:.0f} -> {rss1 / 1024:.0f} MiB")

        frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
        log = flight.log
        ctrl = TerrainFollowingController(params, Route.from_mission(mission, frame), terrain.local_ground(frame))
        obs = [Observation(np.array([e]), np.array([n]), np.array([a]))
               for e, n, a in zip(log.east_m, log.north_m, log.alt_m)]

        def fly_loop():
            ctrl.reset()
            for o in obs:
                ctrl.step(o)
        wall, median, cpu, _ = runs(fly_loop)
        per = wall / len(obs)
        print(f"fly loop compute, controller + terrain, one vehicle: {per * 1e3:.3f} ms per period wall best, "
              f"{median / len(obs) * 1e3:.3f} ms median ({cpu / len(obs) * 1e3:.3f} ms CPU) over the {len(obs)} periods "
              f"of the flight; goal < 0.2 ms: {'PASS' if per < 2e-4 else 'FAIL'}")

        # the terrain queries of the compiled loop (Terrain.compiled_ground) against the reference
        # (PROJ + NumPy bilinear), at the flight's positions: batches of 1000 and one point at a time
        compiled_ground, reference_ground = terrain.compiled_ground(frame), terrain.local_ground(frame)
        east, north = np.asarray(log.east_m), np.asarray(log.north_m)
        batch = (np.resize(east, 1000), np.resize(north, 1000))
        singles = [(east[k:k + 1], north[k:k + 1]) for k in range(0, east.size, max(1, east.size // 1000))]
        figures = []
        for ground in (compiled_ground, reference_ground):
            b, _, _, _ = runs(lambda: [ground(*batch) for _ in range(20)])  # noqa: B023
            one, _, _, _ = runs(lambda: [ground(*p) for p in singles])  # noqa: B023
            figures.append((b / 20 / 1000 * 1e6, one / len(singles) * 1e6))
        (cb, c1), (rb, r1) = figures
        print(f"terrain query at the flight's points: {cb:.3f} us per point in batches of 1000 vs reference {rb:.3f} "
              f"({rb / cb:.1f}x); one point {c1:.1f} us vs {r1:.1f} us ({r1 / c1:.1f}x)")

    cases = tuple(random_routes((BUILTIN_DEM,), 2, seed=1, leg_m=500.0))
    setup = MissionSetup(cases=cases, replicates=1)
    grid = Grid.of(kp=[0.5, 1.0, 1.5, 2.0, 2.5], kd=[0.1, 0.5, 1.0, 1.5, 1.9], look_ahead_m=[0.0, 4.0, 8.0, 16.0])
    sweep = lambda: mission_sweep(grid, setup, workers=1, progress=False)  # noqa: E731
    best = lambda r: {k: v for k, v in min(r.rows, key=lambda row: row["score"]).items() if k in grid.names}  # noqa: E731
    wall, median, cpu, result = runs(sweep)
    with reference_models():
        wall0, _, _, result0 = runs(sweep, 1)
    print(f"mission sweep, {len(grid)} configurations x {len(cases)} built-in 1 km routes, 1 process: {wall:.2f} s wall "
          f"best, {median:.2f} s median ({cpu:.2f} s CPU) vs NumPy {wall0:.2f} s: {wall0 / wall:.1f}x; same best: "
          f"{best(result) == best(result0)}")
    print(machine())


if __name__ == "__main__":
    main()
