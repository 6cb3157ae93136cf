"""``terrafollow demo``: the main job on the built-in scenario, with no input files.

Flies the built-in route over matplotlib's Jacksboro USGS DEM at 40 m AGL with the paper's
controller, once with terrain following and once holding the take-off altitude, prints the
summary and the look-ahead table, and writes the log, the figures and the tables to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEMO_LOOK_AHEADS_M = (0.0, 4.0, 8.0, 12.0, 16.0, 20.0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="fly the built-in scenario (Jacksboro DEM) and write its figures",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("demo-output"), help="output folder (%(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.analysis.experiments import look_ahead_experiment, look_ahead_markdown
    from terrafollow.analysis.figures import save_flight_figures
    from terrafollow.analysis.metrics import flight_metrics, ground_contacts
    from terrafollow.analysis.summary import format_comparison, format_metrics
    from terrafollow.control import ControllerParams
    from terrafollow.scenario import BUILTIN_AGL_M, builtin_mission
    from terrafollow.sim.simulator import simulate
    from terrafollow.terrain import builtin_terrain

    mission = builtin_mission()
    params = ControllerParams(target_agl_m=BUILTIN_AGL_M)
    progress = sys.stderr.isatty()
    with builtin_terrain() as terrain:
        print(f"built-in scenario: {mission.name}, {len(mission.waypoints)} waypoints, {mission.length_m:.0f} m, "
              f"over matplotlib's Jacksboro USGS DEM; wanted AGL {BUILTIN_AGL_M:g} m; paper's gains "
              f"Kp {params.kp}, Kd {params.kd}, look-ahead {params.look_ahead_m} m")
        flight = simulate(terrain, mission, params, progress=progress)
        plain = simulate(terrain, mission, params, adjust=False, progress=progress)
        rows = look_ahead_experiment(terrain, mission, DEMO_LOOK_AHEADS_M, params, progress=progress)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    flight.log.write_csv(out / "log.csv")
    plain.log.write_csv(out / "log_without.csv")
    m1 = flight_metrics(flight.log, BUILTIN_AGL_M)
    m0 = flight_metrics(plain.log, BUILTIN_AGL_M)
    print(format_metrics(m1, title="With terrain following"))
    print()
    print(format_comparison(m0, m1, ground_contacts(plain.log)))
    print()
    table = look_ahead_markdown(rows)
    (out / "look_ahead.md").write_text(table + "\n")
    print("Look-ahead sweep (paper Tables 1/3):")
    print(table)
    paths = save_flight_figures(flight.log, out, BUILTIN_AGL_M, float(params.max_v_ver_mps), without_log=plain.log)
    print()
    print("written: " + ", ".join(str(p) for p in [out / "log.csv", out / "log_without.csv", out / "look_ahead.md", *paths]))
    return 0 if flight.completed and m1.min_agl_m > 0 else 1
