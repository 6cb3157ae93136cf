"""Report of a 1 h flight (18 000 rows at 5 Hz): file size and time to open in headless Chromium.

The flight is simulated over Mulhacén (the shared SRTM tiles; else the built-in Jacksboro DEM),
flying the route out and back until an hour has passed. Goals (issue 12): the report stays under
10 MB and opens (navigation to every figure drawn) in under 3 s. Baseline in the same process:
the same report drawn from every row (no display decimation), to show what thinning buys, and
the page without its figures (the fixed cost of parsing the inlined plotly.js). Open times
depend on the machine's load: on the shared 2-core development machine they vary 2x run to run.
Needs Chromium (Debian: apt-get install chromium) for the open times; prints sizes regardless.
"""

from __future__ import annotations

import re
import statistics
import tempfile
import time
from pathlib import Path

from terrafollow.control import ControllerParams
from terrafollow.mission import AltitudeFrame, Mission, Waypoint, load_mission
from terrafollow.report import figures, simulated_run, write_report
from terrafollow.report.browser import find_chromium, render
from terrafollow.scenario import builtin_mission
from terrafollow.sim.simulator import simulate
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.vehicle import VehicleParams

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
HOUR_S = 3600.0


def scenario():
    tiles = [SHARED / "dem" / "N37W004.hgt", SHARED / "dem" / "N36W004.hgt"]
    kml = SHARED / "missions" / "mulhacen_mountain.kml"
    if all(p.exists() for p in tiles) and kml.exists():
        return "Mulhacen", Terrain.open(tiles), load_mission(kml)
    return "built-in Jacksboro", builtin_terrain(), builtin_mission()


def out_and_back(mission: Mission, legs: int) -> Mission:
    """The route flown out, back, out ... ``legs`` times (a long survey over the same ground)."""
    wps = list(mission.waypoints)
    order = []
    for k in range(legs):
        seq = wps if k % 2 == 0 else wps[::-1]
        order.extend(seq if not order else seq[1:])
    return Mission(path=f"{mission.path} (out and back x{legs})", format=mission.format, waypoints=tuple(
        Waypoint(w.lat_deg, w.lon_deg, 40.0, AltitudeFrame.TERRAIN, None, f"leg point {i}") for i, w in enumerate(order)))


def open_times(path: Path, repeats: int = 3) -> tuple[float, float]:
    """Median (wall seconds from navigation to all figures drawn, the page's own performance.now() then)."""
    runs = [render(path, full_page=False) for _ in range(repeats)]
    return statistics.median(r.ready_s for r in runs), statistics.median(r.drawn_ms for r in runs) / 1000.0


def main() -> None:
    name, terrain, base = scenario()
    params = ControllerParams(target_agl_m=40.0, look_ahead_m=4.0, steering="leg", max_v_hor_mps=9.0)
    vehicle = VehicleParams()
    with terrain:
        mission = out_and_back(base, 8)
        t0 = time.perf_counter()
        flight = simulate(terrain, mission, params, vehicle, max_time_s=HOUR_S)
        sim_wall = time.perf_counter() - t0
        run = simulated_run(f"{name}, 1 h", flight, terrain, mission, params, vehicle)
        rows = len(run.log)
        print(f"{name}: {rows} rows ({run.log.t_s[-1]:.0f} s flown, {run.metrics.horizontal_distance_m / 1000:.1f} km) "
              f"simulated in {sim_wall:.1f} s")
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "report.html"
            t0 = time.perf_counter()
            write_report([run], out, terrain=terrain)
            write_s = time.perf_counter() - t0
            size_mb = out.stat().st_size / 1e6
            full = Path(tmp) / "every_row.html"
            saved = figures.MAX_POINTS, figures.MAP_DOTS
            figures.MAX_POINTS = figures.MAP_DOTS = 10 ** 9
            try:
                write_report([run], full, terrain=terrain)
            finally:
                figures.MAX_POINTS, figures.MAP_DOTS = saved
            full_mb = full.stat().st_size / 1e6
            print(f"report written in {write_s:.1f} s: {size_mb:.2f} MB (every row drawn: {full_mb:.2f} MB, "
                  f"ratio {full_mb / size_mb:.1f}x) -> goal < 10 MB: {'PASS' if size_mb < 10 else 'FAIL'}")
            if find_chromium() is None:
                print("no Chromium on PATH: open times not measured (apt-get install chromium)")
                return
            bare = Path(tmp) / "plotly_only.html"  # the same page without figures: plotly.js's own load time
            bare.write_text(re.sub(r'<div class="figure" id="[^"]+"></div>', "", out.read_text()))
            ready, drawn = open_times(out)
            full_ready, _ = open_times(full)
            bare_ready, _ = open_times(bare)
            print(f"open in headless Chromium (median of 3): {ready:.2f} s to every figure drawn "
                  f"(page clock {drawn:.2f} s); every row drawn: {full_ready:.2f} s (ratio {full_ready / ready:.1f}x); "
                  f"the page without figures (loading plotly.js): {bare_ready:.2f} s "
                  f"-> goal < 3 s: {'PASS' if ready < 3.0 else 'FAIL'}")


if __name__ == "__main__":
    main()
