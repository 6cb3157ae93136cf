"""Soak test of ``terrafollow fly`` against ``terrafollow emulate`` on a bad link (issue 13 item 3).

One hour of vehicle time (sped up), laps of a 1.5 km square over the built-in Jacksboro DEM (a
ridge on one side: the controller stops horizontally to climb there), 40 m AGL at 8 m/s, with 5 %
of messages lost each way, 100 ms of delay and a 3 s link drop every 10 minutes. ``fly`` runs as
its own process (the CLI, as on a companion computer), the emulator in this one. Passes when:

- ``fly`` ends only by its ``--max-time`` (exit 13 "time limit"), never by a crash, a lost link or
  another safety stop;
- the true height above the DEM never goes below the 10 m minimum clearance (no ground contact);
- the log is complete: one parseable row per control tick ``fly`` ran (the count it prints), times
  strictly increasing, covering the flight (a tick the loop overran is skipped, not logged: those
  gaps are counted with the loop timing);

and prints the loop-timing statistics (how late each 200 ms tick started, how long its work took).

    .venv/bin/python benchmarks/soak_fly.py                      # 3600 vehicle s at --speedup 15 (~4 min)
    .venv/bin/python benchmarks/soak_fly.py --vehicle-time 300   # a short variant
"""

from __future__ import annotations

import argparse
import csv
import math
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrafollow.geodesy import LocalFrame
from terrafollow.link.emulator import Emulator, EmulatorConfig, Faults
from terrafollow.sim.log import FlightLog
from terrafollow.terrain import builtin_terrain

ORIGIN = (36.56, -84.36)   # SW corner of the square, on the Jacksboro DEM
SIDE_M = 1500.0
AGL_M = 40.0
SPEED_MPS = 8.0
MIN_CLEARANCE_M = 10.0
PERIOD_S = 0.2


@dataclass(frozen=True)
class SoakResult:
    """What a soak flight showed; times are vehicle seconds unless ``_wall``."""

    vehicle_s: float
    wall_s: float
    exit_code: int
    reason: str
    rows: int
    ticks: int
    log_span_s: float
    max_row_gap_s: float
    hold_rows: int
    link_drops: int
    min_true_agl_m: float
    late_ms: tuple[float, float, float, float]   # mean, p50, p99, max (wall ms)
    work_ms: tuple[float, float, float]          # mean, p99, max (wall ms)
    overruns: int
    distance_m: float

    @property
    def passed(self) -> bool:
        return (self.exit_code == 13 and "time limit" in self.reason and self.min_true_agl_m >= MIN_CLEARANCE_M
                and self.rows == self.ticks > 0 and self.log_span_s >= self.vehicle_s)

    def lines(self) -> list[str]:
        return [
            f"soak: {self.vehicle_s:.0f} vehicle s in {self.wall_s:.0f} wall s; exit {self.exit_code}: {self.reason}",
            f"  flown {self.distance_m / 1000:.1f} km; log {self.rows} rows for {self.ticks} control ticks over "
            f"{self.log_span_s:.0f} s, largest gap {self.max_row_gap_s:.2f} s, {self.hold_rows} hold rows (stale telemetry), "
            f"{self.link_drops} link drops",
            f"  minimum true height above the DEM {self.min_true_agl_m:.1f} m (clearance {MIN_CLEARANCE_M:g} m)",
            "  loop: tick start late mean {:.2f} ms, p50 {:.2f}, p99 {:.2f}, max {:.1f} ms; ".format(*self.late_ms)
            + "work mean {:.2f} ms, p99 {:.2f}, max {:.1f} ms; {} overruns".format(*self.work_ms, self.overruns),
            f"  verdict: {'PASS' if self.passed else 'FAIL'}",
        ]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_mission(path: Path, frame: LocalFrame, laps: int) -> Path:
    """QGC WPL of ``laps`` laps of the square, heights 40 m above terrain (frame 10)."""
    corners = [(0.0, 0.0), (SIDE_M, 0.0), (SIDE_M, SIDE_M), (0.0, SIDE_M)]
    pts = corners * laps + [corners[0]]
    lat, lon = frame.to_geodetic([p[0] for p in pts], [p[1] for p in pts])
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat[0]:.8f}\t{lon[0]:.8f}\t0\t1"]
    lines += [f"{i}\t0\t10\t16\t0\t0\t0\t0\t{a:.8f}\t{b:.8f}\t{AGL_M:g}\t1" for i, (a, b) in enumerate(zip(lat, lon), 1)]
    path.write_text("\n".join(lines) + "\n")
    return path


def soak(vehicle_s: float = 3600.0, speedup: float = 15.0, drop_every_s: float = 600.0, drop_for_s: float = 3.0,
         loss: float = 0.05, delay_s: float = 0.1, out_dir: Path | None = None, seed: int = 1) -> SoakResult:
    """Fly ``vehicle_s`` of laps on a lossy link; see the module docstring."""
    out_dir = Path(out_dir or tempfile.mkdtemp(prefix="soak-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    frame = LocalFrame(*ORIGIN)
    laps = math.ceil(1.3 * vehicle_s * SPEED_MPS / (4 * SIDE_M))
    mission = write_mission(out_dir / "laps.waypoints", frame, laps)
    log, tlog, stdout = out_dir / "fly.csv", out_dir / "fly.tlog", out_dir / "fly.out"
    terrain = builtin_terrain()
    port = _free_port()
    faults = Faults(loss_fraction=loss, delay_s=delay_s, link_drop_at_s=drop_every_s, link_drop_for_s=drop_for_s,
                    link_drop_every_s=drop_every_s, seed=seed)
    # the soak is about the link, not endurance: a battery for the hour (the default 5 Ah lasts ~8 min)
    cfg = EmulatorConfig(listen=f"tcpin:127.0.0.1:{port}", home_lat_deg=ORIGIN[0], home_lon_deg=ORIGIN[1],
                         home_alt_m=terrain.height_m(*ORIGIN), speedup=speedup, airborne_agl_m=AGL_M, faults=faults,
                         params={"BATT_CAPACITY": 60000.0})
    cmd = [sys.executable, "-c", "import sys; from terrafollow.cli.main import main; sys.exit(main(sys.argv[1:]))",
           "fly", "--connect", f"tcp:127.0.0.1:{port}", "--dem", "builtin", "--mission", str(mission),
           "--agl", f"{AGL_M:g}", "--speed", f"{SPEED_MPS:g}", "--speedup", f"{speedup:g}",
           "--min-clearance", f"{MIN_CLEARANCE_M:g}", "--max-time", f"{vehicle_s:g}",
           "--log", str(log), "--tlog", str(tlog)]
    wall0 = time.monotonic()
    with Emulator(cfg, ground=terrain.height_m) as emu, stdout.open("w") as out:
        code = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, timeout=3.0 * vehicle_s / speedup + 120).returncode
        truth = list(emu.truth)
        flown_s = min(emu.mission_time_s or 0.0, vehicle_s)
        drops = max(math.ceil(flown_s / drop_every_s) - 1, 0)  # the windows at k x drop_every_s < flown_s
    wall = time.monotonic() - wall0
    text = stdout.read_text()
    reason = next((line.split(": ", 2)[-1] for line in text.splitlines() if line.startswith("terrafollow fly: exit")),
                  f"no exit line (fly printed: {text[-300:]!r})")
    ticks = next((int(line.split("control loop: ")[1].split()[0]) for line in text.splitlines()
                  if "control loop: " in line), -1)
    flown = FlightLog.read_csv(log)
    with log.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    late = np.array([float(r["loop_late_s"]) for r in rows]) * 1e3
    work = np.array([float(r["loop_work_s"]) for r in rows]) * 1e3
    states = [r["state"] for r in rows]
    agl = np.array([s.alt_m - s.ground_m for s in truth if s.armed])
    east, north = flown.east_m, flown.north_m
    gaps = np.diff(flown.t_s)
    return SoakResult(
        vehicle_s=vehicle_s, wall_s=wall, exit_code=code, reason=reason, rows=len(rows), ticks=ticks,
        log_span_s=float(flown.t_s[-1] - flown.t_s[0]) if len(rows) else 0.0,
        max_row_gap_s=float(gaps.max()) if gaps.size else math.inf, hold_rows=states.count("hold"), link_drops=drops,
        min_true_agl_m=float(agl.min()) if agl.size else math.nan,
        late_ms=(float(late.mean()), float(np.percentile(late, 50)), float(np.percentile(late, 99)), float(late.max())),
        work_ms=(float(work.mean()), float(np.percentile(work, 99)), float(work.max())),
        overruns=int(np.sum(gaps > 1.5 * PERIOD_S)) if np.all(gaps > 0) else -1,
        distance_m=float(np.nansum(np.hypot(np.diff(east), np.diff(north)))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle-time", type=float, default=3600.0, help="vehicle seconds to fly (%(default)s)")
    ap.add_argument("--speedup", type=float, default=15.0, help="vehicle seconds per wall second (%(default)s)")
    ap.add_argument("--drop-every", type=float, default=600.0, help="a link drop every this many s (%(default)s)")
    ap.add_argument("--out", type=Path, help="keep the mission, logs and fly's output here")
    args = ap.parse_args()
    result = soak(args.vehicle_time, args.speedup, args.drop_every, out_dir=args.out)
    print("\n".join(result.lines()))
    return 0 if result.passed else 1


if __name__ == "__main__":
    sys.exit(main())
