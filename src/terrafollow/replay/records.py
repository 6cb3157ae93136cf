"""What a real flight recorded, read from its logs: the setpoints the autopilot received and its state.

Sources, read with pymavlink where they are MAVLink:

- a DataFlash log of the autopilot (``.bin``, or a folder of its messages exported one CSV per type,
  ``GUIP.csv[.gz]``, ``PSCN.csv[.gz]`` ...): GUIP gives each guided command at the time the
  autopilot received it; PSCN/PSCE/PSCD give the position controller's estimate of position and
  velocity (and its desired state). This is the exact record.
- a MAVLink telemetry log (``.tlog``) alone: the SET_POSITION_TARGET_GLOBAL_INT sent and the
  GLOBAL_POSITION_INT received; the autopilot's receive time of a setpoint is estimated from the
  telemetry clock (its boot time against the log's wall clock, lower envelope of the transport delay).

Everything is put on the autopilot's clock (s since boot) and in a local east/north/up frame (m) at
the first setpoint's position; up is AMSL: the autopilot's altitude above its EKF origin/home plus
the origin's AMSL altitude (DataFlash POS, or GLOBAL_POSITION_INT alt - relative_alt), so that the
model flies in the air density of the real flight (at Mulhacen's 2.5-3.5 km drag is 25 % less than
near sea level). A log that tells neither keeps the height above home and says so (``up_datum``).
"""

from __future__ import annotations

import csv
import functools
import gzip
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from terrafollow.errors import TerrafollowError

Array = NDArray[np.float64]
LINK_MIN_S = 0.0025  # one-way link plus one 400 Hz autopilot loop: the least a command can take


class RecordError(TerrafollowError):
    """A flight log cannot be read as a replayable record."""


@dataclass(frozen=True)
class FlightRecord:
    """A real flight on the autopilot's clock.

    ``cmd_t_s`` (K,): when the autopilot received each velocity setpoint; ``cmd_enu_mps`` (K, 3).
    ``latency_s`` (K,): from the sample time of the telemetry the command was computed from to its
    arrival (NaN where unknown: a .tlog alone cannot tell). ``telemetry_interval_s``: median spacing
    of the autopilot's position telemetry (NaN without a .tlog). ``state_t_s`` (M,), ``position_m`` (M, 3) and ``velocity_mps`` (M, 3):
    the autopilot's own estimate, east/north/up; ``accel_mps2``, ``desired_velocity_mps`` and
    ``desired_position_m`` (M, 3) its position controller's desired state (from a .tlog, which does
    not carry it: zero acceleration, the estimated velocity and position). ``source``: the files it came from.
    ``up_datum``: "AMSL", or what up is measured from when the log does not give the home's AMSL altitude.
    """

    cmd_t_s: Array
    cmd_enu_mps: Array
    latency_s: Array
    state_t_s: Array
    position_m: Array
    velocity_mps: Array
    accel_mps2: Array
    desired_velocity_mps: Array
    desired_position_m: Array
    telemetry_interval_s: float
    source: str
    up_datum: str = "AMSL"

    def state_at(self, t_s: float) -> tuple[Array, Array, Array, Array, Array]:
        """Position, velocity, desired acceleration, velocity and position (3,) each, interpolated at ``t_s``."""
        return tuple(np.array([np.interp(t_s, self.state_t_s, x[:, i]) for i in range(3)])
                     for x in (self.position_m, self.velocity_mps, self.accel_mps2, self.desired_velocity_mps,
                               self.desired_position_m))

    def latency_at(self, default_s: float):
        """Command latency (s) as a function of time since the first setpoint: the logged one where
        known, else half the telemetry interval plus the link (the newest telemetry is on average
        that old), else ``default_s``."""
        known = np.isfinite(self.latency_s)
        if known.sum() >= 2:
            t, lat = self.cmd_t_s[known] - self.cmd_t_s[0], self.latency_s[known]
            return lambda t_s: float(np.interp(t_s, t, lat))
        fallback = LINK_MIN_S + 0.5 * self.telemetry_interval_s if math.isfinite(self.telemetry_interval_s) else default_s
        return lambda t_s: fallback


def _read_csv_table(path: Path) -> dict[str, Array]:
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt", newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if not header:
                raise RecordError(f"{path}: empty DataFlash table")
            rows = []
            for lineno, row in enumerate(reader, start=2):
                try:
                    rows.append([float(x) for x in row])
                except ValueError:
                    raise RecordError(f"{path}: line {lineno}: not a numeric DataFlash row") from None
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise RecordError(f"{path}: cannot read: {exc}") from None
    data = np.asarray(rows, float).reshape(-1, len(header))
    return {name: data[:, i] for i, name in enumerate(header)}


_DATAFLASH_TYPES = ("GUIP", "PSCN", "PSCE", "PSCD")
_DATAFLASH_OPTIONAL = ("POS",)  # AMSL altitude of the position estimate: the EKF origin's altitude


def read_messages(path: str | Path, kinds: tuple[str, ...]) -> dict[str, dict[str, Array]]:
    """The messages ``kinds`` of a DataFlash ``.bin`` (pymavlink) or of a folder of per-type CSVs
    (``KIND.csv[.gz]``), as columns; a kind the log lacks is left out."""
    path = Path(path)
    tables: dict[str, dict[str, Array]] = {}
    if path.is_dir():
        for kind in kinds:
            found = [p for p in (path / f"{kind}.csv.gz", path / f"{kind}.csv") if p.exists()]
            if found:
                tables[kind] = _read_csv_table(found[0])
        return tables
    from pymavlink import DFReader

    try:
        log = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as exc:  # pymavlink raises bare exceptions on a damaged file
        raise RecordError(f"{path}: not a readable DataFlash log: {exc}") from None
    rows: dict[str, list[dict[str, float]]] = {k: [] for k in kinds}
    while True:
        try:
            msg = log.recv_match(type=list(kinds))
        except Exception as exc:
            raise RecordError(f"{path}: damaged DataFlash record: {exc}") from None
        if msg is None:
            break
        rows[msg.get_type()].append(msg.to_dict())
    for kind, items in rows.items():
        if items:
            tables[kind] = {k: np.array([float(r.get(k, math.nan)) for r in items]) for k in items[0]
                            if isinstance(items[0][k], (int, float))}
    return tables


def logs_beside(log: str | Path) -> tuple[Path | None, Path | None]:
    """(.tlog, DataFlash log) left beside a fly CSV, None where absent: the first ``*.tlog`` of its folder;
    its ``autopilot/`` folder of per-type CSVs, else the last ``.BIN`` SITL wrote in ``sitl/logs/`` or ``logs/``."""
    folder = Path(log).parent
    tlog = next(iter(sorted(folder.glob("*.tlog"))), None)
    if (folder / "autopilot").is_dir():
        return tlog, folder / "autopilot"
    for logs in (folder / "sitl" / "logs", folder / "logs"):
        found = sorted(p for p in logs.glob("*") if p.suffix.lower() == ".bin")
        if found:
            return tlog, found[-1]
    return tlog, None


def read_dataflash(path: str | Path) -> dict[str, dict[str, Array]]:
    """The GUIP, PSC* (and POS where logged) messages of a DataFlash ``.bin`` (pymavlink) or of a
    folder of per-type CSVs."""
    tables = read_messages(path, _DATAFLASH_TYPES + _DATAFLASH_OPTIONAL)
    missing = [k for k in _DATAFLASH_TYPES if k not in tables or not len(tables[k].get("TimeUS", ()))]
    if missing:
        raise RecordError(f"{path}: DataFlash log lacks {', '.join(missing)} (needs LOG_BITMASK with GUIDED "
                          "targets and the position controller)")
    return tables


def tlog_messages(tlog: str | Path, kinds: tuple[str, ...]):
    """The MAVLink messages ``kinds`` of a ``.tlog`` in order (pymavlink), RecordError naming it where unreadable."""
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(tlog))
    except Exception as exc:  # pymavlink raises bare exceptions on a damaged file
        raise RecordError(f"{tlog}: not a readable telemetry log: {exc}") from None
    while True:
        try:
            msg = conn.recv_match(type=list(kinds))
        except Exception as exc:
            raise RecordError(f"{tlog}: damaged telemetry record: {exc}") from None
        if msg is None:
            return
        yield msg


def _telemetry(tlog: Path) -> tuple[Array, Array]:
    """From a .tlog: GLOBAL_POSITION_INT (boot s, wall s, lat, lon, rel alt, v NED, AMSL alt) and setpoints
    (wall s, index of the newest telemetry before it, v ENU)."""
    gpi: list[tuple[float, ...]] = []
    sp: list[tuple[float, ...]] = []
    for msg in tlog_messages(tlog, ("GLOBAL_POSITION_INT", "SET_POSITION_TARGET_GLOBAL_INT")):
        if msg.get_type() == "GLOBAL_POSITION_INT":
            gpi.append((msg.time_boot_ms * 1e-3, msg._timestamp, msg.lat * 1e-7, msg.lon * 1e-7,
                        msg.relative_alt * 1e-3, msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2, msg.alt * 1e-3))
        elif gpi and (msg.type_mask & 0b111000) == 0:  # velocity fields in use
            sp.append((msg._timestamp, len(gpi) - 1, msg.vy, msg.vx, -msg.vz))
    if len(gpi) < 2 or not sp:
        raise RecordError(f"{tlog}: no GLOBAL_POSITION_INT telemetry and velocity setpoints to replay")
    return np.array(gpi), np.array(sp)


def _local(lat: Array, lon: Array, lat0: float, lon0: float) -> tuple[Array, Array]:
    from terrafollow.geodesy import LocalFrame

    return LocalFrame(lat0, lon0).to_local(lat, lon)


def _same_samples(*tables: dict[str, Array]) -> tuple[dict[str, Array], ...]:
    """The rows of each table at the times all of them have: the position controller logs its north, east and
    down axes in one cycle, but a log cut mid-cycle (the autopilot stopped) ends one axis short."""
    common = functools.reduce(np.intersect1d, [t["TimeUS"] for t in tables])
    return tuple({k: np.asarray(v)[np.isin(t["TimeUS"], common)] for k, v in t.items()} for t in tables)


def read_record(tlog: str | Path | None = None, dataflash: str | Path | None = None) -> FlightRecord:
    """A :class:`FlightRecord` from a DataFlash log (exact) and/or a .tlog (latency, or everything alone)."""
    if tlog is None and dataflash is None:
        raise RecordError("replay needs a .tlog or a DataFlash log")
    gpi = sp = None
    if tlog is not None:
        gpi, sp = _telemetry(Path(tlog))
    if dataflash is not None:
        df = read_dataflash(dataflash)
        g, n, e, d = df["GUIP"], *_same_samples(df["PSCN"], df["PSCE"], df["PSCD"])
        cmd_t = g["TimeUS"] * 1e-6
        cmd = np.column_stack([g["vY"], g["vX"], g["vZ"]])  # GUIP velocity is north/east/up, m/s
        latency = np.full(cmd_t.shape, math.nan)
        if gpi is not None:  # each setpoint's telemetry sample time, matched in order
            obs_boot = gpi[sp[:, 1].astype(int), 0]
            k = _align(cmd, sp[:, 2:5])
            if k is not None:
                latency = cmd_t - obs_boot[k:k + cmd_t.size] + LINK_MIN_S / 2
        t = n["TimeUS"] * 1e-6
        if "POS" in df:
            origin, datum = float(np.nanmedian(df["POS"]["Alt"] - df["POS"]["RelOriginAlt"])), "AMSL"
        elif gpi is not None:
            origin, datum = float(np.median(gpi[:, 8] - gpi[:, 4])), "AMSL"
        else:
            origin, datum = 0.0, "the EKF origin (its AMSL altitude is not in the log: sea-level air density)"
        pos = np.column_stack([e["PE"], n["PN"], origin - d["PD"]])
        vel = np.column_stack([e["VE"], n["VN"], -d["VD"]])
        acc = np.column_stack([e["DAE"], n["DAN"], -d["DAD"]])
        vel_d = np.column_stack([e["DVE"], n["DVN"], -d["DVD"]])
        pos_d = np.column_stack([e["DPE"], n["DPN"], origin - d["DPD"]])
        source = f"{dataflash}" + (f" + {tlog}" if tlog else "")
    else:
        boot, wall = gpi[:, 0], gpi[:, 1]
        offset = _clock_offset(boot, wall)
        cmd_t = sp[:, 0] - offset + LINK_MIN_S
        cmd = sp[:, 2:5]
        # the wall clock of a tlog cannot tell how long telemetry waited in buffers: unknown latency
        latency = np.full(cmd_t.shape, math.nan)
        east, north = _local(gpi[:, 2], gpi[:, 3], float(gpi[0, 2]), float(gpi[0, 3]))
        t = boot
        pos = np.column_stack([east, north, gpi[:, 8]])
        datum = "AMSL"
        vel = np.column_stack([gpi[:, 6], gpi[:, 5], -gpi[:, 7]])
        acc = np.zeros_like(vel)
        vel_d, pos_d = vel, pos
        source = str(tlog)
    order = np.argsort(cmd_t, kind="stable")
    interval = float(np.median(np.diff(gpi[:, 0]))) if gpi is not None else math.nan
    return FlightRecord(cmd_t_s=cmd_t[order], cmd_enu_mps=cmd[order], latency_s=latency[order], state_t_s=t,
                        position_m=pos, velocity_mps=vel, accel_mps2=acc, desired_velocity_mps=vel_d,
                        desired_position_m=pos_d, telemetry_interval_s=interval, source=source, up_datum=datum)


def _align(cmd: Array, sent: Array) -> int | None:
    """Offset k such that setpoint i of the DataFlash log (``cmd`` (N, 3) m/s) is setpoint k + i of the tlog
    (``sent`` (M, 3)): the one at which the most velocities are the same (9 in 10 at least). A steady stream's
    delay is as steady at any offset, so the timing alone does not tell (a flight's logs were off by 2 ticks)."""
    n = cmd.shape[0]
    last = sent.shape[0] - n
    if n == 0 or last < 0:
        return None
    # the offsets at which a few setpoints spread over the flight find their own velocity
    anchors = np.unique(np.linspace(0, n - 1, 8).astype(np.int64))
    ks = np.unique(np.concatenate([np.flatnonzero(np.max(np.abs(sent - cmd[i]), axis=1) < 1e-3) - i for i in anchors]))
    best: tuple[int, int] | None = None
    for k in ks[(ks >= 0) & (ks <= last)]:
        same = int(np.count_nonzero(np.max(np.abs(sent[k:k + n] - cmd), axis=1) < 1e-3))
        if best is None or same > best[0]:
            best = (same, int(k))
    return None if best is None or best[0] < 0.9 * n else best[1]


def _clock_offset(boot_s: Array, wall_s: Array) -> float:
    """Wall minus autopilot clock: the least transport delay seen (telemetry arrives no earlier)."""
    return float(np.min(wall_s - boot_s))
