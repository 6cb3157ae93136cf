"""``terrafollow check``: pre-flight verdict on a mission over a DEM.

Checks DEM coverage (with a look-ahead + acceptance + GNSS margin) and voids, the climb and
descent rates the terrain demands at the planned speed, a stopping bound against the ground,
the legal AGL ceiling, and the vehicle's lean-limited top speed (see
``terrafollow.safety.preflight``). Prints one line per finding, then the verdict.
With ``--controller preview`` the check is the preview controller's (``terrafollow.safety.preview_check``):
its planned speed profile, predicted flight time and worst clearance, refusing only what no speed
schedule can fly (coverage, ceiling).
Either way the map's own error is checked (``terrafollow.safety.map_check``): its accuracy and
surface (from the file's metadata, a recognised product, ``--dem-accuracy`` / ``--dem-surface``, or
assumed), the margin it takes, 3 x hypot(vertical 1-sigma, slope x horizontal 1-sigma) plus
``--canopy`` where tree tops stand above the map, against the wanted AGL (refused below the margin,
a warning within ``--min-clearance`` of it), and the downward rangefinder range that would correct
the map online.
``--wind SPEED,FROM_DEG[,TURB]`` checks the flight in that wind (docs/wind.md): each leg's reachable
ground speed (the lean's, the drag acting on the airspeed, the crosswind compensated, the gusts' mean drag
added), the legs it slows, the predicted flight time (the preview's plan made for the wind), and refuses a
leg without headway.
Exit 0: safe to fly (possibly with warnings); 1: refused; 2: bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from terrafollow.cli._options import (
    add_controller_arguments,
    add_mission_arguments,
    add_vehicle_arguments,
    add_wind_argument,
    configure,
    controller_params,
    mission_from_args,
    target_agl_m,
    vehicle_params,
    wind_from_args,
)
from terrafollow.cli.common import add_dem_arguments, open_dem, uses_builtin_dem
from terrafollow.errors import ConfigurationError
from terrafollow.safety.preflight import LEGAL_CEILING_AGL_M, PreflightLimits
from terrafollow.terrain.accuracy import Surface

EXIT_REFUSED = 1


def register(sub: argparse._SubParsersAction) -> None:
    from terrafollow.link.limits import CommandLimits

    d, hard = PreflightLimits(), CommandLimits()
    p = sub.add_parser("check", help="pre-flight verdict: coverage, voids, climb rates, ceiling, speed",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dem_arguments(p)
    add_mission_arguments(p)
    add_controller_arguments(p)
    add_vehicle_arguments(p)
    add_wind_argument(p, "checks the flight in")
    s = p.add_argument_group("safety limits (as fly's)")
    s.add_argument("--ceiling", type=float, default=LEGAL_CEILING_AGL_M, metavar="M", help="legal ceiling, m AGL (%(default)s)")
    s.add_argument("--min-clearance", type=float, default=hard.min_clearance_m, metavar="M",
                   help="never below this height above the DEM ground, m (%(default)s)")
    s.add_argument("--max-climb", type=float, default=hard.max_climb_mps, metavar="MPS",
                   help="hard climb-rate limit, m/s (%(default)s)")
    s.add_argument("--max-descent", type=float, default=hard.max_descent_mps, metavar="MPS",
                   help="hard descent-rate limit, m/s (%(default)s)")
    s.add_argument("--gnss-error", type=float, default=d.gnss_error_m, metavar="M",
                   help="horizontal position error budget, m (%(default)s)")
    m = p.add_argument_group("the map's error (default: what the file or its product says, see `dem info`)")
    m.add_argument("--dem-accuracy", type=float, default=None, metavar="M",
                   help="the DEM's vertical accuracy, 1-sigma (RMSE) m, as plan's; an LE90 figure is 1.6449 sigma")
    m.add_argument("--dem-surface", choices=[k.value for k in Surface if k is not Surface.UNKNOWN], default=None,
                   help="the DEM is a surface model (canopy, buildings in it) or bare earth")
    m.add_argument("--canopy", type=float, default=0.0, metavar="M",
                   help="tallest trees or buildings above a map that does not hold them (a DTM, SRTM), m (%(default)s)")
    s.add_argument("--step-m", type=float, default=d.step_m, metavar="M", help="profile sample spacing, m (%(default)s)")
    p.set_defaults(func=run, steering="leg")


def run(args: argparse.Namespace) -> int:
    from terrafollow.safety.flight_check import check_flight

    if not args.canopy >= 0:
        raise ConfigurationError(f"--canopy must be a height >= 0 m, got {args.canopy!r}")
    with open_dem(args) as terrain:
        mission = mission_from_args(args, uses_builtin_dem(args))
        agl = target_agl_m(args, mission)
        source = "--agl" if args.agl is not None else "the mission file / default"
        print(f"mission {mission.path}: {len(mission.waypoints)} waypoints, {mission.length_m:.0f} m; "
              f"wanted AGL {agl:g} m (from {source}); DEM {', '.join(terrain.paths)}; {args.controller} controller")
        conf = configure(terrain, mission, controller_params(args, agl), vehicle_params(args), wind=wind_from_args(args),
                         max_climb_mps=args.max_climb, max_descent_mps=args.max_descent, require_leg=True)
        if args.vehicle is None:
            from terrafollow.vehicle.profiles import assumed_vehicle_note

            print(f"note: {assumed_vehicle_note(conf.vehicle)}")
        for note in conf.notes:
            print(f"note: {note}")
        verdict = check_flight(terrain, mission, conf, ceiling_agl_m=args.ceiling, min_clearance_m=args.min_clearance,
                               gnss_error_m=args.gnss_error, step_m=args.step_m, canopy_m=args.canopy,
                               map_accuracy=terrain.map_accuracy.overridden(args.dem_accuracy, args.dem_surface))
    for line in verdict.lines():
        print(line)
    return 0 if verdict.ok else EXIT_REFUSED
