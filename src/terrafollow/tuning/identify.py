"""Vehicle-model identification from a logged altitude step: fit the vertical response of the user's drone.

The vertical channel of ``terrafollow.vehicle.Multicopter`` is shaped by the acceleration limit
(``wpnav_accel_z_mps2``, ArduCopter WPNAV_ACCEL_Z), the jerk limit (``psc_jerk_z_mps3``, PSC_JERK_Z:
how quickly the climb starts, the response lag) and the age of the altitude the controller reads
(``sensing_delay_s``). Given a log of the commanded climb rate and the altitude the controller
read, the logged commands are replayed open-loop through the model (the log, not the model, closes
the loop) and those three parameters are fitted by bounded least squares on the altitude residual,
with a constant altitude offset (datum, home height) eliminated in closed form.

Logs read:

- the project's flight-log CSV (``FlightLog``): commands ``v_cmd_up_mps``; the altitude the
  controller read is ``reference_m - error_m`` (the controller's error is reference - sensed);
- a MAVLink telemetry log ``.tlog`` (pymavlink ``mavutil``): ``SET_POSITION_TARGET_GLOBAL_INT`` /
  ``SET_POSITION_TARGET_LOCAL_NED`` with the vz bit used (NED, down positive) as commands and
  ``GLOBAL_POSITION_INT.alt`` (mm AMSL), else ``LOCAL_POSITION_NED.z``, as the altitude read; both
  timed by the tlog's own receive/send timestamps (one clock).

The log must start with the vehicle hovering (no climb) when the first command is sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from terrafollow.errors import ConfigurationError, TerrafollowError

IDENTIFIED: tuple[str, ...] = ("wpnav_accel_z_mps2", "psc_jerk_z_mps3", "sensing_delay_s")
BOUNDS: dict[str, tuple[float, float]] = {"wpnav_accel_z_mps2": (0.2, 8.0), "psc_jerk_z_mps3": (0.5, 50.0),
                                          "sensing_delay_s": (0.0, 1.5)}
_VZ_IGNORE = 1 << 5  # POSITION_TARGET_TYPEMASK_VZ_IGNORE


@dataclass(frozen=True)
class StepLog:
    """The vertical channel of a flight on one clock.

    ``cmd_t_s`` (K,) and ``cmd_v_up_mps`` (K,): commanded climb rate (m/s, up positive) from each time;
    ``alt_t_s`` (M,) and ``alt_m`` (M,): the altitude the controller read (m, any one datum).
    """

    cmd_t_s: NDArray[np.float64]
    cmd_v_up_mps: NDArray[np.float64]
    alt_t_s: NDArray[np.float64]
    alt_m: NDArray[np.float64]
    source: str

    def __post_init__(self) -> None:
        if len(self.cmd_t_s) < 5 or len(self.alt_t_s) < 10:
            raise TerrafollowError(f"{self.source}: too short for identification "
                                   f"({len(self.cmd_t_s)} commands, {len(self.alt_t_s)} altitude samples)")
        for name in ("cmd_t_s", "cmd_v_up_mps", "alt_t_s", "alt_m"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise TerrafollowError(f"{self.source}: non-finite values in {name}")
        if np.any(np.diff(self.cmd_t_s) < 0) or np.any(np.diff(self.alt_t_s) < 0):
            raise TerrafollowError(f"{self.source}: timestamps go backwards")


def read_step_log(path: str | Path) -> StepLog:
    """A flight-log CSV or a MAVLink ``.tlog``; errors name the file."""
    path = Path(path)
    if not path.exists():
        raise TerrafollowError(f"{path}: no such log file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        from terrafollow.sim.log import FlightLog

        log = FlightLog.read_csv(path)
        return StepLog(cmd_t_s=log.t_s, cmd_v_up_mps=log.v_cmd_up_mps, alt_t_s=log.t_s,
                       alt_m=log.reference_m - log.error_m, source=str(path))
    if suffix == ".tlog":
        return _read_tlog(path)
    raise TerrafollowError(f"{path}: unknown log type {suffix!r} (expected a terrafollow .csv flight log or a .tlog)")


def _read_tlog(path: Path) -> StepLog:
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except Exception as exc:  # pymavlink raises bare exceptions on unreadable files
        raise TerrafollowError(f"{path}: cannot open as a MAVLink telemetry log: {exc}") from None
    cmd_t, cmd_v, gpi_t, gpi_alt, lpn_t, lpn_alt = [], [], [], [], [], []
    types = ["SET_POSITION_TARGET_GLOBAL_INT", "SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT",
             "LOCAL_POSITION_NED"]
    try:
        while True:
            msg = conn.recv_match(type=types)
            if msg is None:
                break
            kind = msg.get_type()
            t = float(msg._timestamp)
            if kind.startswith("SET_POSITION_TARGET"):
                if not int(msg.type_mask) & _VZ_IGNORE:
                    cmd_t.append(t)
                    cmd_v.append(-float(msg.vz))
            elif kind == "GLOBAL_POSITION_INT":
                gpi_t.append(t)
                gpi_alt.append(float(msg.alt) / 1000.0)
            else:
                lpn_t.append(t)
                lpn_alt.append(-float(msg.z))
    finally:
        conn.close()
    if not cmd_t:
        raise TerrafollowError(f"{path}: no SET_POSITION_TARGET_* message with a vertical velocity target")
    alt_t, alt = (gpi_t, gpi_alt) if gpi_t else (lpn_t, lpn_alt)
    if not alt_t:
        raise TerrafollowError(f"{path}: no GLOBAL_POSITION_INT or LOCAL_POSITION_NED altitude")
    t0 = cmd_t[0]
    return StepLog(cmd_t_s=np.array(cmd_t) - t0, cmd_v_up_mps=np.array(cmd_v), alt_t_s=np.array(alt_t) - t0,
                   alt_m=np.array(alt), source=str(path))


def replay_true(log: StepLog, vehicle) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True altitude (m) of ``vehicle`` (VehicleParams) driven open-loop by the logged commands.

    Returns times (K,) from the first command, one per physics step, and the altitudes (K,). The
    model starts hovering at the logged altitude at the first command.
    """
    from terrafollow.vehicle.multicopter import Multicopter

    start = float(np.interp(log.cmd_t_s[0], log.alt_t_s, log.alt_m))
    veh = Multicopter(vehicle, np.array([[0.0, 0.0, start]]))
    dt = vehicle.physics_dt_s
    t_end = max(float(log.alt_t_s[-1]), float(log.cmd_t_s[-1]))
    times, alts = [float(log.cmd_t_s[0])], [start]
    now = float(log.cmd_t_s[0])
    cmd = np.zeros((1, 3))
    nxt = list(log.cmd_t_s[1:]) + [t_end]
    for i, t_next in enumerate(nxt):
        cmd[0, 2] = log.cmd_v_up_mps[i]
        veh.set_velocity_command(cmd)
        while now < t_next - 1e-9:
            step = min(dt, t_next - now)
            veh.advance(step)
            now += step
            times.append(now)
            alts.append(float(veh.position_m[0, 2]))
    return np.array(times), np.array(alts)


def sensed_altitude(log: StepLog, times: NDArray[np.float64], alts: NDArray[np.float64],
                    delay_s: float) -> NDArray[np.float64]:
    """Altitude read at the logged sample times (M,): the true altitude ``delay_s`` earlier (linear, as
    ``Multicopter.sense``), hover before the first command."""
    return np.interp(log.alt_t_s - delay_s, times, alts, left=alts[0], right=alts[-1])


def replay(log: StepLog, vehicle) -> NDArray[np.float64]:
    """Altitude the controller would read (M,) if the logged commands drove ``vehicle`` (VehicleParams)."""
    times, alts = replay_true(log, vehicle)
    return sensed_altitude(log, times, alts, vehicle.sensing_delay_s)


@dataclass(frozen=True)
class Identification:
    """Fitted ``vehicle`` (VehicleParams), the fitted values, RMS altitude residual (m), sample count."""

    vehicle: object
    fitted: dict[str, float]
    rms_residual_m: float
    samples: int
    source: str


def identify(log: StepLog, base=None) -> Identification:
    """Least-squares fit of ``IDENTIFIED`` starting from ``base`` (VehicleParams, default the defaults).

    The fit is global then local: a log-spaced grid over acceleration and jerk limits, each replayed
    once, with the delay scanned cheaply on the replayed trajectory (the delay only shifts what is
    read); then bounded least squares over all three from the best grid point.
    """
    from scipy.optimize import least_squares

    from terrafollow.vehicle.params import VehicleParams

    base = base if base is not None else VehicleParams()
    keep = log.alt_t_s >= log.cmd_t_s[0]
    y = log.alt_m[keep]
    lo = np.array([BOUNDS[n][0] for n in IDENTIFIED])
    hi = np.array([BOUNDS[n][1] for n in IDENTIFIED])
    delays = np.arange(lo[2], hi[2] + 1e-9, 0.02)

    def vehicle_at(accel: float, jerk: float, delay: float = 0.0):
        return replace(base, wpnav_accel_z_mps2=float(accel), psc_jerk_z_mps3=float(jerk), sensing_delay_s=float(delay))

    def centred(r: NDArray[np.float64]) -> NDArray[np.float64]:
        return r - r.mean()

    best_cost, start = np.inf, None
    for accel in np.geomspace(lo[0], hi[0], 15):
        for jerk in np.geomspace(lo[1], hi[1], 7):
            times, alts = replay_true(log, vehicle_at(accel, jerk))
            for d in delays:
                c = float(np.sum(centred(y - sensed_altitude(log, times, alts, d)[keep]) ** 2))
                if c < best_cost:
                    best_cost, start = c, np.array([accel, jerk, d])

    def residual(z: NDArray[np.float64]) -> NDArray[np.float64]:
        accel, jerk, d = np.exp(z[0]), np.exp(z[1]), z[2]
        times, alts = replay_true(log, vehicle_at(accel, jerk))
        return centred(y - sensed_altitude(log, times, alts, d)[keep])

    zlo = np.array([np.log(lo[0]), np.log(lo[1]), lo[2]])
    zhi = np.array([np.log(hi[0]), np.log(hi[1]), hi[2]])
    z0 = np.clip(np.array([np.log(start[0]), np.log(start[1]), start[2]]), zlo + 1e-6, zhi - 1e-6)
    res = least_squares(residual, z0, bounds=(zlo, zhi), diff_step=1e-2, xtol=1e-8)
    x = np.array([np.exp(res.x[0]), np.exp(res.x[1]), res.x[2]])
    r = residual(res.x)
    return Identification(vehicle=vehicle_at(*x), fitted={n: float(v) for n, v in zip(IDENTIFIED, x)},
                          rms_residual_m=float(math.sqrt(np.mean(r * r))), samples=int(keep.sum()), source=log.source)
