"""The compiled terrain sampler (``Terrain.compiled_ground``) against the reference (PROJ + NumPy bilinear).

The compiled simulation loop asks it for the ground at the look-ahead points and under the
vehicles, so its heights must be the reference's: bit for bit on the shared DEMs (geographic SRTM
mosaic with its seam and voids, a UTM GeoTIFF, an ESRI ASCII grid in NAD83 / UTM with voids, the
built-in DEM), NaN and not valid exactly where the reference has them (outside coverage, next to
no-data), the same errors, and PROJ itself where the kernels do not know the projection.
"""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.control import ControllerParams
from terrafollow.geodesy import LocalFrame
from terrafollow.mission import load_mission
from terrafollow.sim import compiled
from terrafollow.sim.simulator import SimulationError, simulate_batch
from terrafollow.terrain import Terrain, builtin_terrain

from conftest import shared_file


def _local_points(terrain: Terrain, frame: LocalFrame, n: int, seed: int, margin: float = 0.1):
    """n random local points over the DEM's bounds, widened by ``margin`` of them on each side."""
    w, s, e, north = terrain.bounds_wgs84
    rng = np.random.default_rng(seed)
    lat = rng.uniform(s - margin * (north - s), north + margin * (north - s), n)
    lon = rng.uniform(w - margin * (e - w), e + margin * (e - w), n)
    return frame.to_local(lat, lon)


def _assert_reference(terrain: Terrain, frame: LocalFrame, east, north) -> np.ndarray:
    heights, valid = terrain.compiled_ground(frame)(east, north)
    ref_heights, ref_valid = terrain.heights_local_m(frame, east, north, with_mask=True)
    np.testing.assert_array_equal(valid, ref_valid)
    np.testing.assert_array_equal(heights, ref_heights)  # bit for bit, NaN where not valid
    for k in range(0, np.size(east), max(1, np.size(east) // 25)):  # one vehicle's query, as the loop makes it
        one = terrain.compiled_ground(frame)(np.ravel(east)[k:k + 1], np.ravel(north)[k:k + 1])
        ref = terrain.local_ground(frame)(np.ravel(east)[k:k + 1], np.ravel(north)[k:k + 1])
        np.testing.assert_array_equal(one[0], ref[0])
        np.testing.assert_array_equal(one[1], ref[1])
    return valid


@pytest.mark.shared_data
@pytest.mark.parametrize("dem, crs", [(("N37W004.hgt", "N36W004.hgt"), None), (("N39W001.hgt",), None),
                                      (("srtm_bigtujunga30m_utm11.tif",), None), (("west_bijou_gully.asc",), "EPSG:26913")])
def test_compiled_heights_are_the_reference_heights_on_the_shared_dems(dem, crs) -> None:
    with Terrain.open([shared_file("dem", d) for d in dem], crs=crs) as terrain:
        w, s, e, n = terrain.bounds_wgs84
        frame = LocalFrame(s + 0.37 * (n - s), w + 0.61 * (e - w))
        # the kernels reproduce this PROJ's arithmetic for the frame -> DEM pipelines (else PROJ is kept)
        assert terrain.compiled_ground(frame).compiled_projection == (True,), "the projection kernels no longer match PROJ"
        valid = _assert_reference(terrain, frame, *_local_points(terrain, frame, 3000, seed=len(dem)))
        assert 0.1 < valid.mean() < 0.9  # points inside, outside, and (west_bijou: 72 % no-data) next to voids


def test_compiled_heights_are_the_reference_heights_on_the_builtin_dem() -> None:
    with builtin_terrain() as terrain:
        w, s, e, n = terrain.bounds_wgs84
        frame = LocalFrame((s + n) / 2, (w + e) / 2)
        assert terrain.compiled_ground(frame).compiled_projection == (True,)
        east, north = _local_points(terrain, frame, 20_000, seed=3)  # the threaded kernel (from 16 384 points)
        valid = _assert_reference(terrain, frame, east.reshape(100, 200), north.reshape(100, 200))  # any shape, as flush
        assert valid.shape == (100, 200) and 0.5 < valid.mean() < 0.95


@pytest.mark.shared_data
def test_voids_and_the_tile_seam_come_out_as_the_reference_has_them() -> None:
    """Around N37W004's void cells (some quads with a void corner, some with it at zero weight) and
    along the row the two SRTM tiles share, where the first tile's cells take priority."""
    with Terrain.open([shared_file("dem", "N37W004.hgt"), shared_file("dem", "N36W004.hgt")]) as terrain:
        tile = terrain._tiles[0]
        frame = LocalFrame(37.05, -3.35)
        offsets = np.linspace(-1.5, 1.5, 13)  # cells, through cell centres (zero weights) and between
        lon, lat = [], []
        for row, col in ((804, 560), (835, 542)):  # voids of N37W004 (no-data -32768)
            for dr in offsets:
                for dc in offsets:
                    x, y = tile.transform @ (col + 0.5 + dc, row + 0.5 + dr)
                    lon.append(x)
                    lat.append(y)
        seam_lon = np.linspace(-3.99, -3.01, 300)
        for dr in (-0.5, 0.0, 0.5):
            lon.extend(seam_lon)
            lat.extend(np.full(seam_lon.size, 37.0 + dr / 1200.0))
        east, north = frame.to_local(np.array(lat), np.array(lon))
        valid = _assert_reference(terrain, frame, east, north)
        assert not valid[:2 * offsets.size ** 2].all() and valid[:2 * offsets.size ** 2].any()
        assert valid[2 * offsets.size ** 2:].all()


@pytest.mark.parametrize("crs, origin, compiled_projection", [
    ("EPSG:3035", (3_400_000.0, 2_000_000.0), False),   # ETRS89 / LAEA Europe: PROJ gives its coordinates
    ("EPSG:25830", (720_000.0, 4_370_000.0), True),     # ETRS89 / UTM 30N, the Spanish national DEMs' CRS
    ("EPSG:23030", (720_000.0, 4_370_000.0), True),     # ED50 / UTM 30N (International 1924)
])
def test_dems_in_other_crss(tmp_path, crs, origin, compiled_projection) -> None:
    """A projection the kernels do not know keeps PROJ for that DEM's coordinates; the UTM ones they do."""
    import rasterio
    from rasterio.transform import from_origin

    path = tmp_path / "dem.tif"
    yy, xx = np.mgrid[0:120, 0:150]
    z = (300.0 + 20.0 * np.sin(xx / 9.0) + 0.7 * yy).astype("float32")
    z[40, 70] = -9999.0
    with rasterio.open(path, "w", driver="GTiff", height=120, width=150, count=1, dtype="float32", nodata=-9999.0,
                       crs=crs, transform=from_origin(*origin, 25.0, 25.0)) as ds:
        ds.write(z, 1)
    with Terrain.open(path) as terrain:
        w, s, e, n = terrain.bounds_wgs84
        frame = LocalFrame((s + n) / 2, (w + e) / 2)
        assert terrain.compiled_ground(frame).compiled_projection == (compiled_projection,)
        valid = _assert_reference(terrain, frame, *_local_points(terrain, frame, 1500, seed=5))
        assert 0.3 < valid.mean() < 0.9


@pytest.mark.shared_data
def test_the_block_table_stays_within_the_cache_bound() -> None:
    """A 1 MiB cache: the SRTM tile is read in 128-cell blocks, points all over it need more of them
    than the bound holds, so the table starts again; heights stay the reference's."""
    with Terrain.open(shared_file("dem", "N39W001.hgt"), cache_bytes=1 << 20) as terrain:
        frame = LocalFrame(39.43, -0.57)
        ground = terrain.compiled_ground(frame)
        for seed in range(3):
            _assert_reference(terrain, frame, *_local_points(terrain, frame, 1000, seed=seed, margin=0.0))
            assert ground._blocks.buf.nbytes <= 1 << 20 and len(ground._blocks.entries) >= 1


def test_errors_are_the_reference_errors() -> None:
    with builtin_terrain() as terrain:
        frame = LocalFrame(36.59, -84.25)
        ground = terrain.compiled_ground(frame)
        east = np.array([0.0, np.nan, 5.0])
        with pytest.raises(ValueError, match="point 1: east") as got:
            ground(east, np.zeros(3))
        with pytest.raises(ValueError) as ref:
            terrain.heights_local_m(frame, east, np.zeros(3))
        assert str(got.value) == str(ref.value)
        heights, valid = ground(np.array([0.0, 2e5]), np.array([0.0, 0.0]))  # 200 km away: outside
        assert valid.tolist() == [True, False] and np.isnan(heights[1])


def test_a_vehicle_leaving_the_dem_in_flight_is_the_same_error_in_both_loops(tmp_path, monkeypatch) -> None:
    """The route is on the DEM, the vehicle starts at 15 m/s towards its edge 30 m away: the compiled
    loop names the vehicle, the time and the point as the Python loop does."""
    import rasterio
    from rasterio.transform import from_origin

    path = tmp_path / "small.tif"
    with rasterio.open(path, "w", driver="GTiff", height=60, width=60, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(10.0, 45.012, 0.0002, 0.0002)) as ds:
        ds.write(np.full((60, 60), 200.0, dtype="float32"), 1)
    route = tmp_path / "edge.csv"
    route.write_text("lat,lon\n45.0015,10.0114\n45.0105,10.0114\n")  # 30 m from the east edge (10.012)
    messages = []
    for python_loop in (False, True):
        if python_loop:
            monkeypatch.setattr(compiled, "supports", lambda ctrl, veh: False)
        with Terrain.open(path) as terrain, pytest.raises(SimulationError, match="vehicle 0 at t=") as err:
            simulate_batch(terrain, load_mission(route), ControllerParams(target_agl_m=30.0), start_velocity_mps=(15.0, 0.0, 0.0))
        messages.append(str(err.value))
    assert messages[0] == messages[1]
