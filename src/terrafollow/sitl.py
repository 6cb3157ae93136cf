"""Real ArduCopter SITL as a vehicle for tests, benchmarks and experiments.

:class:`Sitl` starts ArduPilot's own flight code (``arducopter``, built ``--board sitl``) in a
working directory of its own, on an instance whose MAVLink ports no other run holds, with the home
a flight needs (the route's start at the DEM's ground there: SITL's ground is flat at home unless it
has terrain data), the battery enlarged and any parameters given; it keeps the DataFlash log, whose
``SIM`` message is the simulator's true state. It knows nothing of terrafollow's flight code: a
test or experiment runs ``terrafollow fly --connect`` :attr:`Sitl.connect` against it.

Where to find the binary: ``TERRAFOLLOW_SITL`` (a folder holding ``arducopter`` and ``copter.parm``),
else ``../shared/sitl`` beside the repository (:func:`find_sitl`).
"""

from __future__ import annotations

import fcntl
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from terrafollow.errors import ConfigurationError

BIG_BATTERY = {"SIM_BATT_CAP_AH": 30.0, "BATT_CAPACITY": 30000.0}  # as the shared recordings: ~5 h, not ~5 min
MAX_INSTANCES = 32


def find_sitl() -> Path | None:
    """The folder with ``arducopter`` and ``copter.parm``: ``$TERRAFOLLOW_SITL``, else ``../shared/sitl``
    beside this checkout; None where there is none (a user's fresh clone)."""
    env = os.environ.get("TERRAFOLLOW_SITL")
    candidates = [Path(env)] if env else [Path(__file__).resolve().parents[3] / "shared" / "sitl"]
    for folder in candidates:
        if (folder / "arducopter").is_file() and (folder / "copter.parm").is_file():
            return folder
    return None


@dataclass(frozen=True)
class SitlConfig:
    """How to start one SITL vehicle.

    home: (lat_deg, lon_deg, alt_amsl_m, heading_deg): where it boots; SITL's ground is flat at
        ``alt_amsl_m`` except where its terrain database has data.
    speedup: simulated seconds per wall second (``fly --speedup`` must be given the same).
    params: parameters (ArduPilot names and units) over ``copter.parm`` and :data:`BIG_BATTERY`.
    terrain_dir: a folder of ArduPilot terrain ``.DAT`` files copied into SITL's ``terrain/``.
    folder: the SITL folder (default :func:`find_sitl`); workdir: where SITL writes eeprom.bin,
        logs/ and terrain/ (default a fresh temporary directory, kept after the run).
    """

    home: tuple[float, float, float, float]
    speedup: float = 1.0
    params: dict[str, float] = field(default_factory=dict)
    model: str = "+"
    terrain_dir: Path | None = None
    folder: Path | None = None
    workdir: Path | None = None

    def __post_init__(self) -> None:
        lat, lon, alt, heading = self.home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 < alt < 9000 and 0 <= heading < 360):
            raise ConfigurationError(f"SITL home {self.home!r} is not lat, lon, alt AMSL m, heading deg")
        if not 0 < self.speedup <= 100:
            raise ConfigurationError(f"SITL speedup must be in (0, 100], got {self.speedup!r}")


class Sitl:
    """One running ArduCopter SITL (a context manager: stops it on exit).

    ``connect``: the pymavlink URL of its first serial port (TCP); ``workdir``; ``dataflash``: the
    DataFlash log it wrote (after exit, or while running: the newest ``logs/*.BIN``).
    """

    def __init__(self, config: SitlConfig) -> None:
        self.config = config
        folder = config.folder or find_sitl()
        if folder is None:
            raise ConfigurationError("no ArduCopter SITL: set TERRAFOLLOW_SITL to a folder holding arducopter "
                                     "and copter.parm, or put it in ../shared/sitl")
        self.folder = Path(folder)
        self.workdir = Path(config.workdir) if config.workdir else Path(tempfile.mkdtemp(prefix="terrafollow-sitl-"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.instance, self._lock = _claim_instance()
        self.port = 5760 + 10 * self.instance
        self.connect = f"tcp:127.0.0.1:{self.port}"
        self.process: subprocess.Popen | None = None

    def __enter__(self) -> Sitl:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        cfg = self.config
        params = {**BIG_BATTERY, **cfg.params}
        extra = self.workdir / "terrafollow.parm"
        extra.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
        if cfg.terrain_dir is not None:
            shutil.copytree(cfg.terrain_dir, self.workdir / "terrain", dirs_exist_ok=True, copy_function=_copy_sparse)
        lat, lon, alt, heading = cfg.home
        cmd = [str(self.folder / "arducopter"), "--model", cfg.model, "--speedup", f"{cfg.speedup:g}",
               "--defaults", f"{self.folder / 'copter.parm'},{extra}", "-I", str(self.instance), "-w",
               "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{heading:g}"]
        self._out = (self.workdir / "arducopter.out").open("wb")
        self.process = subprocess.Popen(cmd, cwd=self.workdir, stdout=self._out, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True)
        self._wait_listening(20.0)

    def _wait_listening(self, timeout_s: float) -> None:
        """SITL listens on its first serial port once booted; a probe connection would take that port, so
        wait for its own line in the output instead."""
        end = time.monotonic() + timeout_s
        marker = f"SERIAL0 on TCP port {self.port}".encode()
        while time.monotonic() < end:
            if self.process.poll() is not None:
                raise ConfigurationError(f"SITL exited with code {self.process.returncode} at start: "
                                         f"{(self.workdir / 'arducopter.out').read_text(errors='replace')[-500:]}")
            if marker in (self.workdir / "arducopter.out").read_bytes():
                return
            time.sleep(0.05)
        self.stop()
        raise ConfigurationError(f"SITL did not open TCP port {self.port} within {timeout_s:g} s")

    def stop(self) -> None:
        """Stop SITL (SIGTERM, then SIGKILL) and release its instance; the work directory stays."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        if self.process is not None:
            self._out.close()
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    @property
    def dataflash(self) -> Path | None:
        """The newest DataFlash log SITL wrote (``logs/*.BIN``), None before it wrote one."""
        logs = sorted((self.workdir / "logs").glob("*.BIN"), key=lambda p: p.stat().st_mtime)
        return logs[-1] if logs else None


def _copy_sparse(src: str, dst: str) -> str:
    """Copy a file keeping its holes: a degree file of a fine TERRAIN_SPACING is mostly holes (the grid offsets
    of a 2 km world at 5 m reach 1.2 GB into it), which a plain copy would write out in full."""
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        size = os.fstat(fin.fileno()).st_size
        pos = 0
        while pos < size:
            try:
                start = os.lseek(fin.fileno(), pos, os.SEEK_DATA)
            except OSError:   # no data beyond pos
                break
            end = os.lseek(fin.fileno(), start, os.SEEK_HOLE)
            os.lseek(fin.fileno(), start, os.SEEK_SET)
            fout.seek(start)
            fout.write(fin.read(end - start))
            pos = end
        fout.truncate(size)
    shutil.copystat(src, dst)
    return dst


def _claim_instance():
    """A SITL instance number whose ports are free, held by a lock file until released, so that parallel
    runs (tests, benchmarks, other users of this machine) never share ports."""
    lock_dir = Path(tempfile.gettempdir()) / "terrafollow-sitl-locks"
    lock_dir.mkdir(exist_ok=True)
    for instance in range(MAX_INSTANCES):
        fh = (lock_dir / f"instance-{instance}.lock").open("w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        if all(_port_free(5760 + 10 * instance + k) for k in (0, 2, 3)) and _udp_free(5501 + 10 * instance):
            return instance, fh
        fh.close()
    raise ConfigurationError(f"no free SITL instance among the first {MAX_INSTANCES}")


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def sitl_world(dem: str | Path, spacing_m: int, mission: str | Path, out: str | Path, *, margin_m: float = 400.0,
               vertical_datum: str | None = None) -> tuple[Path, Path]:
    """A DEM as SITL's world around a route: its terrain files at TERRAIN_SPACING ``spacing_m`` (``out/terrain``,
    for :class:`SitlConfig` ``terrain_dir``) and the surface SITL flies over (``out/world_sitl.tif``): AP_Terrain's
    bilinear over the files' whole-metre grid heights at 1 m cells of the DEM's projected CRS, ``margin_m`` / 2
    around the route's box. SITL's ground, its rangefinder and a true AGL against SIM are that surface, not the
    DEM: the truth to take (``replay.truth``) and the world to simulate (``simulate --world``)."""
    import numpy as np
    from pyproj import Transformer
    from rasterio.transform import from_origin

    from terrafollow.mission import load_mission
    from terrafollow.terrain import Terrain
    from terrafollow.terrain.ap_export import export_terrain, grids_along_route
    from terrafollow.terrain.ap_grid import grid_heights_m
    from terrafollow.terrain.egm96 import ardupilot_sampler
    from terrafollow.terrain.variants import Raster, read_raster

    out = Path(out)
    terrain_dir, world = out / "terrain", out / "world_sitl.tif"
    m = load_mission(mission)
    crs = read_raster(dem).crs
    to_crs = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    xs, ys = to_crs.transform(np.asarray(m.lon_deg), np.asarray(m.lat_deg))
    west, east = math.floor(min(xs) - margin_m / 2), math.ceil(max(xs) + margin_m / 2)
    south, north = math.floor(min(ys) - margin_m / 2), math.ceil(max(ys) + margin_m / 2)
    e, n = np.meshgrid(np.arange(west, east) + 0.5, np.arange(north, south, -1.0) - 0.5)
    lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(e.ravel(), n.ravel())
    with Terrain.open([str(dem)], vertical_datum=vertical_datum) as t:
        sample, _ = ardupilot_sampler(t)
        export_terrain(sample, grids_along_route(m.lat_deg, m.lon_deg, margin_m, spacing_m), spacing_m, terrain_dir)
        h, ok = grid_heights_m(sample, np.asarray(lat), np.asarray(lon), spacing_m)
    heights = np.where(ok, h, np.nan).reshape(e.shape).astype(np.float32)
    Raster(heights, from_origin(west, north, 1.0, 1.0), crs,
           f"{Path(dem).name} as AP_Terrain at TERRAIN_SPACING {spacing_m}").write(world)
    return terrain_dir, world


def home_at_route_start(terrain, mission) -> tuple[float, float, float, float]:
    """SITL's home for ``mission``: its first waypoint at the DEM's ground height there, heading 0."""
    lat, lon = float(mission.lat_deg[0]), float(mission.lon_deg[0])
    return lat, lon, float(terrain.height_m(lat, lon)), 0.0


@dataclass(frozen=True)
class SitlFlight:
    """One ``terrafollow fly`` run against SITL: its exit code, what it printed, its files (log CSV,
    settings JSON, .tlog, the autopilot's DataFlash log with SIM) and the wall time it took, s."""

    exit_code: int
    output: str
    log: Path
    settings: Path
    tlog: Path
    dataflash: Path | None
    workdir: Path
    wall_s: float

    @property
    def clock_rate(self) -> float | None:
        """SITL's vehicle s per wall s over the flight as ``fly`` measured it (fly.json), None if not recorded:
        below the speed-up asked, SITL fell behind (a loaded machine) and the flight's timing is stretched."""
        import json

        try:
            return json.loads(self.settings.read_text()).get("vehicle_clock_rate")
        except (OSError, ValueError):
            return None


@dataclass(frozen=True)
class GnssWander:
    """A GNSS receiver's horizontal position error on SITL, whose build here (ArduPilot, July 2025) has none to
    set: its SIM_GPS1_* give a glitch, velocity noise and a vertical sine, and the horizontal wander parameter
    (SIM_GPS1_HNSE) came later. A first-order Gauss-Markov process per axis (``std_m`` 1-sigma, correlation
    time ``tc_s``, as ``VehicleParams.gnss_noise_*`` models it) set as SIM_GPS1_GLTCH_X/Y (degrees) from a
    ground-station link every ``step_s`` of vehicle time: :meth:`boot_params` at boot (the process starts
    stationary), :meth:`during` for :func:`fly_on_sitl` while ``fly`` flies. The receiver's error is then in
    DataFlash GPS against SIM, the autopilot's in POS and GLOBAL_POSITION_INT."""

    std_m: float
    tc_s: float
    step_s: float = 0.5
    seed: int = 0

    def _degrees(self, lat_deg: float) -> tuple[float, float]:
        """Degrees of latitude and of longitude per metre at ``lat_deg``."""
        per_m = 1.0 / 111_320.0
        return per_m, per_m / math.cos(math.radians(lat_deg))

    def _start(self):
        import numpy as np

        rng = np.random.default_rng(self.seed)
        return rng, rng.normal(0.0, self.std_m, 2)

    def boot_params(self, lat_deg: float) -> dict[str, float]:
        """SIM_GPS1_GLTCH_X/Y of the process's first (stationary) draw, to boot SITL with."""
        _, (north, east) = self._start()
        dlat, dlon = self._degrees(lat_deg)
        return {"SIM_GPS1_GLTCH_X": north * dlat, "SIM_GPS1_GLTCH_Y": east * dlon}

    def during(self, sitl: Sitl, proc: subprocess.Popen) -> None:
        """Step the process and send it to SITL until ``proc`` (fly) exits; paced on the wall clock at SITL's
        speed-up, PARAM_SET without waiting for the echo."""
        from pymavlink import mavutil

        rng, offset = self._start()
        dlat, dlon = self._degrees(sitl.config.home[0])
        decay = math.exp(-self.step_s / self.tc_s)
        kick = self.std_m * math.sqrt(1.0 - decay * decay)
        gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.port + 2}", source_system=251)
        gcs.wait_heartbeat(timeout=30)
        wall_step = self.step_s / sitl.config.speedup
        next_s = time.monotonic()
        try:
            while proc.poll() is None:
                while gcs.recv_msg() is not None:   # the echoes: read, or the link's buffer fills
                    pass
                offset = decay * offset + kick * rng.standard_normal(2)
                for name, value in (("SIM_GPS1_GLTCH_X", offset[0] * dlat), ("SIM_GPS1_GLTCH_Y", offset[1] * dlon)):
                    gcs.mav.param_set_send(gcs.target_system, gcs.target_component, name.encode(), value,
                                           mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                next_s += wall_step
                time.sleep(max(0.0, next_s - time.monotonic()))
        finally:
            gcs.close()


class ParamInFlight:
    """A ``during`` for :func:`fly_on_sitl`: once fly's log ``log`` has ``row`` rows (0.2 s each), PARAM_SET
    ``name`` to ``value`` from a second ground station on SITL's serial 2 (port + 2), as a fault or the weather
    comes in flight, until the autopilot confirms it; ``set_row`` is the log's rows then."""

    def __init__(self, log: Path, row: int, name: str, value: float) -> None:
        self.log, self.row, self.name, self.value = Path(log), int(row), name, float(value)
        self.set_row: int | None = None

    def _rows(self) -> int:
        try:
            return self.log.read_text().count("\n") - 1
        except FileNotFoundError:
            return 0

    def __call__(self, sitl: Sitl, proc: subprocess.Popen) -> None:
        from pymavlink import mavutil

        while self._rows() < self.row and proc.poll() is None:
            time.sleep(0.02)
        gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.port + 2}", source_system=250)
        try:
            gcs.wait_heartbeat(timeout=10)
            for _ in range(5):
                gcs.mav.param_set_send(gcs.target_system, gcs.target_component, self.name.encode(), self.value,
                                       mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                ack = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
                if ack is not None and ack.param_id.startswith(self.name) and abs(ack.param_value - self.value) < 1e-6:
                    break
            self.set_row = self._rows()
        finally:
            gcs.close()


def fly_on_sitl(dem: Sequence[str | Path], mission: str | Path, out: str | Path, fly_args: Sequence[str] = (), *,
                speedup: float = 1.0, params: dict[str, float] | None = None,
                home: tuple[float, float, float, float] | None = None, terrain_dir: Path | None = None,
                timeout_s: float = 1800.0, during: Callable[[Sitl, subprocess.Popen], None] | None = None,
                link: Callable[[Sitl], str] | None = None) -> SitlFlight:
    """Boot SITL at ``home`` (default: the route's start on the DEM) and fly ``mission`` on it with
    ``terrafollow fly --takeoff`` (a subprocess, as a user runs it) plus ``fly_args``; files under ``out``.

    ``during(sitl, process)``, if given, runs while ``fly`` flies (a pilot's mode change, a link cut);
    ``link(sitl)``, if given, is the connection URL ``fly`` uses instead of SITL's own (a proxy);
    ``timeout_s`` bounds the wall time (the flight is killed, exit code -9)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if home is None:
        from terrafollow.mission import load_mission
        from terrafollow.terrain import Terrain

        with Terrain.open([str(d) for d in dem]) as terrain:
            home = home_at_route_start(terrain, load_mission(mission))
    log = out / "fly.csv"
    config = SitlConfig(home=home, speedup=speedup, params=dict(params or {}), terrain_dir=terrain_dir,
                        workdir=out / "sitl")
    with Sitl(config) as sitl:
        cmd = [sys.executable, "-m", "terrafollow.cli.main", "fly", "--connect", link(sitl) if link else sitl.connect,
               "--dem", *map(str, dem), "--mission", str(mission), "--takeoff", "--log", str(log),
               "--speedup", f"{speedup:g}", *fly_args]
        start = time.monotonic()
        with (out / "fly.out").open("w") as fh:
            proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            try:
                if during is not None:
                    during(sitl, proc)
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        wall = time.monotonic() - start
    return SitlFlight(exit_code=proc.returncode, output=(out / "fly.out").read_text(), log=log,
                      settings=log.with_suffix(".json"), tlog=log.with_suffix(".tlog"), dataflash=sitl.dataflash,
                      workdir=sitl.workdir, wall_s=wall)
