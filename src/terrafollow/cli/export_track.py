"""``terrafollow export-track RUN --format kml|gpx|czml``: the flown 3-D track for Google Earth, GPS tools, Cesium.

Every row of the mission leg with its absolute altitude and, per point, the height above the
DEM ground, the ground height and the controller error: KML ``gx:Track`` (Google Earth plays it
back in time), GPX 1.1 ``trk`` with extensions, or CZML with sampled positions. KML and GPX
heights are above mean sea level, CZML heights above the WGS84 ellipsoid; where the DEM's datum
differs and no geoid grid is installed, the heights are written unchanged with a warning.
Logs record time since start only: absolute times are --start (default: the log file's time
less the flight's duration) plus the log's time.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from terrafollow.cli.common import add_dem_arguments
from terrafollow.cli.report import dem_spec


def _start(text: str) -> datetime:
    try:
        value = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an ISO 8601 time such as 2025-07-14T10:30:00Z, got {text!r}") from None
    if value.tzinfo is None:
        raise argparse.ArgumentTypeError(f"{text!r} has no time zone: add Z (UTC) or +HH:MM")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export-track", help="write the flown 3-D track as KML, GPX or CZML (per-point AGL)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, metavar="RUN", help="run folder or flight-log CSV")
    p.add_argument("--format", choices=("kml", "gpx", "czml"), default="kml", help="output format (%(default)s)")
    p.add_argument("--out", type=Path, help="file to write (default: track.FORMAT next to the log)")
    p.add_argument("--agl", type=float, metavar="M", help="wanted height above ground, m, noted in the file (per-point AGL needs none)")
    p.add_argument("--start", type=_start, metavar="ISO", help="UTC time of the first row, e.g. 2025-07-14T10:30:00Z")
    p.add_argument("--dem", nargs="+", action="extend", metavar="PATH",
                   help="DEM files of the flight (default: the DEM the run records; flown logs record none)")
    add_dem_arguments(p, paths_option=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.report import load_run
    from terrafollow.report.export import export_track

    loaded = load_run(args.run, target_agl_m=args.agl, dem=dem_spec(args))
    out = args.out or Path(loaded.source).with_name(f"track.{args.format}")
    done = export_track(loaded, args.format, out, start=args.start)
    if done.note:
        print(f"terrafollow: warning: {done.note}", file=sys.stderr)
    print(f"{args.format}: {done.path} ({done.points} points)")
    return 0

