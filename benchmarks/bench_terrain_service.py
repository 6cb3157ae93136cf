"""Terrain service benchmark: how long ArduPilot's grid takes to fill over a 57600 baud link.

Run: ``.venv/bin/python benchmarks/bench_terrain_service.py`` (a few seconds). Needs
``../shared/data`` (Mulhacen tiles and route). The service and the AP_Terrain model
(``link.ap_terrain``: one TERRAIN_REQUEST per 2 s at most, MSG_TERRAIN at 1 Hz, 12 cached grids,
mission prefetch around each waypoint) exchange messages in process on a simulated clock, so the
figures are the protocol's and the budget's, not this machine's. Prints, for TERRAIN_SPACING 30 and
100 m and a byte budget of 2880 B/s (half of 5760 B/s, 57600 baud 8N1):

1. pre-flight: the mission uploaded, the vehicle at home: time until the autopilot reports 0 pending
   and has checked every waypoint; grids, blocks and bytes sent;
2. in flight along the 6.19 km route at 10 m/s (WPNAV_SPEED): the grids the vehicle asks for as it
   flies, the longest time any TERRAIN_REPORT stayed above 0 pending, the mean bytes/s;
3. the same flight at the byte budget a fly session leaves on the uplink, and at 1/10 of it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

from terrafollow.geodesy import GEOD
from terrafollow.link.emulator.ap_terrain import ApTerrain
from terrafollow.link.mav import Endpoint, mavlink
from terrafollow.link.terrain_service import SERIAL_57600_BYTES_PER_S, TerrainService, TerrainServiceConfig
from terrafollow.mission import load_mission
from terrafollow.terrain import Terrain

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
STEP_S = 0.01
FLY_UPLINK_BYTES_PER_S = 323.0   # fly's own uplink in the Mulhacen SITL tlog (setpoints at 5 Hz, heartbeats)


class _Wire:
    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data: bytes) -> None:
        self.buf += data

    def take(self) -> list:
        out = mavlink.MAVLink(None).parse_buffer(bytes(self.buf)) or []
        self.buf.clear()
        return out


def _endpoint(system: int) -> tuple[Endpoint, _Wire]:
    wire = _Wire()
    return Endpoint(conn=SimpleNamespace(mav=mavlink.MAVLink(wire, srcSystem=system, srcComponent=1))), wire


def _track(lat: list[float], lon: list[float], speed_mps: float):
    """Position along the route at time t (s), constant speed; None after the end."""
    legs = [GEOD.inv(lon[i], lat[i], lon[i + 1], lat[i + 1]) for i in range(len(lat) - 1)]

    def at(t: float):
        d = t * speed_mps
        for i, (az, _, length) in enumerate(legs):
            if d <= length:
                lo, la, _ = GEOD.fwd(lon[i], lat[i], az, d)
                return la, lo
            d -= length
        return None

    return at, sum(leg[2] for leg in legs)


def run(terrain: Terrain, lat: list[float], lon: list[float], spacing: int, budget: float, speed_mps: float | None):
    t = [0.0]
    clock = lambda: t[0]  # noqa: E731
    gcs, gcs_wire = _endpoint(255)
    ap, ap_wire = _endpoint(1)
    svc = TerrainService.from_terrain(terrain, TerrainServiceConfig(budget_bytes_per_s=budget), log=lambda _: None,
                                      clock=clock)
    apt = ApTerrain(spacing)
    apt.home = (lat[0], lon[0])
    apt.set_mission(list(zip(lat, lon)))
    at, length = _track(lat, lon, speed_mps or 1.0)
    next_tick, pending_since, longest_pending, done_s = 0.0, None, 0.0, None
    limit = (length / speed_mps + 120.0) if speed_mps else 900.0
    while t[0] < limit:
        pos = at(t[0]) if speed_mps else (lat[0], lon[0])
        if pos is None:
            break
        if t[0] >= next_tick:
            next_tick += 1.0
            for msg in apt.tick(t[0], *pos, ap.conn.mav):
                ap.send(msg)
            pending = apt.statistics()[0]
            if pending and pending_since is None:
                pending_since = t[0]
            elif not pending and pending_since is not None:
                longest_pending = max(longest_pending, t[0] - pending_since)
                pending_since = None
            if not speed_mps and not pending and apt.mission_checked and done_s is None:
                done_s = t[0]
                break
        for msg in ap_wire.take():
            svc.handle(msg)
        svc.pump(gcs)
        for msg in gcs_wire.take():
            apt.handle(msg, ap.conn.mav, *pos)
        t[0] += STEP_S
    s = svc.stats
    return SimpleNamespace(done_s=done_s, longest_pending_s=longest_pending, grids=len(apt._disk), requests=s.requests,
                           blocks=s.blocks_sent, resent=s.blocks_resent, bytes=s.bytes_sent, duration_s=t[0],
                           mean_bps=s.bytes_sent / max(t[0], 1e-9))


def main() -> int:
    dem = [SHARED / "dem" / "N37W004.hgt", SHARED / "dem" / "N36W004.hgt"]
    route = SHARED / "missions" / "mulhacen_mountain.kml"
    if not all(p.exists() for p in dem + [route]):
        print(f"skipped: needs {dem} and {route}")
        return 0
    m = load_mission(route)
    lat = [w.lat_deg for w in m.waypoints]
    lon = [w.lon_deg for w in m.waypoints]
    budget = SERIAL_57600_BYTES_PER_S / 2
    print(f"route {route.name}: {m.length_m / 1000:.2f} km, {len(lat)} waypoints; budget {budget:.0f} B/s "
          f"(57600 baud 8N1 = {SERIAL_57600_BYTES_PER_S:.0f} B/s)")
    wall0 = time.perf_counter()
    with Terrain.open(dem) as terrain:
        for spacing in (30, 100):
            r = run(terrain, lat, lon, spacing, budget, None)
            print(f"spacing {spacing:3d} m pre-flight: 0 pending and every waypoint checked after {r.done_s:.0f} s; "
                  f"{r.grids} grids, {r.requests} requests, {r.blocks} blocks, {r.bytes} bytes")
            r = run(terrain, lat, lon, spacing, budget, 10.0)
            print(f"spacing {spacing:3d} m in flight at 10 m/s ({r.duration_s:.0f} s): {r.grids} grids, {r.blocks} blocks "
                  f"({r.resent} again), {r.bytes} bytes, mean {r.mean_bps:.0f} B/s; longest time with blocks pending "
                  f"{r.longest_pending_s:.0f} s")
        for b in (SERIAL_57600_BYTES_PER_S - FLY_UPLINK_BYTES_PER_S, budget / 10):
            r = run(terrain, lat, lon, 100, b, None)
            print(f"spacing 100 m pre-flight at {b:.0f} B/s: 0 pending after {r.done_s:.0f} s")
    print(f"(simulated in {time.perf_counter() - wall0:.1f} s of wall time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
