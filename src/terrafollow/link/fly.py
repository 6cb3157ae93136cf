"""Companion-computer runtime: fly a mission on a real ArduCopter in GUIDED over MAVLink 2.

Every control period (0.2 s) ``fly`` drains the socket without blocking, checks the safety
conditions, runs the same :class:`~terrafollow.control.TerrainFollowingController` as the
simulator, applies the hard limits (:mod:`terrafollow.link.limits`) and sends one velocity-only
SET_POSITION_TARGET_GLOBAL_INT. It ends with one of the exit codes below and a one-line reason.

Safety, in order of precedence each period:

- pilot takeover: a HEARTBEAT whose mode is not GUIDED (or disarmed) stops all commands at once;
  ``fly`` never switches back (exit 11);
- telemetry older than ``telemetry_hold_s``: zero velocity, hold; older than ``telemetry_lost_s``:
  stop commanding and leave the vehicle to its own failsafe (exit 12);
- a GNSS position jump larger than the vehicle can fly between two samples, ground the DEM does
  not cover (or a void) under the vehicle or at the look-ahead point, low battery: safety stop
  (exit 13): zero horizontal velocity, climb to a safe height if below it, never descend, hold for
  ``stop_hold_s``; on low battery then switch to LAND.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from terrafollow.control import ControllerParams, Observation, Route, TerrainFollowingController
from terrafollow.errors import ConfigurationError, LinkError, TerrafollowError
from terrafollow.geodesy import LocalFrame
from terrafollow.link.autopilot import ARDUCOPTER_DEFAULTS, LIMIT_PARAMS, vehicle_params_from_autopilot
from terrafollow.link.limits import CommandLimits, limit_command
from terrafollow.link.mav import (
    GUIDED, MAV_RESULT_NAMES, MODE_NAMES, COPTER_MODES, Endpoint, command_long, encode_velocity, mavlink,
    open_endpoint, param_name,
)
from terrafollow.sim.log import COLUMN_NAMES
from terrafollow.vehicle.multicopter import max_level_speed_mps
from terrafollow.vehicle.params import VehicleParams

EXIT_COMPLETE = 0
EXIT_PREFLIGHT_REFUSED = 10
EXIT_PILOT_TAKEOVER = 11
EXIT_LINK_LOST = 12
EXIT_SAFETY_STOP = 13
EXIT_AUTOPILOT_REFUSED = 14
EXIT_CODES: dict[int, str] = {
    EXIT_COMPLETE: "mission complete (vehicle holding, or landing with --land)",
    2: "bad input (file, option, DEM coverage): nothing was sent to the vehicle",
    EXIT_PREFLIGHT_REFUSED: "refused before flight: unsafe mission (see --force) or vehicle not ready / not in GUIDED",
    EXIT_PILOT_TAKEOVER: "pilot takeover: the mode left GUIDED (or the vehicle disarmed); commands stopped",
    EXIT_LINK_LOST: "link lost: no fresh telemetry; commands stopped, the autopilot's failsafe is in charge",
    EXIT_SAFETY_STOP: "safety stop: GNSS jump, DEM coverage/void, or low battery; vehicle held (or landing)",
    EXIT_AUTOPILOT_REFUSED: "autopilot unreachable or refused: no heartbeat, arming/take-off/mode refused",
}

LINK_COLUMNS: tuple[tuple[str, str], ...] = (
    ("state", "follow / hold (stale telemetry) / stop (safety stop) / complete"),
    ("mode", "ArduCopter mode name from the last HEARTBEAT"),
    ("telemetry_age_s", "age of the newest GLOBAL_POSITION_INT when the command was computed, s"),
    ("loop_late_s", "how late this control tick started against its schedule, s"),
    ("loop_work_s", "time spent computing and sending this tick, s"),
    ("relative_alt_m", "autopilot altitude above home, m"),
    ("amsl_alt_m", "autopilot altitude AMSL (GLOBAL_POSITION_INT.alt), m"),
    ("battery_pct", "SYS_STATUS battery remaining, % (-1 unknown)"),
    ("limit", "hard limits that changed the command, ';'-separated"),
    ("alt_source", "relative (DEM at home + relative altitude) or amsl"),
)

Printer = Callable[[str], None]


@dataclass(frozen=True)
class FlyConfig:
    """How to fly. Times are vehicle seconds (wall seconds x ``speedup``; 1 with a real autopilot).

    controller: the controller parameters (target AGL, gains, look-ahead, speed...). Its
        ``max_v_hor_mps`` is capped at ``speed_margin`` x the vehicle's lean-limited top speed.
    limits: hard limits on every command (``max_horizontal_mps`` is also capped as above).
    altitude_source: "relative" (DEM at home + autopilot relative altitude) or "amsl".
    """

    connect: str
    controller: ControllerParams
    limits: CommandLimits = CommandLimits()
    altitude_source: Literal["relative", "amsl"] = "relative"
    takeoff: bool = False
    land: bool = False
    force: bool = False
    set_params: dict[str, float] = field(default_factory=dict)
    signing_key: bytes | None = None
    log_path: Path | None = None
    tlog_path: Path | None = None
    heartbeat_timeout_s: float = 30.0
    arm_timeout_s: float = 120.0
    takeoff_timeout_s: float = 60.0
    telemetry_rate_hz: float = 10.0
    telemetry_hold_s: float = 1.0
    telemetry_lost_s: float = 5.0
    min_battery_pct: float = 20.0
    stop_hold_s: float = 3.0
    speed_margin: float = 0.9
    max_time_s: float | None = None
    speedup: float = 1.0
    source_system: int = 255
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        if self.altitude_source not in ("relative", "amsl"):
            raise ConfigurationError(f"altitude source must be 'relative' or 'amsl', got {self.altitude_source!r}")
        if not 0 < self.telemetry_hold_s < self.telemetry_lost_s:
            raise ConfigurationError("telemetry_hold_s must be > 0 and below telemetry_lost_s")
        if self.telemetry_rate_hz < 5:
            raise ConfigurationError(f"telemetry rate must be >= 5 Hz, got {self.telemetry_rate_hz!r}")
        if not 0 < self.speed_margin <= 1:
            raise ConfigurationError(f"speed margin must be in (0, 1], got {self.speed_margin!r}")
        if not (self.speedup > 0 and math.isfinite(self.speedup)):
            raise ConfigurationError(f"speedup must be > 0, got {self.speedup!r}")
        unknown = sorted(set(self.set_params) - set(ARDUCOPTER_DEFAULTS))
        if unknown:
            raise ConfigurationError(f"--set-params: {unknown} not among the parameters terrafollow handles "
                                     f"({', '.join(sorted(ARDUCOPTER_DEFAULTS))})")


@dataclass(frozen=True)
class LoopTiming:
    """Control-loop timing over the flight, wall-clock seconds."""

    ticks: int
    late_mean_s: float
    late_max_s: float
    work_max_s: float
    overruns: int


@dataclass(frozen=True)
class FlyResult:
    exit_code: int
    reason: str
    rows: int
    timing: LoopTiming
    vehicle: VehicleParams | None
    commanded_speed_mps: float | None
    log_path: Path | None
    tlog_path: Path | None


class FlightStop(Exception):
    """Ends the flight with an exit code and a one-line reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


@dataclass
class Telemetry:
    """The newest state the autopilot reported; times are ``fly``'s vehicle clock, s."""

    mode: int | None = None
    armed: bool = False
    heartbeat_t: float = -math.inf
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    amsl_alt_m: float = math.nan
    relative_alt_m: float = math.nan
    v_ned_mps: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    boot_ms: int | None = None
    position_t: float = -math.inf
    position_seq: int = 0
    battery_pct: int = -1
    voltage_v: float = math.nan
    current_a: float = math.nan
    home: tuple[float, float, float] | None = None
    params: dict[str, float] = field(default_factory=dict)
    acks: dict[int, int] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    battery_warning: str = ""


class Session:
    """One MAVLink session with the autopilot: clock, message intake, commands."""

    def __init__(self, config: FlyConfig, out: Printer) -> None:
        self.config = config
        self.out = out
        self.ep: Endpoint | None = None
        self.tel = Telemetry()
        self._wall0 = time.monotonic()
        self._last_gcs_heartbeat = -math.inf
        self._boot_wall: list[tuple[float, int]] = []

    def now(self) -> float:
        """Vehicle-clock seconds since the session began."""
        return (time.monotonic() - self._wall0) * self.config.speedup

    def sleep_until(self, t: float) -> None:
        dt = (t - self.now()) / self.config.speedup
        if dt > 0:
            time.sleep(dt)

    # -------------------------------------------------------------- intake
    def pump(self) -> None:
        """Read everything waiting, update the telemetry; send our 1 Hz heartbeat."""
        now = self.now()
        if now - self._last_gcs_heartbeat >= 1.0:
            self._last_gcs_heartbeat = now
            self.ep.send(self.ep.conn.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                           mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
        for msg in self.ep.recv_all():
            if msg.get_srcSystem() != self.ep.target_system:
                continue
            self._take(msg, now)

    def _take(self, msg, now: float) -> None:
        tel = self.tel
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.ep.target_component:
                return
            tel.mode = int(msg.custom_mode)
            tel.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            tel.heartbeat_t = now
        elif kind == "GLOBAL_POSITION_INT":
            if tel.boot_ms is not None and msg.time_boot_ms == tel.boot_ms:
                return  # a repeat (frozen telemetry) is not fresh data
            tel.boot_ms = int(msg.time_boot_ms)
            tel.lat_deg, tel.lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
            tel.amsl_alt_m, tel.relative_alt_m = msg.alt * 1e-3, msg.relative_alt * 1e-3
            tel.v_ned_mps = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
            tel.position_t = now
            tel.position_seq += 1
            if len(self._boot_wall) < 200:
                self._boot_wall.append((time.monotonic(), tel.boot_ms))
        elif kind == "SYS_STATUS":
            tel.battery_pct = int(msg.battery_remaining)
            tel.voltage_v = msg.voltage_battery * 1e-3 if msg.voltage_battery != 0xFFFF else math.nan
            tel.current_a = msg.current_battery * 1e-2 if msg.current_battery >= 0 else math.nan
        elif kind == "HOME_POSITION":
            tel.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif kind == "PARAM_VALUE":
            tel.params[param_name(msg)] = float(msg.param_value)
        elif kind == "COMMAND_ACK":
            tel.acks[int(msg.command)] = int(msg.result)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            text = text.rstrip("\x00")
            tel.texts.append(text)
            self.out(f"autopilot: {text}")
            low = text.lower()
            if "battery" in low and ("low" in low or "critical" in low):
                tel.battery_warning = text

    def wait(self, condition: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
        end = self.now() + timeout_s
        while True:
            self.pump()
            if condition():
                return True
            if self.now() >= end:
                return False
            time.sleep(poll_s / max(self.config.speedup, 1.0))

    def command(self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 3) -> int | None:
        """COMMAND_LONG with retries until a COMMAND_ACK; the MAV_RESULT, or None without an ACK."""
        for _ in range(retries):
            self.tel.acks.pop(command, None)
            command_long(self.ep, command, *params)
            if self.wait(lambda: command in self.tel.acks, timeout_s):
                return self.tel.acks[command]
        return None

    def speedup_measured(self) -> float | None:
        """Vehicle ms per wall ms from the GLOBAL_POSITION_INT time stamps seen so far."""
        if len(self._boot_wall) < 2:
            return None
        (w0, b0), (w1, b1) = self._boot_wall[0], self._boot_wall[-1]
        if w1 - w0 < 0.3:
            return None
        return (b1 - b0) * 1e-3 / (w1 - w0)


def _mode_name(mode: int | None) -> str:
    return "unknown" if mode is None else MODE_NAMES.get(mode, f"mode {mode}")


class _CsvLog:
    """Flight log written row by row and flushed, the shared COLUMNS then LINK_COLUMNS."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = path.open("w", newline="")
        self._w = csv.writer(self._fh)
        self._w.writerow(COLUMN_NAMES + tuple(n for n, _ in LINK_COLUMNS))
        self._fh.flush()

    def write(self, row: dict[str, object]) -> None:
        values = []
        for name in COLUMN_NAMES + tuple(n for n, _ in LINK_COLUMNS):
            v = row.get(name, math.nan)
            values.append(f"{v:.9g}" if isinstance(v, float) else v)
        self._w.writerow(values)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def fly(terrain, mission, config: FlyConfig, out: Printer = print,
        preflight: Callable[..., object] | None = None) -> FlyResult:
    """Fly ``mission`` over ``terrain`` (a :class:`~terrafollow.terrain.Terrain`) on the autopilot at
    ``config.connect``; returns how it ended. Never raises for link or vehicle trouble: those end
    with an exit code; bad input raises a TerrafollowError before anything is sent."""
    if preflight is None:
        from terrafollow.safety.preflight import check_mission as preflight
    runner = _Flight(terrain, mission, config, out, preflight)
    return runner.run()


class _Flight:
    def __init__(self, terrain, mission, config: FlyConfig, out: Printer, preflight) -> None:
        self.terrain = terrain
        self.mission = mission
        self.config = config
        self.out = out
        self.preflight = preflight
        self.frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
        self.session = Session(config, out)
        self.log: _CsvLog | None = None
        self.rows = 0
        self.timing: list[tuple[float, float]] = []  # (late, work) per control tick, wall s
        self._late = 0.0
        self.overruns = 0
        self.last_ground_m: float | None = None
        self.vehicle: VehicleParams | None = None
        self.speed_mps: float | None = None
        self.ground_home_m = math.nan
        self.limits = config.limits
        self.energy_j = 0.0
        self.last_row: dict[str, object] = {}

    # -------------------------------------------------------------- top level
    def run(self) -> FlyResult:
        code, reason = EXIT_COMPLETE, "mission complete"
        try:
            self._connect()
            self._prepare()
            self._control_loop()
            if self.config.land:
                self._land("mission complete")
                reason = "mission complete; landing (LAND)"
            else:
                reason = "mission complete; holding position (zero velocity)"
        except FlightStop as stop:
            code, reason = stop.code, stop.reason
        except LinkError as exc:
            code, reason = EXIT_AUTOPILOT_REFUSED, str(exc)
        finally:
            if self.log is not None:
                self.log.close()
            if self.session.ep is not None:
                self.session.ep.close()
        self.out(f"terrafollow fly: exit {code}: {reason}")
        late = np.asarray([lw[0] for lw in self.timing] or [0.0])
        work = np.asarray([lw[1] for lw in self.timing] or [0.0])
        period_wall = self.config.controller.period_s / self.config.speedup
        timing = LoopTiming(len(self.timing), float(late.mean()), float(late.max()), float(work.max()),
                            self.overruns + int(np.sum(work > period_wall)))
        return FlyResult(code, reason, self.rows, timing, self.vehicle, self.speed_mps,
                         self.config.log_path, self.config.tlog_path)

    # -------------------------------------------------------------- set-up
    def _connect(self) -> None:
        cfg, s = self.config, self.session
        s.ep = open_endpoint(cfg.connect, source_system=cfg.source_system, source_component=cfg.source_component,
                             key=cfg.signing_key, tlog_path=cfg.tlog_path)
        self.out(f"waiting for an autopilot heartbeat on {cfg.connect} (up to {cfg.heartbeat_timeout_s:g} s)")
        end = s.now() + cfg.heartbeat_timeout_s
        while s.now() < end:
            for msg in s.ep.recv_all():
                if (msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                        and msg.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)):
                    s.ep.target_system, s.ep.target_component = msg.get_srcSystem(), msg.get_srcComponent()
                    s._take(msg, s.now())
                    kind = "ArduPilot" if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else f"autopilot {msg.autopilot}"
                    self.out(f"heartbeat from system {s.ep.target_system} ({kind}, MAV_TYPE {msg.type}), "
                             f"mode {_mode_name(s.tel.mode)}, {'armed' if s.tel.armed else 'disarmed'}")
                    if msg.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                        raise FlightStop(EXIT_PREFLIGHT_REFUSED, f"autopilot type {msg.autopilot} is not ArduPilot: "
                                                                 "mode numbers and GUIDED behaviour would differ")
                    return
            time.sleep(0.01)
        hint = " (signing key mismatch?)" if cfg.signing_key is not None else ""
        raise LinkError(f"no autopilot heartbeat on {cfg.connect} within {cfg.heartbeat_timeout_s:g} s{hint}")

    def _prepare(self) -> None:
        cfg, s = self.config, self.session
        rate_us = 1e6 / cfg.telemetry_rate_hz
        for msg_id, interval in ((mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, rate_us),
                                 (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 5e5)):
            result = s.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval, timeout_s=1.0, retries=5)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                self.out(f"warning: SET_MESSAGE_INTERVAL {msg_id} answered "
                         f"{MAV_RESULT_NAMES.get(result, 'nothing') if result is not None else 'nothing'}")
        if not s.wait(lambda: s.tel.position_seq >= 3, 5.0):
            raise LinkError("no GLOBAL_POSITION_INT telemetry after requesting it at "
                            f"{cfg.telemetry_rate_hz:g} Hz")
        self._check_clock()
        self._check_rate()
        self._read_params()
        if cfg.set_params:
            self._set_params()
        self._configure_from_vehicle()
        self._preflight()
        self._enter_flight()
        self._home()
        self.log = _CsvLog(cfg.log_path) if cfg.log_path is not None else None

    def _check_clock(self) -> None:
        s = self.session
        s.wait(lambda: s.speedup_measured() is not None, 2.0)
        measured = s.speedup_measured()
        if measured is not None and abs(measured / self.config.speedup - 1.0) > 0.3:
            raise FlightStop(EXIT_PREFLIGHT_REFUSED,
                             f"the vehicle's clock runs {measured:.2f}x the wall clock but --speedup is "
                             f"{self.config.speedup:g}; use --speedup only against the emulator, with its value")

    def _check_rate(self) -> None:
        s = self.session
        seq0, t0 = s.tel.position_seq, s.now()
        s.wait(lambda: False, 1.0)
        rate = (s.tel.position_seq - seq0) / max(s.now() - t0, 1e-3)
        self.out(f"GLOBAL_POSITION_INT at {rate:.1f} Hz")
        if rate < 4.0:
            raise LinkError(f"position telemetry arrives at {rate:.1f} Hz, below the 5 Hz the controller needs "
                            "(check SRx_POSITION / MAV_CMD_SET_MESSAGE_INTERVAL, or the link's bandwidth)")

    def _read_params(self) -> None:
        s = self.session
        for name in LIMIT_PARAMS:
            for _ in range(3):
                s.ep.send(s.ep.conn.mav.param_request_read_encode(s.ep.target_system, s.ep.target_component,
                                                                  name.encode(), -1))
                if s.wait(lambda: name in s.tel.params, 1.0):
                    break
            if name not in s.tel.params:
                self.out(f"warning: autopilot did not report {name}; assuming the ArduCopter default "
                         f"{ARDUCOPTER_DEFAULTS[name]:g}")
        shown = ", ".join(f"{n}={s.tel.params[n]:g}" for n in LIMIT_PARAMS if n in s.tel.params)
        self.out(f"autopilot parameters: {shown}")

    def _set_params(self) -> None:
        s = self.session
        if s.tel.mode == GUIDED:
            self.out("note: the vehicle is already in GUIDED; ArduCopter applies these parameters at the next "
                     "GUIDED entry, not to this flight's velocity shaping")
        for name, value in self.config.set_params.items():
            s.tel.params.pop(name, None)
            s.ep.send(s.ep.conn.mav.param_set_encode(s.ep.target_system, s.ep.target_component, name.encode(),
                                                     float(value), mavlink.MAV_PARAM_TYPE_REAL32))
            if not s.wait(lambda: name in s.tel.params, 3.0) or not math.isclose(s.tel.params[name], value,
                                                                                rel_tol=1e-5, abs_tol=1e-6):
                raise LinkError(f"PARAM_SET {name}={value:g} not confirmed by the autopilot")
            self.out(f"set {name} = {value:g}")

    def _configure_from_vehicle(self) -> None:
        cfg, s = self.config, self.session
        self.vehicle = vehicle_params_from_autopilot({**ARDUCOPTER_DEFAULTS, **s.tel.params})
        alt_amsl = s.tel.amsl_alt_m if math.isfinite(s.tel.amsl_alt_m) else 0.0
        reachable = float(max_level_speed_mps(self.vehicle, alt_amsl))
        cap = cfg.speed_margin * reachable
        wanted = float(np.max(np.asarray(cfg.controller.max_v_hor_mps, float)))
        speed = min(wanted, cap, cfg.limits.max_horizontal_mps)
        if wanted > cap:
            self.out(f"mission asks {wanted:g} m/s but the vehicle reaches {reachable:.1f} m/s at ANGLE_MAX "
                     f"{self.vehicle.angle_max_deg:g} deg: commanding {speed:.1f} m/s (beyond the lean limit "
                     "ArduCopter ignores direction changes)")
        self.speed_mps = speed
        ctrl = cfg.controller
        if ctrl.steering != "leg" or ctrl.cross_track_gain_per_s <= 0:
            gain = ctrl.cross_track_gain_per_s if ctrl.cross_track_gain_per_s > 0 else 0.2
            self.out(f"note: flying steering='leg' with cross-track gain {gain:g} /s instead of steering="
                     f"{ctrl.steering!r}, gain {ctrl.cross_track_gain_per_s:g}: ArduCopter ignores direction "
                     "changes while lean-saturated")
            ctrl = replace(ctrl, steering="leg", cross_track_gain_per_s=gain)
        self.controller_params = replace(ctrl, max_v_hor_mps=speed)
        self.limits = replace(cfg.limits, max_horizontal_mps=min(cfg.limits.max_horizontal_mps, speed))
        v_ver = float(np.max(np.asarray(ctrl.max_v_ver_mps, float)))
        if v_ver > self.limits.max_climb_mps or v_ver > self.limits.max_descent_mps:
            self.out(f"note: controller vertical limit {v_ver:g} m/s is bounded by the hard limits "
                     f"(climb {self.limits.max_climb_mps:g}, descent {self.limits.max_descent_mps:g} m/s)")

    def _preflight(self) -> None:
        from terrafollow.safety.preflight import PreflightLimits

        c, lim = self.controller_params, self.limits
        v_ver = float(np.max(np.asarray(c.max_v_ver_mps, float)))
        limits = PreflightLimits(
            target_agl_m=float(np.max(np.asarray(c.target_agl_m, float))), speed_mps=float(self.speed_mps),
            look_ahead_m=float(np.min(np.asarray(c.look_ahead_m, float))), ceiling_agl_m=lim.ceiling_agl_m,
            max_climb_mps=min(v_ver, lim.max_climb_mps), max_descent_mps=min(v_ver, lim.max_descent_mps),
            kp=float(np.max(np.asarray(c.kp, float))), stop_fraction=c.stop_fraction, period_s=c.period_s,
            acceptance_radius_m=c.acceptance_radius_m, min_clearance_m=lim.min_clearance_m)
        verdict = self.preflight(self.terrain, self.mission, limits, self.vehicle)
        for finding in verdict.reasons:
            self.out(f"pre-flight: {finding.line()}")
        if verdict.ok:
            self.out("pre-flight check: ok")
            return
        reasons = "; ".join(f.message for f in verdict.errors) or "; ".join(str(f) for f in verdict.reasons)
        if self.config.force:
            self.out(f"pre-flight check REFUSED the mission, flying anyway (--force): {reasons}")
            return
        raise FlightStop(EXIT_PREFLIGHT_REFUSED, f"pre-flight check refused the mission: {reasons}")

    def _enter_flight(self) -> None:
        cfg, s = self.config, self.session
        tel = s.tel
        airborne = tel.armed and math.isfinite(tel.relative_alt_m) and tel.relative_alt_m > 1.0
        if airborne:
            if tel.mode != GUIDED:
                raise FlightStop(EXIT_PREFLIGHT_REFUSED,
                                 f"vehicle is flying in {_mode_name(tel.mode)}, not GUIDED: terrafollow does not take "
                                 "control from another mode; switch to GUIDED first")
            if tel.relative_alt_m < self.limits.min_clearance_m:
                self.out(f"vehicle is {tel.relative_alt_m:.1f} m above home, below the minimum clearance: "
                         "the limits will climb first")
            self.out(f"taking over the vehicle in GUIDED at {tel.relative_alt_m:.1f} m above home")
            return
        if not cfg.takeoff:
            raise FlightStop(EXIT_PREFLIGHT_REFUSED,
                             f"vehicle is {'armed' if tel.armed else 'disarmed'} on the ground in {_mode_name(tel.mode)}: "
                             "use --takeoff, or take off and switch to GUIDED first")
        self._takeoff()

    def _set_mode(self, mode: int) -> None:
        s = self.session
        result = s.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        if result != mavlink.MAV_RESULT_ACCEPTED or not s.wait(lambda: s.tel.mode == mode, 3.0):
            raise LinkError(f"autopilot refused mode {_mode_name(mode)} "
                            f"({MAV_RESULT_NAMES.get(result, 'no answer') if result is not None else 'no answer'})")

    def _takeoff(self) -> None:
        cfg, s = self.config, self.session
        agl = float(np.max(np.asarray(cfg.controller.target_agl_m, float)))
        if s.tel.mode != GUIDED:
            self._set_mode(GUIDED)
            self.out("mode GUIDED")
        end = s.now() + cfg.arm_timeout_s
        while not s.tel.armed:
            if s.tel.mode != GUIDED:
                raise FlightStop(EXIT_PILOT_TAKEOVER, f"mode changed to {_mode_name(s.tel.mode)} while arming")
            n_text = len(s.tel.texts)
            result = s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=2.0, retries=1)
            if result == mavlink.MAV_RESULT_ACCEPTED and s.wait(lambda: s.tel.armed, 2.0):
                break
            why = "; ".join(s.tel.texts[n_text:]) or "no STATUSTEXT"
            answer = MAV_RESULT_NAMES.get(result, str(result)) if result is not None else "no COMMAND_ACK"
            if s.now() >= end:
                raise LinkError(f"arming refused for {cfg.arm_timeout_s:g} s ({answer}: {why})")
            self.out(f"arming refused ({answer}: {why}); retrying, up to {end - s.now():.0f} s more")
            s.wait(lambda: False, 2.0)
        self.out("armed")
        result = s.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, agl)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"take-off refused ({MAV_RESULT_NAMES.get(result, 'no answer') if result is not None else 'no answer'})")
        self.out(f"taking off to {agl:g} m above home")
        end = s.now() + cfg.takeoff_timeout_s
        while s.now() < end:
            s.pump()
            if s.tel.mode != GUIDED:
                raise FlightStop(EXIT_PILOT_TAKEOVER, f"mode changed to {_mode_name(s.tel.mode)} during take-off")
            if not s.tel.armed:
                raise FlightStop(EXIT_PILOT_TAKEOVER, "vehicle disarmed during take-off")
            if s.now() - s.tel.position_t > cfg.telemetry_lost_s:
                raise FlightStop(EXIT_LINK_LOST, "telemetry lost during take-off")
            if s.tel.relative_alt_m >= 0.95 * agl:
                self.out(f"take-off complete at {s.tel.relative_alt_m:.1f} m")
                return
            time.sleep(0.02 / cfg.speedup)
        raise LinkError(f"take-off did not reach {0.95 * agl:.0f} m within {cfg.takeoff_timeout_s:g} s")

    def _home(self) -> None:
        s = self.session
        s.tel.home = None
        for _ in range(5):  # the request, its ACK or the answer may be lost
            result = s.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                               timeout_s=1.0, retries=1)
            if s.wait(lambda: s.tel.home is not None, 1.0 if result is not None else 0.0):
                break
        if s.tel.home is None:
            raise LinkError("the autopilot did not report HOME_POSITION; cannot place its relative altitude on the DEM")
        lat, lon, alt = s.tel.home
        try:
            self.ground_home_m = float(self.terrain.height_m(lat, lon))
        except TerrafollowError as exc:
            raise FlightStop(EXIT_PREFLIGHT_REFUSED, f"home {lat:.7f}, {lon:.7f} has no DEM height: {exc}") from None
        self.out(f"home {lat:.7f}, {lon:.7f}: DEM ground {self.ground_home_m:.1f} m, autopilot home altitude "
                 f"{alt:.1f} m AMSL; altitude source: {self.config.altitude_source}"
                 + (" (DEM at home + relative altitude)" if self.config.altitude_source == "relative" else ""))

    # -------------------------------------------------------------- flight
    def _altitude(self) -> float:
        tel = self.session.tel
        if self.config.altitude_source == "relative":
            return self.ground_home_m + tel.relative_alt_m
        return tel.amsl_alt_m

    def _ground_under(self, east: float, north: float) -> float | None:
        h, ok = self.terrain.heights_local_m(self.frame, np.array([east]), np.array([north]), with_mask=True)
        return float(h[0]) if bool(ok[0]) and math.isfinite(float(h[0])) else None

    def _stopping_point(self, east: float, north: float) -> tuple[float, float] | None:
        """Where the vehicle would stop if braking now (WPNAV_ACCEL, plus 0.5 s of reaction and
        the 3 m GNSS budget), along its velocity; None when hovering."""
        vn, ve, _ = self.session.tel.v_ned_mps
        speed = math.hypot(vn, ve)
        if not speed > 0.5:
            return None
        dist = speed**2 / (2.0 * self.vehicle.wpnav_accel_mps2) + 0.5 * speed + 3.0
        return east + ve / speed * dist, north + vn / speed * dist

    def _check_pilot(self) -> None:
        tel = self.session.tel
        if tel.mode != GUIDED:
            raise FlightStop(EXIT_PILOT_TAKEOVER, f"pilot takeover: mode is now {_mode_name(tel.mode)}; "
                                                  "commands stopped, not switching back")
        if not tel.armed:
            raise FlightStop(EXIT_PILOT_TAKEOVER, "vehicle disarmed; commands stopped")

    def _send(self, v_east: float, v_north: float, v_up: float) -> None:
        s = self.session
        s.ep.send(encode_velocity(s.ep, int(s.now() * 1000.0), v_north, v_east, -v_up))

    def _control_loop(self) -> None:
        cfg, s = self.config, self.session
        ctrl = TerrainFollowingController(self.controller_params, Route.from_mission(self.mission, self.frame),
                                          self.terrain.local_ground(self.frame), n=1)
        period = self.controller_params.period_s
        t0 = s.now()
        tick = 0
        last_pos: tuple[float, float, int, int] | None = None  # east, north, time_boot_ms, seq
        reach = float(max_level_speed_mps(self.vehicle, 0.0))
        self.out(f"following the mission: {self.mission.length_m:.0f} m at up to {self.speed_mps:.1f} m/s, "
                 f"{float(np.max(np.asarray(self.controller_params.target_agl_m))):g} m above ground")
        while True:
            scheduled = t0 + tick * period
            s.sleep_until(scheduled)
            w_start = time.monotonic()
            self._late = max(0.0, (s.now() - scheduled) / cfg.speedup)
            missed = int((s.now() - scheduled) // period)
            if missed > 0:  # an overrun: skip the missed ticks instead of sending a burst to catch up
                self.overruns += 1
                tick += missed
            tick += 1
            s.pump()
            self._check_pilot()
            now = s.now()
            t = now - t0
            if cfg.max_time_s is not None and t > cfg.max_time_s:
                self._safety_stop(f"time limit {cfg.max_time_s:g} s reached", None)
            tel = s.tel
            age = now - tel.position_t
            if age > cfg.telemetry_lost_s:
                raise FlightStop(EXIT_LINK_LOST, f"no fresh telemetry for {age:.1f} s: stopped commanding; the "
                                                 "autopilot's own failsafe (GUID_TIMEOUT brake, FS_GCS) is in charge")
            east, north = (float(v) for v in self.frame.to_local(tel.lat_deg, tel.lon_deg))
            alt = self._altitude()
            under = self._ground_under(east, north)
            row = self._row(t, east, north, alt, under, age)
            if age > cfg.telemetry_hold_s:
                self._send(0.0, 0.0, 0.0)
                row.update(state="hold", limit="stale telemetry")
                self._write(row, w_start)
                continue
            if last_pos is not None and tel.position_seq != last_pos[3]:
                dt = max(((tel.boot_ms or 0) - last_pos[2]) * 1e-3, 1e-3)  # autopilot sample times
                jump = math.hypot(east - last_pos[0], north - last_pos[1])
                allowed = 1.5 * reach * dt + 3.0
                if jump > allowed:
                    self._write(row, w_start)
                    self._safety_stop(f"GNSS position jump of {jump:.0f} m in {dt:.2f} s (at most {allowed:.0f} m "
                                      "is physically possible)", self.last_ground_m)
            last_pos = (east, north, tel.boot_ms or 0, tel.position_seq)
            if under is not None:
                self.last_ground_m = under
            if under is None:
                self._write(row, w_start)
                self._safety_stop(f"vehicle at {tel.lat_deg:.6f}, {tel.lon_deg:.6f} is over ground the DEM does "
                                  "not cover (or a void)", self.last_ground_m)
            probe = self._stopping_point(east, north)
            if probe is not None and self._ground_under(*probe) is None:
                self._write(row, w_start)
                self._safety_stop("the DEM does not cover the ground within stopping distance ahead "
                                  f"({math.hypot(probe[0] - east, probe[1] - north):.0f} m)", under)
            if tel.battery_warning or 0 <= tel.battery_pct < cfg.min_battery_pct:
                self._write(row, w_start)
                why = tel.battery_warning or f"battery {tel.battery_pct} % < {cfg.min_battery_pct:g} %"
                self._safety_stop(f"low battery ({why})", under, land=True)
            cmd = ctrl.step(Observation(np.array([east]), np.array([north]), np.array([alt])))
            if not bool(cmd.terrain_valid[0]):
                self._write(row, w_start)
                self._safety_stop("look-ahead point over ground the DEM does not cover (or a void)", under)
            lim = limit_command(float(cmd.v_east_mps[0]), float(cmd.v_north_mps[0]), float(cmd.v_up_mps[0]),
                                None if under is None else alt - under, self.limits)
            self._send(lim.v_east_mps, lim.v_north_mps, lim.v_up_mps)
            row.update(error_m=float(cmd.error_m[0]), reference_m=float(cmd.reference_m[0]),
                       v_cmd_east_mps=lim.v_east_mps, v_cmd_north_mps=lim.v_north_mps, v_cmd_up_mps=lim.v_up_mps,
                       waypoint_index=float(cmd.waypoint_index[0]), horizontal_stop=float(cmd.horizontal_stop[0]),
                       cross_track_m=float(cmd.cross_track_m[0]), limit=";".join(lim.reasons))
            if bool(cmd.complete[0]):
                self._send(0.0, 0.0, 0.0)
                row.update(state="complete", v_cmd_east_mps=0.0, v_cmd_north_mps=0.0, v_cmd_up_mps=0.0)
                self._write(row, w_start)
                return
            self._write(row, w_start)

    def _row(self, t: float, east: float, north: float, alt: float, under: float | None, age: float) -> dict:
        tel = self.session.tel
        vn, ve, vd = tel.v_ned_mps
        power = tel.voltage_v * tel.current_a if math.isfinite(tel.voltage_v * tel.current_a) else math.nan
        if math.isfinite(power):
            self.energy_j += power * self.controller_params.period_s
        ground = math.nan if under is None else under
        row = dict(t_s=float(t), lat_deg=float(tel.lat_deg), lon_deg=float(tel.lon_deg), east_m=east, north_m=north,
                   ground_m=float(ground), alt_m=float(alt), agl_m=float(alt - ground), v_east_mps=float(ve),
                   v_north_mps=float(vn), v_up_mps=float(-vd), power_w=float(power), energy_j=float(self.energy_j),
                   v_cmd_east_mps=0.0, v_cmd_north_mps=0.0, v_cmd_up_mps=0.0, horizontal_stop=0.0,
                   state="follow", mode=_mode_name(tel.mode), telemetry_age_s=float(age),
                   relative_alt_m=float(tel.relative_alt_m), amsl_alt_m=float(tel.amsl_alt_m),
                   battery_pct=float(tel.battery_pct), limit="", alt_source=self.config.altitude_source)
        row.update(error_m=math.nan, reference_m=math.nan, cross_track_m=math.nan,
                   waypoint_index=float(self.last_row.get("waypoint_index", 0.0)))
        return row

    def _write(self, row: dict, w_start: float) -> None:
        work = time.monotonic() - w_start
        self.timing.append((self._late, work))
        row.update(loop_late_s=float(self._late), loop_work_s=float(work))
        self.last_row = row
        self.rows += 1
        if self.log is not None:
            self.log.write(row)

    def _safety_stop(self, reason: str, ground_m: float | None, land: bool = False) -> None:
        """Zero horizontal velocity; climb to a safe height if below it (never descend); hold; exit 13."""
        cfg, s = self.config, self.session
        agl_target = float(np.max(np.asarray(self.controller_params.target_agl_m, float)))
        alt = self._altitude()
        safe_alt = max(alt, ground_m + agl_target) if ground_m is not None else alt
        self.out(f"SAFETY STOP: {reason}; holding" + (f", climbing to {safe_alt:.0f} m" if safe_alt > alt + 0.5 else ""))
        period = self.controller_params.period_s
        t_end = s.now() + cfg.stop_hold_s
        t_next = s.now()
        while s.now() < t_end:
            s.sleep_until(t_next)
            t_next += period
            w_start = time.monotonic()
            self._late = max(0.0, (s.now() - t_next + period) / cfg.speedup)
            s.pump()
            self._check_pilot()
            fresh = s.now() - s.tel.position_t <= cfg.telemetry_hold_s
            alt = self._altitude()
            v_up = 0.0
            if fresh and alt < safe_alt - 0.5:
                v_up = min(self.limits.max_climb_mps, max(self.limits.clearance_climb_mps, 0.5 * (safe_alt - alt)))
            self._send(0.0, 0.0, v_up)
            row = dict(self.last_row)
            row.update(t_s=float(row.get("t_s", 0.0)) + period, alt_m=float(alt), v_cmd_east_mps=0.0,
                       v_cmd_north_mps=0.0, v_cmd_up_mps=v_up, state="stop", limit=reason[:60],
                       telemetry_age_s=float(s.now() - s.tel.position_t), mode=_mode_name(s.tel.mode))
            self._write(row, w_start)
        if land:
            self._land(reason)
            raise FlightStop(EXIT_SAFETY_STOP, f"safety stop: {reason}; landing (LAND)")
        raise FlightStop(EXIT_SAFETY_STOP, f"safety stop: {reason}; vehicle holding in GUIDED, pilot to take over")

    def _land(self, why: str) -> None:
        s = self.session
        self._send(0.0, 0.0, 0.0)
        result = s.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.out("MAV_CMD_NAV_LAND not accepted; switching to LAND mode")
            self._set_mode(COPTER_MODES["LAND"])
        self.out(f"landing ({why})")
