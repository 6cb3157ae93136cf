"""``terrafollow profile``: the ground under a mission's route, as CSV and PNG.

Samples the DEM every ``--step-m`` metres at most along each leg's WGS84 geodesic (and at every
waypoint) and writes ``profile.csv`` (distance_m, lat_deg, lon_deg, ground height in the DEM's
vertical datum, valid, leg) and ``profile.png`` (ground vs distance, waypoints marked, the planned
AGL line with ``--agl``). Points off the DEM or on voids are written with an empty height and
valid = 0, and listed on the terminal.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from terrafollow.cli._options import add_mission_arguments, mission_from_args
from terrafollow.cli.common import add_dem_arguments, open_dem, uses_builtin_dem
from terrafollow.errors import ConfigurationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="ground profile along a mission's route (CSV + PNG)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dem_arguments(p)
    add_mission_arguments(p)
    p.add_argument("--step-m", type=float, default=10.0, metavar="M", help="largest sample spacing, m (%(default)s)")
    p.add_argument("--agl", type=float, metavar="M", help="draw the planned height above ground, m")
    p.add_argument("--out", type=Path, default=Path("out/profile"), help="output folder (%(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.analysis.profile import ground_profile, profile_figure

    if args.agl is not None and not (np.isfinite(args.agl) and args.agl > 0):
        raise ConfigurationError(f"--agl must be a height > 0 m, got {args.agl!r}")
    with open_dem(args) as terrain:
        mission = mission_from_args(args, uses_builtin_dem(args))
        profile = ground_profile(terrain, mission, args.step_m)
    out: Path = args.out
    csv_path = profile.write_csv(out / "profile.csv")
    fig = profile_figure(profile, args.agl, title=f"Ground profile: {Path(mission.path).name}")
    png_path = out / "profile.png"
    fig.savefig(png_path)
    g = profile.ground_m
    print(f"mission {mission.path}: {len(mission.waypoints)} waypoints, route {profile.length_m:.1f} m, "
          f"{g.size} samples every <= {profile.step_m:g} m")
    if np.any(profile.valid):
        lo, hi = int(np.nanargmin(g)), int(np.nanargmax(g))
        print(f"ground {g[lo]:.1f} m at {profile.distance_m[lo]:.0f} m to {g[hi]:.1f} m at {profile.distance_m[hi]:.0f} m "
              f"({profile.vertical_datum})")
    bad = np.flatnonzero(~profile.valid)
    if bad.size:
        k = int(bad[0])
        print(f"{bad.size} sample(s) without valid DEM data, first at {profile.distance_m[k]:.0f} m along the route "
              f"({profile.lat_deg[k]:.6f}, {profile.lon_deg[k]:.6f})")
    print(f"profile: {csv_path}; figure: {png_path}")
    return 0

