"""Cost of one control period of the preview controller against the paper's, same process, same route.

Goal (issue 9): well under 1 ms per period for one vehicle on this machine (a Raspberry Pi has about
a tenth of its speed, so 1 ms here is ~10 ms there, 5 % of the 200 ms period). The periods replay
a real flight's observations (a paper-controller simulation of the route), so the controllers see
the positions and altitudes of a flight. Also: the one-off cost of building the preview's plan
(reading the route profile from the DEM), and a batch of 100 vehicles. Uses ../shared/data
(Mulhacen) when present, else the built-in Jacksboro scenario.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from terrafollow.control import ControllerParams, Observation, Route
from terrafollow.control.preview import PreviewParams
from terrafollow.geodesy import LocalFrame
from terrafollow.mission import load_mission
from terrafollow.scenario import builtin_mission
from terrafollow.sim.simulator import simulate
from terrafollow.terrain import Terrain, builtin_terrain

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def scenario():
    dems = [SHARED / "dem" / "N37W004.hgt", SHARED / "dem" / "N36W004.hgt"]
    kml = SHARED / "missions" / "mulhacen_mountain.kml"
    if all(d.exists() for d in dems) and kml.exists():
        return "Mulhacen", Terrain.open(dems), load_mission(kml)
    return "built-in Jacksboro", builtin_terrain(), builtin_mission()


def per_period_s(params, route, ground, obs: list[Observation], n: int, cell_m: float) -> tuple[float, float]:
    """(build time, mean step time) in seconds over the observations."""
    t0 = time.perf_counter()
    ctrl = params.build(route, ground, n, cell_m=cell_m)
    built = time.perf_counter() - t0
    t0 = time.perf_counter()
    for o in obs:
        ctrl.step(o)
    return built, (time.perf_counter() - t0) / len(obs)


def main() -> None:
    name, terrain, mission = scenario()
    with terrain:
        frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
        route = Route.from_mission(mission, frame)
        ground = terrain.local_ground(frame)
        log = simulate(terrain, mission, ControllerParams(target_agl_m=40.0)).log
        rows = range(0, len(log), max(1, len(log) // 2000))
        single = [Observation(log.east_m[i:i + 1], log.north_m[i:i + 1], log.alt_m[i:i + 1]) for i in rows]
        batch = [Observation(np.repeat(o.east_m, 100), np.repeat(o.north_m, 100), np.repeat(o.alt_m, 100))
                 for o in single[:300]]
        cell = terrain.cell_size_m
        print(f"{name}: {mission.length_m:.0f} m route, {len(single)} periods replayed")
        _, paper = per_period_s(ControllerParams(target_agl_m=40.0), route, ground, single, 1, cell)
        built, preview = per_period_s(PreviewParams(target_agl_m=40.0), route, ground, single, 1, cell)
        print(f"N=1   paper   {paper * 1e6:8.0f} us/period (includes its DEM query at the look-ahead point)")
        print(f"N=1   preview {preview * 1e6:8.0f} us/period ({preview / paper:.2f}x the paper's); plan built once in "
              f"{built * 1e3:.0f} ms -> goal < 1 ms: {'PASS' if preview < 1e-3 else 'FAIL'}")
        _, paper_b = per_period_s(ControllerParams(target_agl_m=40.0), route, ground, batch, 100, cell)
        kp = np.linspace(0.3, 1.5, 100)
        _, preview_b = per_period_s(PreviewParams(target_agl_m=40.0, kp=kp), route, ground, batch, 100, cell)
        print(f"N=100 paper   {paper_b * 1e6:8.0f} us/period; preview {preview_b * 1e6:8.0f} us/period "
              f"({preview_b / paper_b:.2f}x)")


if __name__ == "__main__":
    main()
