"""``terrafollow serve-terrain``: be the ground station's terrain source for ArduPilot, from your DEM.

ArduPilot with TERRAIN_ENABLE 1 asks the ground station for its terrain grid (TERRAIN_REQUEST) and
follows terrain natively with it: terrain-frame waypoints, RTL/LAND at terrain height. This command
answers every request with TERRAIN_DATA sampled from --dem at the grid points where ArduPilot uses
them, in EGM96 metres (refusing DEM datums it cannot convert), within a link byte budget
(--budget, default half of a 57600 baud link), and prints the autopilot's TERRAIN_REPORT progress
(pending / loaded blocks). Blocks the DEM does not cover are never sent as 0 m: they are reported.
It asks the autopilot to send its terrain requests once a second (SET_MESSAGE_INTERVAL of
TERRAIN_REQUEST, ArduPilot's MSG_TERRAIN slot) and sends a GCS heartbeat every second.
Runs until Ctrl-C, --duration, or with --until-loaded until the autopilot reports nothing pending.
"""

from __future__ import annotations

import argparse
import time

from terrafollow.cli.common import add_dem_arguments, open_dem
from terrafollow.errors import ConfigurationError, LinkError

EXIT_NOT_LOADED = 3
SETTLE_S = 3.0   # nothing pending for longer than ArduPilot's 2 s request interval: no further grid is coming


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat_s, lon_s = text.split(",")
        lat, lon = float(lat_s), float(lon_s)
    except ValueError:
        raise ConfigurationError(f"--check: expected LAT,LON in degrees, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ConfigurationError(f"--check {text}: not a WGS84 position")
    return lat, lon


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve-terrain", help="answer ArduPilot's TERRAIN_REQUESTs from the DEM (native terrain following)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", required=True, metavar="URL",
                   help="pymavlink connection: /dev/ttyUSB0,57600 | udpin:0.0.0.0:14550 | tcp:127.0.0.1:5760")
    add_dem_arguments(p)
    p.add_argument("--budget", type=float, metavar="BYTES_PER_S",
                   help="link bytes per second for TERRAIN_DATA (default: half of 57600 baud 8N1, 2880)")
    p.add_argument("--check", action="append", default=[], metavar="LAT,LON", type=_latlon,
                   help="once the autopilot reports nothing pending, send TERRAIN_CHECK here and compare its height with the DEM")
    p.add_argument("--until-loaded", action="store_true",
                   help=f"exit 0 once the autopilot has reported 0 blocks pending for {SETTLE_S:g} s (and the checks are answered); "
                        f"exit {EXIT_NOT_LOADED} if --duration ends first")
    p.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds")
    p.add_argument("--source-system", type=int, default=255, help="our MAVLink system id (%(default)s)")
    p.add_argument("--signing-key", metavar="HEX|PASSPHRASE", help="MAVLink 2 signing key")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from terrafollow.link.mav import mavlink, open_endpoint, signing_key
    from terrafollow.link.terrain_service import TerrainService, TerrainServiceConfig

    if args.duration is not None and not args.duration > 0:
        raise ConfigurationError(f"--duration must be > 0 s, got {args.duration!r}")
    config = TerrainServiceConfig() if args.budget is None else TerrainServiceConfig(budget_bytes_per_s=args.budget)
    start = time.monotonic()

    def log(text: str) -> None:
        print(f"[{time.monotonic() - start:8.2f} s] {text}", flush=True)

    with open_dem(args) as terrain:
        service = TerrainService.from_terrain(terrain, config, log=log)
        key = signing_key(args.signing_key) if args.signing_key else None
        ep = open_endpoint(args.connect, source_system=args.source_system, source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER,
                           key=key)
        try:
            return _serve(ep, service, args, log, start)
        except OSError as exc:
            raise LinkError(f"{args.connect}: {exc}") from None
        finally:
            ep.close()
            log(service.summary())


def _serve(ep, service, args: argparse.Namespace, log, start: float) -> int:
    from terrafollow.link.mav import mavlink

    next_heartbeat = 0.0
    interval_asked = False
    checks = list(args.check)
    zero_since: float | None = None
    while args.duration is None or time.monotonic() - start < args.duration:
        now = time.monotonic()
        if now >= next_heartbeat:
            next_heartbeat = now + 1.0
            ep.send(ep.conn.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        for msg in ep.recv_all():
            if msg.get_type() == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS and not interval_asked:
                ep.target_system, ep.target_component = msg.get_srcSystem(), msg.get_srcComponent()
                service.ask_for_requests(ep)
                interval_asked = True
                log(f"autopilot {ep.target_system}: asked for its terrain requests once a second")
            service.handle(msg)
        service.pump(ep)
        rep = service.last_report
        if rep is not None and rep.pending == 0 and rep.loaded > 0 and service.queued_blocks == 0:
            zero_since = now if zero_since is None else zero_since
        else:
            zero_since = None
        loaded = zero_since is not None and now - zero_since >= SETTLE_S
        if loaded and checks:
            for lat, lon in checks:
                service.check(ep, lat, lon)
            checks = []
        if args.until_loaded and loaded and not checks and not service.pending_checks:
            log("the autopilot's terrain grid is loaded (0 pending)")
            return 0
        time.sleep(0.01)
    return EXIT_NOT_LOADED if args.until_loaded else 0
