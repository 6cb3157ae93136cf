"""``terrafollow check``: pre-flight verdict on a mission over a DEM.

Checks DEM coverage (with a look-ahead + acceptance + GNSS margin) and voids, the climb and
descent rates the terrain demands at the planned speed, a stopping bound against the ground,
the legal AGL ceiling, and the vehicle's lean-limited top speed (see
``terrafollow.safety.preflight``). Prints one line per finding, then the verdict.
With ``--controller preview`` the check is the preview controller's (``terrafollow.safety.preview_check``):
its planned speed profile, predicted flight time and worst clearance, refusing only what no speed
schedule can fly (coverage, ceiling).
Exit 0: safe to fly (possibly with warnings); 1: refused; 2: bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from terrafollow.cli._options import add_mission_arguments, load_controller_values, mission_from_args, target_agl_m
from terrafollow.cli.common import add_dem_arguments, open_dem, uses_builtin_dem
from terrafollow.errors import ConfigurationError
from terrafollow.safety.preflight import LEGAL_CEILING_AGL_M, PreflightLimits, check_mission

EXIT_REFUSED = 1


def register(sub: argparse._SubParsersAction) -> None:
    d = PreflightLimits()
    p = sub.add_parser("check", help="pre-flight verdict: coverage, voids, climb rates, ceiling, speed",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dem_arguments(p)
    add_mission_arguments(p)
    p.add_argument("--agl", type=float, metavar="M",
                   help="wanted height above ground, m (default: the mission's terrain-relative altitude, else 40)")
    p.add_argument("--controller", choices=("paper", "preview"), default="paper",
                   help="the controller that will fly: the paper's (stop rule) or the preview controller (%(default)s)")
    p.add_argument("--controller-params", type=Path, metavar="C.json",
                   help="with --controller preview: its parameters (e.g. `tune auto --controller preview`'s autotune.json)")
    p.add_argument("--speed", type=float, default=d.speed_mps, metavar="MPS", help="planned horizontal speed, m/s (%(default)s)")
    p.add_argument("--look-ahead", type=float, metavar="M", help=f"paper: look-ahead distance, m ({d.look_ahead_m:g})")
    p.add_argument("--ceiling", type=float, default=LEGAL_CEILING_AGL_M, metavar="M", help="legal ceiling, m AGL (%(default)s)")
    p.add_argument("--max-climb", type=float, default=d.max_climb_mps, metavar="MPS",
                   help="controller climb limit, m/s (%(default)s)")
    p.add_argument("--max-descent", type=float, default=d.max_descent_mps, metavar="MPS",
                   help="controller descent limit, m/s (%(default)s)")
    p.add_argument("--gnss-error", type=float, default=d.gnss_error_m, metavar="M",
                   help="horizontal position error budget, m (%(default)s)")
    p.add_argument("--step-m", type=float, default=d.step_m, metavar="M", help="profile sample spacing, m (%(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    with open_dem(args) as terrain:
        mission = mission_from_args(args, uses_builtin_dem(args))
        agl = target_agl_m(args, mission)
        source = "--agl" if args.agl is not None else "the mission file / default"
        print(f"mission {mission.path}: {len(mission.waypoints)} waypoints, {mission.length_m:.0f} m; "
              f"wanted AGL {agl:g} m (from {source}); DEM {', '.join(terrain.paths)}; {args.controller} controller")
        if args.controller == "preview":
            verdict = _check_preview(terrain, mission, agl, args)
        else:
            verdict = _check_paper(terrain, mission, agl, args)
    for line in verdict.lines():
        print(line)
    return 0 if verdict.ok else EXIT_REFUSED


def _check_preview(terrain, mission, agl: float, args: argparse.Namespace):
    from terrafollow.control.preview import PreviewParams
    from terrafollow.safety.preview_check import check_preview

    if args.look_ahead is not None:
        raise ConfigurationError("--look-ahead is the paper controller's; the preview controller plans over the DEM ahead")
    values = load_controller_values(args.controller_params, "preview")
    values.update(target_agl_m=agl, max_v_hor_mps=args.speed, max_v_ver_mps=min(args.max_climb, args.max_descent))
    return check_preview(terrain, mission, PreviewParams(**values), ceiling_agl_m=args.ceiling,
                         gnss_error_m=args.gnss_error, step_m=args.step_m)


def _check_paper(terrain, mission, agl: float, args: argparse.Namespace):
    if args.controller_params is not None:
        raise ConfigurationError("--controller-params is for --controller preview")
    look = args.look_ahead if args.look_ahead is not None else PreflightLimits().look_ahead_m
    limits = PreflightLimits(target_agl_m=agl, speed_mps=args.speed, look_ahead_m=look, ceiling_agl_m=args.ceiling,
                             max_climb_mps=args.max_climb, max_descent_mps=args.max_descent,
                             gnss_error_m=args.gnss_error, step_m=args.step_m)
    return check_mission(terrain, mission, limits)

