"""Terrain benchmark: bilinear throughput and scalar latency against SciPy and rasterio, and peak memory.

Run: ``.venv/bin/python benchmarks/bench_terrain.py`` (about a minute on 2 cores). Prints:

1. vectorized bilinear points/s of ``Terrain.heights_m`` vs ``scipy.interpolate.RegularGridInterpolator``
   (linear, on the whole array in memory) and rasterio's ``DatasetReader.sample`` (nearest cell, one
   point at a time) on the same points of the same file (``../shared/data/dem/N37W004.hgt`` if present,
   else a generated GeoTIFF), with the largest height difference to SciPy;
2. scalar latency of ``Terrain.height_m`` (cache warm) vs the same two, one point per call; the
   simulator's hot path ``heights_local_m`` for 1000 vehicles per call; ``max_height_m`` per point;
3. peak memory while querying every block of a generated 8000 x 8000 float32 tiled GeoTIFF (256 MB),
   measured in a fresh subprocess: peak RSS (VmHWM) minus RSS after a warm-up on a tiny raster
   (GDAL/PROJ initialisation is a fixed cost, printed separately), and tracemalloc's Python-heap peak;
   PASS if the growth stays under a quarter of the file size. The file is deleted afterwards.
"""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from affine import Affine
from pyproj import Transformer
from rasterio.windows import Window
from scipy.interpolate import RegularGridInterpolator

from terrafollow.geodesy import LocalFrame
from terrafollow.terrain import Terrain

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "dem" / "N37W004.hgt"
N_VECTOR = 200_000
N_SAMPLE = 5_000
N_SCALAR = 20_000
BIG_SIDE = 8000


def _north_up(west: float, north: float, xsize: float, ysize: float) -> Affine:
    """GDAL geotransform of a north-up grid whose top-left corner is (west, north)."""
    return Affine(xsize, 0.0, west, 0.0, -ysize, north)


def best_of(fn, repeats: int = 5) -> float:
    """Fastest wall time of ``repeats`` runs, seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def make_small(path: Path) -> None:
    """A 1201 x 1201 int16 GeoTIFF of smooth hills in EPSG:4326, for machines without the shared data."""
    y, x = np.mgrid[0:1201, 0:1201] / 1200.0
    z = (800 + 600 * np.sin(6 * x) * np.cos(4 * y) + 50 * np.sin(40 * x * y)).astype(np.int16)
    with rasterio.open(path, "w", driver="GTiff", width=1201, height=1201, count=1, dtype="int16",
                       crs="EPSG:4326", transform=_north_up(-4.0004166667, 38.0004166667, 1 / 1200, 1 / 1200),
                       nodata=-32768) as dst:
        dst.write(z, 1)


def bench_speed(path: Path) -> None:
    with rasterio.open(path) as ds:
        z = ds.read(1).astype(float)
        tr = ds.transform
        h, w = ds.shape
    rows_c = np.arange(h)
    cols_c = np.arange(w)
    lat_c = tr.f + (rows_c + 0.5) * tr.e          # descending
    lon_c = tr.c + (cols_c + 0.5) * tr.a
    rgi = RegularGridInterpolator((lat_c[::-1], lon_c), z[::-1], method="linear", bounds_error=True)

    rng = np.random.default_rng(42)
    lat = rng.uniform(lat_c[-1], lat_c[0], N_VECTOR)
    lon = rng.uniform(lon_c[0], lon_c[-1], N_VECTOR)
    pts = np.column_stack((lat, lon))

    with Terrain.open(path) as t, rasterio.open(path) as ds:
        t.heights_m(lat[:10], lon[:10])  # warm the cache
        ours, valid = t.heights_m(lat, lon, with_mask=True)   # the file may have voids: mask them
        ref = rgi(pts)
        diff = float(np.max(np.abs(ours[valid] - ref[valid])))
        t_ours = best_of(lambda: t.heights_m(lat, lon, with_mask=True))
        t_rgi = best_of(lambda: rgi(pts))
        xy = list(zip(lon[:N_SAMPLE], lat[:N_SAMPLE]))
        t_rio = best_of(lambda: list(ds.sample(xy, indexes=1)), repeats=3)

        print(f"file: {path} ({w} x {h} cells)")
        print("vectorized bilinear, points/s (higher is better):")
        print(f"  terrafollow Terrain.heights_m      {N_VECTOR / t_ours:14,.0f}")
        print(f"  scipy RegularGridInterpolator      {N_VECTOR / t_rgi:14,.0f}   ratio terrafollow/scipy    {t_rgi / t_ours:6.2f}")
        print(f"  rasterio DatasetReader.sample (nn) {N_SAMPLE / t_rio:14,.0f}   ratio terrafollow/rasterio {(t_rio / N_SAMPLE) / (t_ours / N_VECTOR):6.1f}")
        print(f"  max |terrafollow - scipy| = {diff:.2e} m over {int(valid.sum())} valid points "
              f"({int((~valid).sum())} next to voids masked; float32 block storage)")

        sl, so = float(lat[0]), float(lon[0])
        t.height_m(sl, so)
        one = np.array([[sl, so]])
        t_s_ours = best_of(lambda: [t.height_m(sl, so) for _ in range(N_SCALAR)], 3) / N_SCALAR
        t_s_rgi = best_of(lambda: [rgi(one) for _ in range(2000)], 3) / 2000
        t_s_rio = best_of(lambda: [next(ds.sample([(so, sl)], indexes=1)) for _ in range(2000)], 3) / 2000
        print("scalar query latency, microseconds per call (lower is better):")
        print(f"  terrafollow Terrain.height_m       {t_s_ours * 1e6:10.2f}")
        print(f"  scipy RegularGridInterpolator      {t_s_rgi * 1e6:10.2f}   ratio scipy/terrafollow    {t_s_rgi / t_s_ours:6.1f}")
        print(f"  rasterio DatasetReader.sample (nn) {t_s_rio * 1e6:10.2f}   ratio rasterio/terrafollow {t_s_rio / t_s_ours:6.1f}")
        print(f"  goal ~10 us per scalar query: {'PASS' if t_s_ours < 10e-6 else 'FAIL'}")

        frame = LocalFrame(float(np.mean(lat)), float(np.mean(lon)))
        east, north = frame.to_local(lat[:1000], lon[:1000])
        t.heights_local_m(frame, east, north, with_mask=True)
        t_local = best_of(lambda: t.heights_local_m(frame, east, north, with_mask=True), 20)
        tr_local = Transformer.from_crs(frame.crs, "EPSG:4326", always_xy=True)
        t_proj = best_of(lambda: tr_local.transform(east, north), 20)
        print("simulator hot path, Terrain.heights_local_m on 1000 vehicles per call:")
        print(f"  {t_local * 1e6:10.1f} us per call ({1000 / t_local:,.0f} points/s), of which pyproj's local-frame -> "
              f"raster CRS transform {t_proj * 1e6:.1f} us; 1000 vehicles x 5 Hz uses {5 * t_local * 100:.2f} % of one core")
        t_max = best_of(lambda: t.max_height_m(lat[:1000], lon[:1000], 50.0, with_mask=True), 3)
        print(f"conservative Terrain.max_height_m, radius 50 m: {t_max * 1e6 / 1000:.1f} us per point (1000 points per call)")


def make_big(path: Path) -> int:
    """Write a BIG_SIDE^2 float32 tiled uncompressed GeoTIFF (UTM) strip by strip; return its size, bytes."""
    profile = dict(driver="GTiff", width=BIG_SIDE, height=BIG_SIDE, count=1, dtype="float32", crs="EPSG:25830",
                   transform=_north_up(400000.0, 4120000.0, 2.0, 2.0), nodata=-9999.0, tiled=True,
                   blockxsize=256, blockysize=256, compress=None)
    cols = np.arange(BIG_SIDE) * 2.0
    with rasterio.open(path, "w", **profile) as dst:
        for r0 in range(0, BIG_SIDE, 512):
            rows = (np.arange(r0, min(BIG_SIDE, r0 + 512)) * 2.0)[:, None]
            z = (1000 + 300 * np.sin(cols / 1500.0) * np.cos(rows / 1100.0) + 0.01 * cols).astype(np.float32)
            dst.write(z, 1, window=Window(0, r0, BIG_SIDE, z.shape[0]))
    return path.stat().st_size


_CHILD = r"""
import json, sys
import numpy as np
from pyproj import Transformer
from terrafollow.geodesy import LocalFrame
from terrafollow.terrain import Terrain
path, small, cache, batches, trace = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1"
def status_kb(field):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(field + ":"))
def rss_kb():
    return status_kb("VmRSS")
import_kb = rss_kb()
tr = Transformer.from_crs("EPSG:25830", "EPSG:4326", always_xy=True)
with Terrain.open(small) as w:                # warm-up: GDAL drivers, PROJ database, NumPy buffers
    lon, lat = tr.transform(np.full(50_000, 400100.0), np.full(50_000, 4119900.0))
    w.heights_m(lat, lon)
base_kb = rss_kb()
if trace:
    import tracemalloc
    tracemalloc.start()
rng = np.random.default_rng(1)
n = 0
with Terrain.open(path, cache_bytes=cache) as t:
    for _ in range(batches):                  # 50 000 random points over the whole raster per batch
        x = rng.uniform(400001.0, 415999.0, 50_000)
        y = rng.uniform(4104001.0, 4119999.0, 50_000)
        lon, lat = tr.transform(x, y)
        n += t.heights_m(lat, lon).size
    for k in range(2000):                     # scalar queries
        t.height_m(float(lat[k]), float(lon[k]))
    cached = t.cache_nbytes
peak_py = tracemalloc.get_traced_memory()[1] if trace else 0
# VmHWM: peak RSS of this process image. (ru_maxrss would carry the parent's peak across fork+exec.)
peak_kb = status_kb("VmHWM")
print(json.dumps({"points": n, "import_kb": import_kb, "base_kb": base_kb, "peak_kb": peak_kb,
                  "tracemalloc_peak": peak_py, "cache_nbytes": cached}))
"""


def make_tiny(path: Path) -> None:
    """A 64 x 64 GeoTIFF in the big file's CRS, for warming up the libraries before measuring."""
    with rasterio.open(path, "w", driver="GTiff", width=64, height=64, count=1, dtype="float32", crs="EPSG:25830",
                       transform=_north_up(400000.0, 4120000.0, 2.0, 2.0), nodata=-9999.0) as dst:
        dst.write(np.ones((64, 64), np.float32), 1)


def run_child(path: Path, small: Path, cache: int, batches: int, trace: bool) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path), str(small), str(cache), str(batches), "1" if trace else "0"],
                         capture_output=True, text=True, check=False, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if out.returncode != 0:
        print(out.stderr)
        raise SystemExit("memory benchmark subprocess failed")
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_memory() -> None:
    cache = inspect.signature(Terrain.open).parameters["cache_bytes"].default  # what users get
    with tempfile.TemporaryDirectory(prefix="bench_terrain_") as tmp:
        path = Path(tmp) / "big_8000x8000_float32.tif"
        small = Path(tmp) / "tiny.tif"
        t0 = time.perf_counter()
        size = make_big(path)
        make_tiny(small)
        t_write = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = run_child(path, small, cache, batches=8, trace=False)
        t_query = time.perf_counter() - t0
        traced = run_child(path, small, cache, batches=2, trace=True)
    growth = (r["peak_kb"] - r["base_kb"]) * 1024
    since_import = (r["peak_kb"] - r["import_kb"]) * 1024
    goal = size / 4
    print(f"peak memory while querying a {size / 2**20:.0f} MB GeoTIFF ({BIG_SIDE} x {BIG_SIDE} float32, tiled 256; "
          f"written in {t_write:.1f} s, deleted afterwards), fresh subprocess, cache_bytes {cache >> 20} MB:")
    print(f"  {r['points']:,} random points over the whole raster (every block, re-read as the cache cycles)"
          f" + 2000 scalar queries in {t_query:.1f} s")
    print(f"  peak RSS growth after library warm-up      {growth / 2**20:8.1f} MB   <- goal")
    print(f"  peak RSS growth since imports (incl. GDAL/PROJ initialisation) {since_import / 2**20:8.1f} MB")
    print(f"  tracemalloc peak of the Python/NumPy heap  {traced['tracemalloc_peak'] / 2**20:8.1f} MB (separate run, 2 batches)")
    print(f"  block cache at the end                     {r['cache_nbytes'] / 2**20:8.1f} MB")
    print(f"  goal: peak RSS growth < file size / 4 = {goal / 2**20:.0f} MB: {'PASS' if growth < goal else 'FAIL'}")


def main() -> None:
    if SHARED.exists():
        bench_speed(SHARED)
    else:
        print(f"{SHARED} absent: using a generated 1201 x 1201 GeoTIFF")
        with tempfile.TemporaryDirectory(prefix="bench_terrain_") as tmp:
            p = Path(tmp) / "generated.tif"
            make_small(p)
            bench_speed(p)
    bench_memory()


if __name__ == "__main__":
    main()
