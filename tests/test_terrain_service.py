"""The terrain service: TERRAIN_DATA decoded and compared with the DEM at the grid points ArduPilot
uses (on SRTM), blocks outside the DEM, bursts of requests, lost replies, the byte budget, datums."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import rasterio

from terrafollow.errors import ConfigurationError, VerticalDatumError
from terrafollow.link.mav import Endpoint, mavlink
from terrafollow.link.terrain_service import TERRAIN_DATA_FRAME_BYTES, TerrainService, TerrainServiceConfig
from terrafollow.terrain import Terrain, VerticalDatum, geoid_grid_available
from terrafollow.terrain.ap_grid import FULL_MASK, GridBlock, grid_position
from terrafollow.terrain.egm96 import egm96_heights

from conftest import shared_file

LSF = 0.011131884502145034   # AP_Common/Location.h LOCATION_SCALING_FACTOR, m per 1e-7 deg
MULHACEN = (37.0533, -3.3117)


class Wire:
    """A byte sink standing for the serial link; ``messages()`` parses what was written."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data: bytes) -> None:
        self.buf += data

    def messages(self) -> list:
        parser = mavlink.MAVLink(None)
        out = parser.parse_buffer(bytes(self.buf)) or []
        self.buf.clear()
        return out


def endpoint(system: int) -> tuple[Endpoint, Wire]:
    wire = Wire()
    mav = mavlink.MAVLink(wire, srcSystem=system, srcComponent=190)
    return Endpoint(conn=SimpleNamespace(mav=mav)), wire


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def request(lat_e7: int, lon_e7: int, spacing: int, mask: int = FULL_MASK):
    return mavlink.MAVLink_terrain_request_message(lat_e7, lon_e7, spacing, mask)


@pytest.fixture(scope="module")
def mulhacen_dem():
    paths = [shared_file("dem", "N37W004.hgt"), shared_file("dem", "N36W004.hgt")]
    with Terrain.open(paths) as t:
        yield t


def srtm_bilinear(path, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Bilinear on the cell centres of an SRTM tile, read with rasterio directly (not through Terrain)."""
    with rasterio.open(path) as ds:
        z = ds.read(1).astype(float)
        x0, dx, y0, dy = ds.transform.c, ds.transform.a, ds.transform.f, ds.transform.e
    fc = (lon - x0) / dx - 0.5
    fr = (lat - y0) / dy - 0.5
    c, r = np.floor(fc).astype(int), np.floor(fr).astype(int)
    u, v = fc - c, fr - r
    return ((1 - u) * (1 - v) * z[r, c] + u * (1 - v) * z[r, c + 1] + (1 - u) * v * z[r + 1, c] + u * v * z[r + 1, c + 1])


def ap_point(lat_e7: int, lon_e7: int, spacing: int, gridbit: int, k: int) -> tuple[float, float]:
    """Where ArduPilot uses data[k] of block ``gridbit`` of the grid with this corner: the location whose
    Location::get_distance_NE from the degree reference is the grid node's offset (TerrainUtil.cpp
    calculate_grid_info read backwards; written here independently of terrafollow.terrain.ap_grid)."""
    ref_lat, ref_lon = (lat_e7 // 10**7) * 10**7, (lon_e7 // 10**7) * 10**7
    n_corner = (lat_e7 - ref_lat) * LSF
    e_corner = (lon_e7 - ref_lon) * LSF * math.cos(math.radians((ref_lat + lat_e7) / 2 * 1e-7))
    gx, gy = round(n_corner / (24 * spacing)), round(e_corner / (28 * spacing))
    node_x = gx * 24 + (gridbit // 8) * 4 + k // 4     # handle_terrain_data: x north, data[x*4+y]
    node_y = gy * 28 + (gridbit % 8) * 4 + k % 4
    lat = ref_lat + node_x * spacing / LSF
    lon = ref_lon + node_y * spacing / (LSF * math.cos(math.radians((ref_lat + lat) / 2 * 1e-7)))
    return lat * 1e-7, lon * 1e-7


def ap_cell(lat_deg: float, lon_deg: float, spacing: int) -> tuple[float, float]:
    """calculate_grid_info's (idx + frac) north and east of the degree reference, in float32 like ArduPilot."""
    lat, lon = round(lat_deg * 1e7), round(lon_deg * 1e7)
    ref_lat, ref_lon = (lat // 10**7) * 10**7, (lon // 10**7) * 10**7
    scale = np.float32(math.cos(np.float32((ref_lat + lat) // 2 * 1e-7 * math.pi / 180)))
    north = np.float32(lat - ref_lat) * np.float32(LSF)
    east = np.float32(lon - ref_lon) * np.float32(LSF) * scale
    return float(north / np.float32(spacing)), float(east / np.float32(spacing))


@pytest.mark.parametrize("spacing", [30, 100])
def test_terrain_data_decoded_matches_the_dem_at_the_points_ardupilot_uses(mulhacen_dem, spacing):
    """Every point of every block of the grid around the Mulhacen summit, decoded from the wire, is
    within 1 m (0.5 m rounding to whole metres + interpolation) of the SRTM tile sampled at the grid
    position ArduPilot computes, and ArduPilot's own lookup lands exactly on that grid node."""
    block = grid_position(*MULHACEN, spacing).block()
    ep, wire = endpoint(255)
    svc = TerrainService.from_terrain(mulhacen_dem, TerrainServiceConfig(budget_bytes_per_s=1e6, burst_bytes=10**5),
                                      log=lambda _: None)
    svc.handle(request(block.lat_e7, block.lon_e7, spacing))
    assert svc.pump(ep) == 56
    msgs = [m for m in wire.messages() if m.get_type() == "TERRAIN_DATA"]
    assert sorted(m.gridbit for m in msgs) == list(range(56))
    lat, lon, sent = [], [], []
    for m in msgs:
        assert (m.lat, m.lon, m.grid_spacing) == (block.lat_e7, block.lon_e7, spacing)
        for k in range(16):
            la, lo = ap_point(m.lat, m.lon, spacing, m.gridbit, k)
            north, east = ap_cell(la, lo, spacing)
            assert abs(north - round(north)) < 0.01 and abs(east - round(east)) < 0.01   # a node, to < 1 % of a cell
            lat.append(la)
            lon.append(lo)
            sent.append(m.data[k])
    dem = srtm_bilinear(shared_file("dem", "N37W004.hgt"), np.array(lat), np.array(lon))
    err = np.array(sent) - dem
    assert np.abs(err).max() <= 1.0
    assert np.abs(err).max() <= 0.5 + 0.05     # rounding to whole metres is the only error
    assert 3400 < max(sent) < 3480             # the summit (3460 m cell) is in this grid


def test_blocks_outside_the_dem_are_reported_never_sent_as_zero(mulhacen_dem):
    """The grid across the north edge of the mosaic (38 N): blocks north of it are not sent, logged once
    each; those inside are sent; no height is 0 m."""
    block = grid_position(37.995, -3.5, 100).block()
    lines: list[str] = []
    ep, wire = endpoint(255)
    svc = TerrainService.from_terrain(mulhacen_dem, TerrainServiceConfig(budget_bytes_per_s=1e6, burst_bytes=10**5),
                                      log=lines.append)
    svc.handle(request(block.lat_e7, block.lon_e7, 100))
    sent = svc.pump(ep)
    msgs = wire.messages()
    assert 0 < sent < 56 and svc.stats.blocks_uncovered == 56 - sent
    assert all(0 not in m.data and min(m.data) > 100 for m in msgs)
    skipped = [line for line in lines if "not sent" in line]
    assert len(skipped) == 56 - sent and "outside the DEM" in skipped[0]
    svc.handle(request(block.lat_e7, block.lon_e7, 100))       # the autopilot asks again
    assert svc.pump(ep) == 0 and len([line for line in lines if "not sent" in line]) == len(skipped)


def test_a_burst_of_requests_is_served_once_each_within_the_byte_budget(mulhacen_dem):
    """Thirty requests for ten grids at once (an autopilot re-requesting while the link is slow): every
    block sent exactly once, never faster than budget + burst allows."""
    clock = Clock()
    cfg = TerrainServiceConfig(budget_bytes_per_s=2880.0)
    ep, wire = endpoint(255)
    svc = TerrainService.from_terrain(mulhacen_dem, cfg, log=lambda _: None, clock=clock)
    blocks = [grid_position(37.02 + 0.02 * i, -3.32, 100).block() for i in range(10)]
    for _ in range(3):
        for b in blocks:
            svc.handle(request(b.lat_e7, b.lon_e7, 100))
    got, nbytes = [], 0
    while svc.queued_blocks and clock.t < 60:
        svc.pump(ep)
        for m in wire.messages():
            got.append((m.lat, m.lon, m.gridbit))
            nbytes += len(m.get_msgbuf())
        assert nbytes <= cfg.burst_bytes + cfg.budget_bytes_per_s * clock.t
        clock.t += 0.01
    assert len(got) == len(set(got)) == 560
    # 560 blocks of 55 bytes at 2880 B/s: 10.7 s
    assert clock.t == pytest.approx(560 * TERRAIN_DATA_FRAME_BYTES / cfg.budget_bytes_per_s, abs=0.2)


def test_a_lost_reply_is_sent_again_when_the_autopilot_asks_again(mulhacen_dem):
    clock = Clock()
    ep, wire = endpoint(255)
    svc = TerrainService.from_terrain(mulhacen_dem, TerrainServiceConfig(budget_bytes_per_s=1e6, burst_bytes=10**5),
                                      log=lambda _: None, clock=clock)
    b = grid_position(*MULHACEN, 100).block()
    svc.handle(request(b.lat_e7, b.lon_e7, 100, mask=0b111))
    assert svc.pump(ep) == 3
    wire.messages()                                          # all three lost on the way
    clock.t = 0.5                                            # a repeated request while they are in flight
    svc.handle(request(b.lat_e7, b.lon_e7, 100, mask=0b111))
    assert svc.pump(ep) == 0
    clock.t = 2.0                                            # AP_Terrain asks again after 2 s
    svc.handle(request(b.lat_e7, b.lon_e7, 100, mask=0b110))
    assert svc.pump(ep) == 2 and sorted(m.gridbit for m in wire.messages()) == [1, 2]
    assert svc.stats.blocks_resent == 2


def test_terrain_report_progress_and_check_are_logged(mulhacen_dem):
    lines: list[str] = []
    ep, wire = endpoint(255)
    svc = TerrainService.from_terrain(mulhacen_dem, log=lines.append)
    svc.handle(mavlink.MAVLink_terrain_report_message(370280000, -33220000, 100, 2506.0, 40.0, 56, 0))
    svc.handle(mavlink.MAVLink_terrain_report_message(370280000, -33220000, 100, 2506.0, 40.0, 0, 56))
    assert "56 blocks pending, 0 loaded" in lines[-2] and "0 blocks pending, 56 loaded" in lines[-1]
    svc.check(ep, *MULHACEN)
    (chk,) = wire.messages()
    assert chk.get_type() == "TERRAIN_CHECK" and (chk.lat, chk.lon) == (370533000, -33117000)
    ours = svc.grid_height_m(*MULHACEN, 100)
    svc.handle(mavlink.MAVLink_terrain_report_message(chk.lat, chk.lon, 100, ours + 3.0, 0.0, 0, 56))
    assert "difference +3.0 m" in lines[-1]
    # the answer is about the point asked, not the ground under the vehicle
    assert [r.terrain_height_m for r in svc.stats.checks] == [pytest.approx(ours + 3.0, abs=1e-3)]
    assert svc.last_report.lat_deg == pytest.approx(37.028) and len(svc.stats.reports) == 2


def test_corner_not_on_ardupilots_grid_is_served_from_the_corner():
    """A corner pre-4.1 firmware would send (start-latitude longitude scale) is not an aligned grid."""
    b = GridBlock.at(37, -4, 40, 21, 100)
    assert GridBlock.from_corner(b.lat_e7, b.lon_e7, 100) == b
    odd = GridBlock.from_corner(b.lat_e7, b.lon_e7 + 5000, 100)
    assert not odd.aligned
    lat, lon = odd.point_latlon(0, 0)
    assert (round(float(lat) * 1e7), round(float(lon) * 1e7)) == (odd.lat_e7, odd.lon_e7)


def test_vertical_datums():
    assert "unchanged" in egm96_heights(VerticalDatum.EGM96).note
    assert "under 2 m" in egm96_heights(VerticalDatum.ORTHOMETRIC).note
    with pytest.raises(VerticalDatumError, match="--vertical-datum"):
        egm96_heights(VerticalDatum.UNKNOWN)
    for datum in (VerticalDatum.WGS84_ELLIPSOID, VerticalDatum.EGM2008):
        if geoid_grid_available(VerticalDatum.EGM96) and geoid_grid_available(datum):
            conv = egm96_heights(datum)
            assert "converted" in conv.note
        else:
            with pytest.raises(VerticalDatumError, match="no geoid grid"):
                egm96_heights(datum)


def test_config_refuses_a_budget_that_cannot_carry_a_block():
    with pytest.raises(ConfigurationError):
        TerrainServiceConfig(budget_bytes_per_s=0.0)
    with pytest.raises(ConfigurationError):
        TerrainServiceConfig(burst_bytes=10)


def test_the_autopilot_model_interpolates_what_grid_heights_predicts(mulhacen_dem):
    """Served over the wire into the AP_Terrain model, the grid gives at any point the height
    ``grid_heights_m`` predicts (the function ``plan --frame terrain`` relies on)."""
    from terrafollow.link.emulator.ap_terrain import ApTerrain
    from terrafollow.terrain.ap_grid import grid_heights_m
    from terrafollow.terrain.egm96 import ardupilot_sampler

    gcs, gcs_wire = endpoint(255)
    ap, _ = endpoint(1)
    svc = TerrainService.from_terrain(mulhacen_dem, TerrainServiceConfig(budget_bytes_per_s=1e6, burst_bytes=10**5),
                                      log=lambda _: None)
    apt = ApTerrain(100)
    for msg in apt.tick(0.0, *MULHACEN, ap.conn.mav):
        svc.handle(msg)
    svc.pump(gcs)
    for msg in gcs_wire.messages():
        apt.handle(msg, ap.conn.mav, *MULHACEN)
    block = grid_position(*MULHACEN, 100).block()
    rng = np.random.default_rng(1)
    lat0, lon0 = block.point_latlon(0, 0)
    lat1, lon1 = block.point_latlon(24, 28)
    lat = rng.uniform(lat0, lat1, 200)
    lon = rng.uniform(lon0, lon1, 200)
    expected, ok = grid_heights_m(ardupilot_sampler(mulhacen_dem)[0], lat, lon, 100)
    got = np.array([apt.height_amsl(a, b) for a, b in zip(lat, lon)], float)
    assert ok.all() and np.abs(got - expected).max() < 1e-6
    assert apt.statistics() == (0, 56)


def test_ridge_points_keep_the_terrain_frame_route_above_the_dem(mulhacen_dem, missions_dir):
    """Over the Mulhacen summit a 100 m grid cuts the ridge by tens of metres; with the extra points the
    route flown on ArduPilot's grid stays within the threshold of the wanted AGL over the DEM (or above
    it where the grid is above the DEM), and a finer grid needs fewer points."""
    from terrafollow.mission import load_mission
    from terrafollow.terrain.ap_grid import _densify, grid_heights_m, ridge_points
    from terrafollow.terrain.egm96 import ardupilot_sampler

    sample = ardupilot_sampler(mulhacen_dem)[0]
    m = load_mission(missions_dir / "mulhacen_mountain.kml")
    lat = np.array([w.lat_deg for w in m.waypoints])
    lon = np.array([w.lon_deg for w in m.waypoints])
    counts = {}
    for spacing in (30, 100):
        pts = ridge_points(sample, lat, lon, 40.0, spacing, threshold_m=3.0, step_m=5.0)
        counts[spacing] = sum(p.route_index is None for p in pts)
        s_lat, s_lon, s_along, _, vertices = _densify(lat, lon, 5.0)
        dem, _ = sample(s_lat, s_lon)
        grid, _ = grid_heights_m(sample, s_lat, s_lon, spacing)
        knots = {float(s_along[v]): 40.0 for v in vertices}
        knots.update({p.along_m: p.alt_terrain_m for p in pts})
        xs = np.array(sorted(knots))
        flown_agl = grid + np.interp(s_along, xs, [knots[x] for x in xs]) - dem
        plain_agl = grid + 40.0 - dem
        assert np.abs(flown_agl - 40.0 - np.maximum(grid - dem, 0.0)).max() <= 3.0 + 1e-6
        if spacing == 100:
            assert plain_agl.min() < 40.0 - 15.0          # the summit ridge is cut without them
    assert 0 < counts[30] < counts[100]


def test_terrain_frame_route_keeps_the_route_points_in_order_with_the_ridge_points(mulhacen_dem, missions_dir):
    from terrafollow.geodesy import path_length_m
    from terrafollow.mission import load_mission
    from terrafollow.terrain.ap_grid import ridge_points, terrain_frame_route
    from terrafollow.terrain.egm96 import ardupilot_sampler

    sample = ardupilot_sampler(mulhacen_dem)[0]
    m = load_mission(missions_dir / "mulhacen_mountain.kml")
    lat = np.array([w.lat_deg for w in m.waypoints])
    lon = np.array([w.lon_deg for w in m.waypoints])
    route = terrain_frame_route(sample, lat, lon, 40.0, 100, threshold_m=3.0)
    extra = ridge_points(sample, lat, lon, 40.0, 100, threshold_m=3.0)
    assert len(route) == len(lat) + sum(p.route_index is None for p in extra)
    assert [(p.lat_deg, p.lon_deg) for p in route if p.source.startswith("route")] == list(zip(lat, lon))
    assert path_length_m([p.lat_deg for p in route], [p.lon_deg for p in route]) == pytest.approx(m.length_m, abs=1.0)
    assert min(p.alt_terrain_m for p in route) == 40.0 and max(p.alt_terrain_m for p in route) > 60.0


def test_ap_terrain_model_asks_for_the_grids_sitl_asked_for_on_the_mulhacen_route(mulhacen_dem, missions_dir):
    """Flying the 6.19 km Mulhacen route at 10 m/s with TERRAIN_SPACING 100, the AP_Terrain model asks for
    17 grids, 952 blocks: what the ground-station script served ArduCopter SITL on the same route
    (../shared/data/sitl/README.md, mulhacen_ardupilot_native_*); each new grid is served within the
    bound of one request per 2 s (56 blocks) plus its bytes at 2880 B/s."""
    from terrafollow.geodesy import GEOD
    from terrafollow.link.emulator.ap_terrain import ApTerrain
    from terrafollow.mission import load_mission

    m = load_mission(missions_dir / "mulhacen_mountain.kml")
    lat = [w.lat_deg for w in m.waypoints]
    lon = [w.lon_deg for w in m.waypoints]
    clock = Clock()
    gcs, gcs_wire = endpoint(255)
    ap, ap_wire = endpoint(1)
    svc = TerrainService.from_terrain(mulhacen_dem, TerrainServiceConfig(budget_bytes_per_s=2880.0),
                                      log=lambda _: None, clock=clock)
    apt = ApTerrain(100)
    apt.home = (lat[0], lon[0])
    apt.set_mission(list(zip(lat, lon)))
    legs = [GEOD.inv(lon[i], lat[i], lon[i + 1], lat[i + 1]) for i in range(len(lat) - 1)]
    pending_since, stretches, most_queued, asked_at, latency = None, [], 0, None, []
    for leg, (az, _, length) in enumerate(legs):
        for d in np.arange(0.0, length, 10.0):           # one MSG_TERRAIN slot per second at 10 m/s
            lo, la, _ = GEOD.fwd(lon[leg], lat[leg], az, d)
            for msg in apt.tick(clock.t, la, lo, ap.conn.mav):
                ap.send(msg)
            pending = apt.statistics()[0]
            if pending and pending_since is None:
                pending_since = clock.t
            if not pending and pending_since is not None:
                stretches.append(clock.t - pending_since)
                pending_since = None
            for _ in range(100):
                for msg in ap_wire.messages():
                    if svc.handle(msg) and msg.get_type() == "TERRAIN_REQUEST":
                        asked_at = clock.t
                most_queued = max(most_queued, svc.queued_blocks)
                svc.pump(gcs)
                if asked_at is not None and svc.queued_blocks == 0:
                    latency.append(clock.t - asked_at)
                    asked_at = None
                for msg in gcs_wire.messages():
                    apt.handle(msg, ap.conn.mav, la, lo)
                clock.t += 0.01
    assert svc.stats.blocks_sent == 952 and svc.stats.blocks_resent == 0 and svc.stats.blocks_uncovered == 0
    assert apt.statistics()[0] == 0
    # every request (<= 56 blocks: 1.07 s of bytes at the budget) is served before the autopilot may send
    # the next one (2 s), so the autopilot, not the link, sets the pace
    assert most_queued <= 56 and len(latency) == svc.stats.requests
    assert max(latency) <= 56 * TERRAIN_DATA_FRAME_BYTES / 2880.0 + 0.02
    # the longest stretch with blocks pending is the mission prefetch before take-off (measured 27 s:
    # 11 grids at one request per 2 s, and re-requests of grids the 12-grid cache evicted meanwhile)
    assert max(stretches) <= 30.0


def test_signed_frames_are_counted_in_the_budget(mulhacen_dem):
    """With MAVLink 2 signing each TERRAIN_DATA is 13 bytes longer (68); the budget counts what is sent."""
    clock = Clock()
    ep, wire = endpoint(255)
    mav = ep.conn.mav
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 1
    mav.signing.timestamp = 1
    cfg = TerrainServiceConfig(budget_bytes_per_s=680.0, burst_bytes=136)
    svc = TerrainService.from_terrain(mulhacen_dem, cfg, log=lambda _: None, clock=clock)
    b = grid_position(*MULHACEN, 100).block()
    svc.handle(request(b.lat_e7, b.lon_e7, 100))
    sent = []
    while clock.t <= 1.0 + 1e-9:
        svc.pump(ep)
        sent += wire.messages()
        clock.t += 0.01
    sizes = [len(m.get_msgbuf()) for m in sent]
    # 68 bytes; 67 for gridbit 0 (MAVLink 2 drops the payload's trailing zero byte, gridbit is last on the wire)
    assert set(sizes) <= {TERRAIN_DATA_FRAME_BYTES + 12, TERRAIN_DATA_FRAME_BYTES + 13}
    assert sum(sizes) <= 136 + 680 * 1.0 and len(sent) == (136 + 680) // 68   # the burst, then 10 frames a second
