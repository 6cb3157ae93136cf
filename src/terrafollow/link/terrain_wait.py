"""Before arming a terrain-frame mission: wait until the autopilot's terrain grid covers the route.

ArduCopter refuses to arm a mission with terrain-frame items while AP_Terrain has blocks pending, or
lacks the terrain at home, at the vehicle or around the waypoints ("PreArm: waiting for terrain
data", ``AP_Terrain::pre_arm_checks``). :func:`wait_for_terrain` asks the autopilot for its terrain
at points along the route and around its waypoints where ArduPilot's mission check looks
(TERRAIN_CHECK: each check also makes AP_Terrain load that point's grid, which it then requests
from the terrain service) and returns once every
point has terrain (its TERRAIN_REPORT has a spacing) and a later TERRAIN_REPORT says nothing is
pending. Past ``timeout_s`` (vehicle seconds) it refuses the flight, naming what is missing: the
first point still without terrain and how many blocks the service could not send (outside the DEM).
"""

from __future__ import annotations

import math

import numpy as np

from terrafollow.analysis.profile import sample_route
from terrafollow.link.outcome import EXIT_PREFLIGHT_REFUSED, FlightStop
from terrafollow.terrain.ap_grid import BLOCKS_PER_GRID, grid_position, offset_latlng

MISSION_POINT_DISTANCE = 10   # grid spacings: TerrainMission.cpp's look-ups around each waypoint
RECHECK_S = 2.0          # a check unanswered (or answered without terrain) is sent again after this long
CHECKS_PER_PUMP = 4      # TERRAIN_CHECKs sent per loop turn, to spare the link


def route_checkpoints(lat_deg, lon_deg, spacing_m: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Points every two grid spacings along the route (and its waypoints), then the four points ArduPilot's
    mission check looks up around each waypoint (``TerrainMission.cpp``: 10 spacings away at 45, 135,
    225, 315 deg): (lat, lon, where each is, in words)."""
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    s = sample_route(lat, lon, 2.0 * spacing_m)
    out_lat, out_lon = list(s.lat_deg), list(s.lon_deg)
    where = [f"{d:.0f} m along the route" for d in s.distance_m]
    d = MISSION_POINT_DISTANCE * spacing_m
    for la, lo, along in zip(lat, lon, s.waypoint_distance_m):
        for bearing in (45.0, 135.0, 225.0, 315.0):
            b = math.radians(bearing)
            a, o = offset_latlng(int(round(la * 1e7)), int(round(lo * 1e7)), math.cos(b) * d, math.sin(b) * d)
            out_lat.append(a * 1e-7)
            out_lon.append(o * 1e-7)
            where.append(f"{d:.0f} m from the waypoint {along:.0f} m along the route, where ArduPilot's mission "
                         "check looks")
    return np.array(out_lat), np.array(out_lon), where


def wait_bound_s(lat_deg, lon_deg, spacing_m: int, budget_bytes_per_s: float) -> float:
    """How long the grids around the route take to fill, doubled, plus 30 s: each grid (its own and up to
    8 neighbours the autopilot also loads) is asked for once every 2 s and its 56 blocks cost 55 bytes each."""
    from terrafollow.link.terrain_service import TERRAIN_DATA_FRAME_BYTES

    lat, lon, _ = route_checkpoints(lat_deg, lon_deg, spacing_m)
    pos = grid_position(lat, lon, spacing_m)
    grids = len({(int(a), int(b), int(x) // 24, int(y) // 28)
                 for a, b, x, y in zip(pos.ref_lat_e7, pos.ref_lon_e7, pos.node_x, pos.node_y)}) + 8
    return 30.0 + 2.0 * grids * (2.0 + BLOCKS_PER_GRID * TERRAIN_DATA_FRAME_BYTES / budget_bytes_per_s)


def wait_for_terrain(session, service, lat_deg, lon_deg, spacing_m: int, timeout_s: float, out) -> float:
    """Wait (pumping the session) until the autopilot has terrain along the route; the vehicle seconds it
    took. FlightStop (exit 10) after ``timeout_s``."""
    lat, lon, along = route_checkpoints(lat_deg, lon_deg, spacing_m)
    keys = [(int(round(a * 1e7)), int(round(b * 1e7))) for a, b in zip(lat, lon)]
    has_terrain = {k: False for k in keys}
    sent_at: dict[tuple[int, int], float] = {}
    state = {"pending": None, "after_all": False}

    def listen(msg) -> None:
        if msg.get_type() != "TERRAIN_REPORT":
            return
        key = (int(msg.lat), int(msg.lon))
        if key in has_terrain and key in sent_at:
            has_terrain[key] = has_terrain[key] or int(msg.spacing) != 0
        state["pending"] = int(msg.pending)
        state["after_all"] = all(has_terrain.values())

    out(f"terrain: waiting for the autopilot's {spacing_m} m grid along the route and around its waypoints "
        f"({len(keys)} points checked, up to {timeout_s:.0f} s)")
    session.listeners.append(listen)
    t0 = session.now()
    try:
        while True:
            now = session.now()
            if state["after_all"] and state["pending"] == 0:
                took = now - t0
                out(f"terrain: the autopilot has terrain along the whole route, nothing pending ({took:.0f} s)")
                return took
            if now - t0 > timeout_s:
                raise FlightStop(EXIT_PREFLIGHT_REFUSED, _refusal(service, has_terrain, keys, along, state["pending"],
                                                                  timeout_s))
            due = [k for k in keys if not has_terrain[k] and now - sent_at.get(k, -math.inf) >= RECHECK_S]
            for k in due[:CHECKS_PER_PUMP]:
                sent_at[k] = now
                session.ep.send(session.ep.conn.mav.terrain_check_encode(*k))
            session.wait(lambda: False, 0.05)
    finally:
        session.listeners.remove(listen)


def _refusal(service, has_terrain, keys, along, pending, timeout_s: float) -> str:
    missing = [i for i, k in enumerate(keys) if not has_terrain[k]]
    parts = [f"the autopilot's terrain grid is not complete after {timeout_s:.0f} s"]
    if pending:
        parts.append(f"{pending} blocks pending")
    if missing:
        i = missing[0]
        parts.append(f"no terrain at lat {keys[i][0] * 1e-7:.6f}, lon {keys[i][1] * 1e-7:.6f} ({along[i]}; "
                     f"{len(missing)} of {len(keys)} points checked)")
    if service.stats.blocks_uncovered:
        parts.append(f"{service.stats.blocks_uncovered} blocks asked for lie outside the DEM and were not sent: the DEM "
                     "must cover ArduPilot's grids around the route (docs/flying.md)")
    return "; ".join(parts) + ": ArduCopter will not arm a terrain-frame mission without it ('waiting for terrain data')"
