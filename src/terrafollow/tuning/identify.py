"""Vehicle-model identification from a logged altitude step: fit the vertical response of the user's drone.

The vertical channel of ``terrafollow.vehicle.Multicopter`` is shaped by the acceleration limit
(``wpnav_accel_z_mps2``, ArduCopter WPNAV_ACCEL_Z), the jerk limit (``psc_jerk_z_mps3``, PSC_JERK_Z),
the thrust lag and the age and smoothing of the altitude the controller reads (``sensing_delay_s``,
``sensing_lag_s``). Given a log of the commanded climb rate and the altitude the controller read,
the logged commands are replayed open-loop through the model (the log, not the model, closes the
loop) and the chosen parameters (default: acceleration limit and sensing delay) are fitted by
bounded least squares on the altitude residual, with a constant altitude offset (datum, home
height) eliminated in closed form.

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
from terrafollow.sim.log import FlightLog
from terrafollow.vehicle import Multicopter, VehicleParams

BOUNDS: dict[str, tuple[float, float]] = {"wpnav_accel_z_mps2": (0.2, 8.0), "sensing_delay_s": (0.0, 1.5),
                                          "psc_jerk_z_mps3": (0.5, 50.0), "sensing_lag_s": (0.0, 1.5),
                                          "thrust_time_constant_s": (0.0, 0.5)}
"""Parameters that can be fitted and their search bounds (SI)."""
FLIGHT_BOUNDS: dict[str, tuple[float, float]] = {
    "wpnav_accel_z_mps2": (0.2, 8.0), "psc_jerk_z_mps3": (0.5, 50.0), "mot_thst_hover": (0.1, 0.9),
    "wpnav_accel_mps2": (0.5, 10.0), "psc_jerk_xy_mps3": (0.5, 50.0), "atc_input_tc_s": (0.02, 1.0),
}
"""Parameters ``tune identify --flight`` fits (``terrafollow.tuning.identify_flight``), and their bounds (SI)."""
IDENTIFIED: tuple[str, ...] = ("wpnav_accel_z_mps2", "sensing_delay_s")
"""Fitted by default: what a step log determines well. The jerk limit, the sensing low-pass and the
thrust lag all delay the onset much as the sensing delay does, so a step alone cannot tell them apart
(fit them one at a time, with the others taken from the autopilot's parameters)."""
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


def replay(log: StepLog, vehicle) -> NDArray[np.float64]:
    """Altitude the controller would read (M,) if the logged commands drove ``vehicle`` (VehicleParams).

    The model (its own sensing: delay and filtering) starts hovering at the logged altitude at the
    first command; samples before the first command are not modelled (hover at that altitude).
    """

    start = float(np.interp(log.cmd_t_s[0], log.alt_t_s, log.alt_m))
    veh = Multicopter(vehicle, np.array([[0.0, 0.0, start]]))
    # events: (time, order, index); at equal times the altitude is read before the command is sent
    events = sorted([(float(t), 0, i) for i, t in enumerate(log.alt_t_s) if t >= log.cmd_t_s[0]]
                    + [(float(t), 1, i) for i, t in enumerate(log.cmd_t_s)])
    out = np.full(len(log.alt_t_s), start)
    now = float(log.cmd_t_s[0])
    cmd = np.zeros((1, 3))
    for t, kind, i in events:
        if t > now:
            veh.advance(t - now)
            now = t
        if kind == 0:
            out[i] = veh.sense().alt_m[0]
        else:
            cmd[0, 2] = log.cmd_v_up_mps[i]
            veh.set_velocity_command(cmd)
    return out


@dataclass(frozen=True)
class Identification:
    """Fitted ``vehicle`` (VehicleParams), the fitted values, RMS altitude residual (m), sample count."""

    vehicle: object
    fitted: dict[str, float]
    rms_residual_m: float
    samples: int
    source: str


def identify(log: StepLog, base=None, names: tuple[str, ...] = IDENTIFIED) -> Identification:
    """Least-squares fit of ``names`` (keys of ``BOUNDS``) on top of ``base`` (VehicleParams, default the defaults).

    The fit is global then local (the residual has narrow valleys where a longer delay trades against
    a higher acceleration limit): seeded differential evolution over the bounds (log space for the
    limits), polished by bounded least squares. Each evaluation is one replay of the log.
    """
    from scipy.optimize import differential_evolution, least_squares


    base = base if base is not None else VehicleParams()
    unknown = [n for n in names if n not in BOUNDS]
    if unknown or not names:
        raise ConfigurationError(f"cannot identify {unknown or 'nothing'}: choose among {sorted(BOUNDS)}")
    keep = log.alt_t_s >= log.cmd_t_s[0]
    y = log.alt_m[keep]
    logscale = np.array([BOUNDS[n][0] > 0 for n in names])
    lo = np.array([BOUNDS[n][0] for n in names])
    hi = np.array([BOUNDS[n][1] for n in names])
    zlo = np.where(logscale, np.log(np.where(logscale, lo, 1.0)), lo)
    zhi = np.where(logscale, np.log(hi), hi)

    def values(z: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.where(logscale, np.exp(z), z)

    def vehicle_at(x: NDArray[np.float64]):
        return replace(base, **{n: float(v) for n, v in zip(names, x)})

    def residual(z: NDArray[np.float64]) -> NDArray[np.float64]:
        r = y - replay(log, vehicle_at(values(z)))[keep]
        return r - r.mean()  # a constant offset (datum, home height) is not the vehicle's

    coarse = differential_evolution(lambda z: float(np.sum(residual(z) ** 2)), list(zip(zlo, zhi)), popsize=6,
                                    maxiter=15, tol=1e-3, rng=0, polish=False)
    res = least_squares(residual, np.clip(coarse.x, zlo, zhi), bounds=(zlo, zhi), diff_step=1e-3)
    x = values(res.x)
    r = residual(res.x)
    return Identification(vehicle=vehicle_at(x), fitted={n: float(v) for n, v in zip(names, x)},
                          rms_residual_m=float(math.sqrt(np.mean(r * r))), samples=int(keep.sum()), source=log.source)
