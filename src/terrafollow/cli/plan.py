"""``terrafollow plan``: a terrain-adjusted mission for the autopilot's AUTO mode.

Places the fewest waypoints along the mission's route such that every straight 3-D leg stays
within ``--agl`` +- ``--tolerance`` of the DEM ground and above ``check``'s clearance floor, slows
legs steeper than WPNAV_SPEED_UP/DN allow (DO_CHANGE_SPEED), keeps the mission's take-off, speed
and end items, and writes the format ``--out``'s extension names: ``.plan`` (QGroundControl),
``.waypoints``/``.txt`` (QGC WPL 110, Mission Planner), ``.kml`` (absolute heights, Google Earth)
or ``.csv``. With ``--frame terrain`` the waypoints are terrain-frame (10) for ArduPilot's own
terrain following on its grid of ``--terrain-spacing`` (TERRAIN_SPACING), added only where that grid
would cut a ridge. Prints the waypoint count, the worst AGL deviation and the minimum clearance along
the legs (re-sampled every 2 m). Exit 0 when written; 2 when the plan is refused (nothing written).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from terrafollow.cli._options import add_mission_arguments, target_agl_m
from terrafollow.cli.common import add_dem_arguments, open_dem
from terrafollow.errors import ConfigurationError
from terrafollow.planning.params import FRAMES, PLAN_SUFFIXES, PlanParams

DEFAULT_TOLERANCE_M = 5.0


def add_plan_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of a terrain-adjusted plan (shared with ``experiment modes``)."""
    d = PlanParams()
    g = parser.add_argument_group("terrain-adjusted plan")
    g.add_argument("--frame", choices=FRAMES, default=d.frame,
                   help="altitude frame: relative to home (frame 3, home = DEM height at take-off), AMSL "
                        "(frame 0, the DEM's datum), or terrain (frame 10: ArduPilot follows its own terrain grid, "
                        "filled from this DEM; waypoints only where the grid would cut a ridge) (%(default)s)")
    g.add_argument("--terrain-spacing", type=int, default=d.terrain_spacing_m, metavar="M",
                   help="with --frame terrain: the autopilot's TERRAIN_SPACING, m (%(default)s, ArduPilot's default; "
                        "see docs/flying.md for the choice)")
    g.add_argument("--max-items", type=int, default=d.max_items, metavar="N",
                   help="the autopilot's mission storage in items, home included; ArduCopter's depends on the board "
                        "(15 bytes an item: ~700 with 16 kB storage, fewer on APM 2.x, thousands with BRD_SD_MISSION) (%(default)s)")
    g.add_argument("--dem-accuracy", type=float, default=d.dem_accuracy_m, metavar="M",
                   help="the DEM product's stated vertical accuracy, 1-sigma m, added to its interpolation "
                        "uncertainty (%(default)s: not known)")
    g.add_argument("--min-clearance", type=float, default=d.min_clearance_m, metavar="M",
                   help="minimum height above the conservative ground, m (%(default)s, as check)")
    g.add_argument("--gnss-error", type=float, default=d.gnss_error_m, metavar="M",
                   help="horizontal position error budget for the conservative ground, m (%(default)s)")
    g.add_argument("--step", type=float, default=None, metavar="M",
                   help="ground sampling along the route, m (default: min(2, DEM cell / 2))")


def plan_params(args: argparse.Namespace, agl_m: float, tolerance_m: float, speed_mps: float | None) -> PlanParams:
    return PlanParams(agl_m=agl_m, tolerance_m=tolerance_m, frame=args.frame, speed_mps=speed_mps, step_m=args.step,
                      min_clearance_m=args.min_clearance, gnss_error_m=args.gnss_error,
                      dem_accuracy_m=args.dem_accuracy, max_items=args.max_items,
                      terrain_spacing_m=args.terrain_spacing)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="terrain-adjusted AUTO mission (.plan, .waypoints, .kml, .csv)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dem_arguments(p)
    add_mission_arguments(p, required=True)
    p.add_argument("--agl", type=float, metavar="M",
                   help="wanted height above ground, m (default: the mission's terrain-relative altitude, else 40)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE_M, metavar="M",
                   help="allowed AGL deviation either way along every leg, m (%(default)s)")
    p.add_argument("--speed", type=float, default=None, metavar="MPS",
                   help="horizontal speed, m/s (default: the mission file's, else WPNAV_SPEED's 10)")
    add_plan_arguments(p)
    p.add_argument("--no-report", action="store_true",
                   help="skip PLAN.html, the report of the plan flown in simulated AUTO (map, heights, metrics)")
    p.add_argument("--predict", action="store_true",
                   help="also fly the written plan in simulated AUTO (simulate --auto) and print what it predicts: "
                        "AUTO blends corners, so the flown height leaves the straight legs near waypoints")
    p.add_argument("--out", type=Path, required=True, metavar="PLAN",
                   help=f"output file; its extension picks the format ({', '.join(PLAN_SUFFIXES)})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.mission import load_mission
    from terrafollow.planning import plan_mission, write_planned

    if args.out.suffix.lower() not in PLAN_SUFFIXES:
        raise ConfigurationError(f"--out {args.out}: unknown plan format {args.out.suffix or '(no extension)'!r}; "
                                 f"use one of {', '.join(PLAN_SUFFIXES)}")
    mission = load_mission(args.mission)
    agl = target_agl_m(args, mission)
    with open_dem(args) as terrain:
        planned = plan_mission(terrain, mission, plan_params(args, agl, args.tolerance, args.speed))
    path = write_planned(planned, args.out)
    c = planned.check
    n_speed = sum(1 for it in planned.items if it.command == 178)
    print(f"mission {mission.path}: {len(mission.waypoints)} waypoints, {mission.length_m:.0f} m; "
          f"wanted AGL {agl:g} +- {args.tolerance:g} m; DEM uncertainty along the route {planned.dem_uncertainty_m:.2f} m")
    print(f"planned: {planned.n_waypoints} waypoints, {len(planned.items)} mission items ({n_speed} DO_CHANGE_SPEED) "
          f"+ home; speed {planned.speed_mps:g} m/s, slowest leg {min(planned.leg_speed_mps):.1f} m/s")
    print(f"worst AGL deviation along the legs {c.worst_deviation_m:.2f} m at {c.worst_distance_m:.0f} m; "
          f"minimum clearance {c.min_clearance_m:.1f} m at {c.min_clearance_distance_m:.0f} m "
          f"(legs sampled every 2 m, {c.samples} points)")
    for note in planned.notes:
        print(f"note: {note}")
    print(f"written: {path}")
    if args.predict or not args.no_report:
        _predict(args, path, agl, print_figures=args.predict, report=not args.no_report)
    return 0


def _predict(args: argparse.Namespace, path: Path, agl: float, *, print_figures: bool, report: bool) -> None:
    """Fly the written plan with ``simulate --auto``: print the flown figures and/or write its report."""
    import numpy as np

    from terrafollow.mission import load_mission
    from terrafollow.sim.auto import simulate_auto

    planned = load_mission(path)
    with open_dem(args) as terrain:
        result = simulate_auto(terrain, planned, agl, terrain_spacing_m=args.terrain_spacing)
        if report:
            from terrafollow.report import simulated_run, write_report

            from terrafollow.vehicle import VehicleParams

            run = simulated_run(f"{path.name} flown in AUTO (simulated)", result, terrain, planned, None,
                                VehicleParams(), target_agl_m=agl, crs=args.dem_crs,
                                vertical_datum=args.vertical_datum)
            print(f"report: {write_report([run], path.with_suffix(path.suffix + '.html'), terrain=terrain)}")
    if print_figures:
        log = result.log
        on_route = log.waypoint_index >= 1
        err = log.agl_m[on_route] - agl
        print(f"predicted in AUTO (simulate --auto, default vehicle): AGL RMS error {np.sqrt(np.mean(err ** 2)):.2f} m, "
              f"worst {np.max(np.abs(err)):.2f} m, minimum AGL {np.min(log.agl_m[on_route]):.1f} m, "
              f"{log.t_s[on_route][-1] - log.t_s[on_route][0]:.0f} s from the first waypoint to the last")

