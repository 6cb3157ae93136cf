"""``terrafollow simulate``: fly a mission over a DEM in simulation; log, metrics, figures.

Writes into ``--out``: ``log.csv`` (one row per 200 ms, see ``terrafollow.sim.log.COLUMNS``),
``metrics.json``, ``report.html`` (unless ``--no-report``: map, profiles, metrics, inputs; see
``terrafollow report``), the paper's Figure 8/10 analogues (``altitude.png``, ``error_hist.png``,
``agl_error_hist.png``, ``vertical_speed.png``) and, with ``--compare``, the "without
adjustment" flight (``log_without.csv``, ``comparison.png``) with where it would have hit the ground.
With ``--auto PLAN`` it flies a planned mission file (``terrafollow plan``) in ArduCopter's AUTO
mode instead (``terrafollow.sim.auto``: straight-line waypoint navigation; terrain-frame waypoints on
ArduPilot's grid of ``--terrain-spacing``; otherwise no real-time terrain
following); ``--agl`` is then the wanted height the metrics measure against.
``--world DEM...`` flies the vehicle over another terrain than the map the controller reads (``--dem``;
e.g. a ``terrafollow dem derive`` variant, or the lidar DSM under a DTM map): log, metrics and report give
the AGL above the world (the truth) beside the AGL above the map; default: the map is the world.
``--wind SPEED,FROM_DEG[,TURB]`` flies in a wind blowing from FROM_DEG with turbulence (as SITL's SIM_WIND_SPD,
SIM_WIND_DIR, SIM_WIND_TURB; docs/vehicle-model.md, "Wind"); the controller plans its speed for it (the steady
wind and the gusts' mean drag), as ``check --wind`` and ``fly --wind`` (docs/wind.md). ``--gust-front
AT_S,SPEED,FROM_DEG`` changes the steady wind at AT_S s of the flight, unplanned (docs/wind.md, "A gust front").
Exit 0 when the mission completed without touching the ground (the world's), 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import nullcontext
from dataclasses import asdict
from pathlib import Path

from terrafollow import __version__
from terrafollow.cli._options import (
    add_flight_arguments,
    add_gust_front_argument,
    add_wind_argument,
    open_flight,
    wind_from_args,
)
from terrafollow.errors import ConfigurationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="fly a mission over a DEM in simulation (log, metrics, figures)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_arguments(p)
    p.add_argument("--world", nargs="+", action="extend", metavar="PATH", default=None,
                   help="DEM files of the world the vehicle flies over (default: the map, --dem); "
                        "in the map's vertical datum (--vertical-datum), never smoothed")
    p.add_argument("--world-crs", metavar="CRS", default=None, help="horizontal CRS for --world files that carry none")
    p.add_argument("--rangefinder", metavar="NAME|MAX_M[,NOISE_M]", default=None,
                   help="a downward rangefinder measuring the world into the controller's observation and the "
                        "log's range_m: lidarlite-v3, sf11c, tfmini, or a range and 1-sigma noise in m")
    add_wind_argument(p)
    add_gust_front_argument(p)
    p.add_argument("--out", type=Path, default=Path("out/simulate"), help="output folder (%(default)s)")
    p.add_argument("--compare", action="store_true", help="also fly without adjustment (altitude held from take-off)")
    p.add_argument("--ceiling", type=float, default=120.0, metavar="M", help="legal ceiling, m AGL (%(default)s)")
    p.add_argument("--max-time", type=float, metavar="S", help="simulated time limit, s (default: from the route length)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.add_argument("--auto", type=Path, metavar="PLAN",
                   help="fly this planned mission in AUTO (waypoint navigation) instead of following terrain")
    p.add_argument("--terrain-spacing", type=int, default=100, metavar="M",
                   help="with --auto: the autopilot's TERRAIN_SPACING for terrain-frame waypoints, m (%(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.analysis.figures import save_flight_figures
    from terrafollow.analysis.metrics import flight_metrics, ground_contacts
    from terrafollow.analysis.summary import format_comparison, format_metrics
    from terrafollow.cli.common import open_dem, open_from_args
    from terrafollow.report import DemSpec, load_run, write_report
    from terrafollow.sim.auto import simulate_auto
    from terrafollow.sim.simulator import simulate

    if args.auto is not None:
        if args.mission is not None or args.compare or args.world:
            raise ConfigurationError("--auto PLAN flies the planned file over the map: give neither --mission, "
                                     "--compare nor --world")
        args.mission = str(args.auto)
    from terrafollow.vehicle.rangefinder import rangefinder_from_text

    rangefinder = None if args.rangefinder is None else rangefinder_from_text(args.rangefinder)
    wind = wind_from_args(args)
    for given, option in ((rangefinder, "--rangefinder"), (wind, "--wind/--gust-front")):
        if given is not None and args.auto is not None:
            raise ConfigurationError(f"{option} flies with the terrain-following controller, not --auto")
    terrain, setup = open_flight(args)
    mission, agl, params, vehicle = setup.mission, setup.agl_m, setup.params, setup.vehicle
    world = None
    if args.world:
        try:
            world = open_from_args(args.world, args.world_crs, args.vertical_datum)
        except BaseException:
            terrain.close()
            raise
    elif args.world_crs is not None:
        terrain.close()
        raise ConfigurationError("--world-crs was given without --world")
    with terrain, (world if world is not None else nullcontext()):
        progress = sys.stderr.isatty()
        if args.auto is not None:
            result = simulate_auto(terrain, mission, agl, vehicle, max_time_s=args.max_time, seed=args.seed,
                                   terrain_spacing_m=args.terrain_spacing)
        else:
            result = simulate(terrain, mission, params, vehicle, max_time_s=args.max_time, seed=args.seed,
                              progress=progress, world=world, rangefinder=rangefinder, wind=wind)
        without = (simulate(terrain, mission, params, vehicle, adjust=False, max_time_s=args.max_time,
                            seed=args.seed, progress=progress, world=world, wind=wind) if args.compare else None)
        datum = terrain.vertical_datum.value if hasattr(terrain.vertical_datum, "value") else str(terrain.vertical_datum)
        dem = DemSpec.of(terrain, args.dem_crs, args.vertical_datum)
        world_spec = None if world is None else DemSpec.of(world, args.world_crs, args.vertical_datum)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    result.log.write_csv(out / "log.csv")
    metrics = flight_metrics(result.log, agl, args.ceiling)
    report = {"mission": mission.path, "target_agl_m": agl, "completed": result.completed,
              "mode": "auto" if args.auto is not None else "terrain-following",
              "controller": None if args.auto is not None else {"name": params.name, **asdict(params)},
              "vehicle": asdict(vehicle),
              "metrics": asdict(metrics), "dem": dem.to_json(),
              "world": None if world_spec is None else world_spec.to_json(), "datum": datum, "ceiling_agl_m": args.ceiling,
              "rangefinder": None if rangefinder is None else asdict(rangefinder),
              "wind": None if wind is None else asdict(wind),
              "software": f"terrafollow {__version__}"}
    print(f"mission {mission.path}: {len(mission.waypoints)} waypoints, {mission.length_m:.0f} m; "
          f"wanted AGL {agl:g} m; heights in {datum}")
    print("world: " + ("the map" if world_spec is None else ", ".join(world_spec.paths)
                       + " (true AGL above it; the controller reads the map)"))
    print(format_metrics(metrics, title="AUTO, planned waypoints" if args.auto is not None else "With terrain following"))
    if not result.completed:
        print(f"mission NOT completed within {result.log.t_s[-1]:.0f} s of simulated time")
    touched = metrics.true_min_agl_m < 0
    if without is not None:
        without.log.write_csv(out / "log_without.csv")
        m0 = flight_metrics(without.log, agl, args.ceiling)
        contacts = ground_contacts(without.log)
        print()
        print(format_comparison(m0, metrics, contacts))
        report["without_adjustment"] = {"metrics": asdict(m0), "ground_contacts": [asdict(c) for c in contacts]}
    (out / "metrics.json").write_text(json.dumps(report, indent=2, default=float))
    if not args.no_figures:
        paths = save_flight_figures(result.log, out, agl, params.max_v_ver_mps,
                                    without_log=None if without is None else without.log, datum=datum)
        print("figures: " + ", ".join(str(p) for p in paths))
    if not args.no_report:
        runs = [load_run(out, label="with terrain following" if without is not None else None)]
        if without is not None:
            runs.append(load_run(out / "log_without.csv", label="without adjustment"))
        with open_dem(args) as dem_terrain:  # the DEM as the user named it (the built-in one has no file)
            print(f"report: {write_report(runs, out / 'report.html', terrain=dem_terrain)}")
    print(f"log: {out / 'log.csv'}; metrics: {out / 'metrics.json'}")
    return 0 if result.completed and not touched else 1
