"""One MAVLink session with the autopilot: clock, message intake into a telemetry cache, commands,
and the set-up exchanges ``fly`` needs (heartbeat, message intervals, parameters, mode, home).

``Session.pump`` is the only reader of the socket; everything the autopilot reported lands in
:class:`Telemetry`, which the rest of ``fly`` reads.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from terrafollow.errors import LinkError
from terrafollow.geodesy import ardupilot_metre_scale
from terrafollow.link.autopilot import ARDUCOPTER_DEFAULTS, LIMIT_PARAMS
from terrafollow.link.config import FlyConfig
from terrafollow.link.mav import GUIDED, MAV_RESULT_NAMES, MODE_NAMES, Endpoint, command_long, mavlink, open_endpoint, param_name
from terrafollow.link.outcome import EXIT_PREFLIGHT_REFUSED, FlightStop

Printer = Callable[[str], None]


class SessionComponent(Protocol):
    """A service riding on the session (the terrain service): sees every message from the autopilot
    and may send after each read of the socket."""

    def handle(self, msg: mavlink.MAVLink_message) -> bool: ...

    def pump(self, ep: Endpoint) -> int: ...


def mode_name(mode: int | None) -> str:
    """ArduCopter mode name for a ``custom_mode`` number."""
    return "unknown" if mode is None else MODE_NAMES.get(mode, f"mode {mode}")


def result_name(result: int | None, missing: str = "no answer") -> str:
    """MAV_RESULT name for a COMMAND_ACK result, ``missing`` when there was no ACK."""
    return MAV_RESULT_NAMES.get(result, missing) if result is not None else missing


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
    has_estimate: bool = False
    battery_pct: int = -1
    voltage_v: float = math.nan
    current_a: float = math.nan
    home: tuple[float, float, float] | None = None
    params: dict[str, float] = field(default_factory=dict)
    acks: dict[int, int] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    landed_state: int | None = None
    landed_state_t: float = -math.inf
    battery_warning: str = ""
    gps_fix_type: int | None = None
    gnss_alt_m: float = math.nan     # GPS_RAW_INT's altitude (MSL), the receiver's own, not the EKF's
    gnss_v_acc_m: float = math.nan   # its vertical accuracy (NaN: not reported)
    gnss_seq: int = 0
    tilt_deg: float = math.nan       # ATTITUDE's lean from the vertical, deg: at ANGLE_MAX the vehicle can do no more
    attitude_t: float = -math.inf


class _ClockFit:
    """Running least-squares line of a clock (s) against the wall clock (s), in O(1) memory."""

    def __init__(self) -> None:
        self.origin: tuple[float, float] | None = None
        self.n, self.sw, self.sc, self.swc, self.sww, self.span_s = 0, 0.0, 0.0, 0.0, 0.0, 0.0

    def add(self, wall_s: float, clock_s: float) -> None:
        if self.origin is None:
            self.origin = (wall_s, clock_s)
        w, c = wall_s - self.origin[0], clock_s - self.origin[1]
        self.n += 1
        self.sw += w
        self.sc += c
        self.swc += w * c
        self.sww += w * w
        self.span_s = w

    def slope(self, min_span_s: float) -> float | None:
        if self.n < 3 or self.span_s < min_span_s:
            return None
        var = self.sww - self.sw * self.sw / self.n
        return (self.swc - self.sw * self.sc / self.n) / var if var > 0 else None


class Session:
    """One MAVLink session with the autopilot: clock, message intake, commands."""

    def __init__(self, config: FlyConfig, out: Printer) -> None:
        self.config = config
        self.out = out
        self.ep: Endpoint | None = None
        self.tel = Telemetry()
        self._wall0 = time.monotonic()
        self._last_gcs_heartbeat = -math.inf
        self._clock_start = _ClockFit()  # the first 2 wall s, for the clock check
        self._clock = _ClockFit()        # the whole session
        self._intervals: dict[int, float] = {}   # the shortest interval asked of each message, s
        self.components: list[SessionComponent] = []
        self.listeners: list[Callable[[mavlink.MAVLink_message], None]] = []  # see every message from the target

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
            for listener in self.listeners:
                listener(msg)
            for component in self.components:
                component.handle(msg)
        for component in self.components:
            component.pump(self.ep)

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
            tel.has_estimate = msg.lat != 0 or msg.lon != 0  # ArduPilot sends zeros before the EKF has a position
            k_east, k_north = ardupilot_metre_scale(tel.lat_deg) if tel.has_estimate else (1.0, 1.0)
            tel.v_ned_mps = (msg.vx * 0.01 / k_north, msg.vy * 0.01 / k_east, msg.vz * 0.01)   # true m/s
            tel.position_t = now
            tel.position_seq += 1
            wall = time.monotonic()
            if self._clock_start.span_s < 2.0:
                self._clock_start.add(wall, tel.boot_ms * 1e-3)
            self._clock.add(wall, tel.boot_ms * 1e-3)
        elif kind == "GPS_RAW_INT":
            tel.gps_fix_type = int(msg.fix_type)
            if msg.fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX:
                tel.gnss_alt_m = msg.alt * 1e-3
                v_acc = getattr(msg, "v_acc", 0)
                tel.gnss_v_acc_m = v_acc * 1e-3 if 0 < v_acc < 2**32 - 1 else math.nan
                tel.gnss_seq += 1
        elif kind == "ATTITUDE":
            tilt = math.cos(msg.roll) * math.cos(msg.pitch)
            tel.tilt_deg, tel.attitude_t = math.degrees(math.acos(min(max(tilt, -1.0), 1.0))), now
        elif kind == "SYS_STATUS":
            tel.battery_pct = int(msg.battery_remaining)
            tel.voltage_v = msg.voltage_battery * 1e-3 if msg.voltage_battery != 0xFFFF else math.nan
            tel.current_a = msg.current_battery * 1e-2 if msg.current_battery >= 0 else math.nan
        elif kind == "EXTENDED_SYS_STATE":
            tel.landed_state, tel.landed_state_t = int(msg.landed_state), now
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

    def command(self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 5) -> int | None:
        """COMMAND_LONG with retries until a COMMAND_ACK; the MAV_RESULT, or None without an ACK."""
        for _ in range(retries):
            self.tel.acks.pop(command, None)
            command_long(self.ep, command, *params)
            if self.wait(lambda: command in self.tel.acks, timeout_s):
                return self.tel.acks[command]
        return None

    def speedup_measured(self) -> float | None:
        """Vehicle s per wall s from the GLOBAL_POSITION_INT time stamps of the first 2 wall s: the least-squares
        slope of the autopilot's clock against their arrival, over at least 1 wall s (the two ends alone are
        thrown off by a burst: samples that waited in the socket while this process was busy arrive at once;
        over 0.3 s a 0.1 s stall of a loaded machine read 8x for 6x once)."""
        return self._clock_start.slope(min_span_s=1.0)

    def clock_rate(self) -> float | None:
        """Vehicle s per wall s over every GLOBAL_POSITION_INT since :meth:`measure_clock_from_here` (least
        squares), None before 1 wall s."""
        return self._clock.slope(min_span_s=1.0)

    def measure_clock_from_here(self) -> None:
        """Start :meth:`clock_rate`'s fit afresh: at the start of the flight, after the set-up, which may not
        read the link for a while (the preview's plan of a 5.7 km route took 54 wall s; the samples that
        waited arrive at once and read as a clock 40 % fast)."""
        self._clock = _ClockFit()

    # -------------------------------------------------------------- set-up exchanges
    def connect(self) -> None:
        """Open ``config.connect`` and wait for an autopilot's HEARTBEAT; it becomes the target."""
        cfg = self.config
        self.ep = open_endpoint(cfg.connect, source_system=cfg.source_system, source_component=cfg.source_component,
                                key=cfg.signing_key, tlog_path=cfg.tlog_path)
        self.out(f"waiting for an autopilot heartbeat on {cfg.connect} (up to {cfg.heartbeat_timeout_s:g} s)")
        end = self.now() + cfg.heartbeat_timeout_s
        while self.now() < end:
            for msg in self.ep.recv_all():
                if (msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                        and msg.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)):
                    self.ep.target_system, self.ep.target_component = msg.get_srcSystem(), msg.get_srcComponent()
                    self._take(msg, self.now())
                    kind = "ArduPilot" if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else f"autopilot {msg.autopilot}"
                    self.out(f"heartbeat from system {self.ep.target_system} ({kind}, MAV_TYPE {msg.type}), "
                             f"mode {mode_name(self.tel.mode)}, {'armed' if self.tel.armed else 'disarmed'}")
                    if cfg.signing_key is None and self.ep.conn.mav.signing.sig_count > 0:
                        raise LinkError("the autopilot signs its MAVLink messages (MAVLink 2 signing) and ignores "
                                        "unsigned commands: give its key with --signing-key")
                    if msg.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                        raise FlightStop(EXIT_PREFLIGHT_REFUSED, f"autopilot type {msg.autopilot} is not ArduPilot: "
                                                                 "mode numbers and GUIDED behaviour would differ")
                    return
            time.sleep(0.01)
        hint = " (signing key mismatch?)" if cfg.signing_key is not None else ""
        raise LinkError(f"no autopilot heartbeat on {cfg.connect} within {cfg.heartbeat_timeout_s:g} s{hint}")

    def set_up(self, set_params: dict[str, float]) -> None:
        """After the first heartbeat: telemetry streams, clock and rate checks, the autopilot's limits
        (``LIMIT_PARAMS``), then the parameters the user asked to set."""
        self.request_telemetry()
        self.check_clock()
        self.check_rate()
        self.read_params(LIMIT_PARAMS)
        if set_params:
            self.set_params(set_params)

    def request_telemetry(self) -> None:
        """GLOBAL_POSITION_INT at ``telemetry_rate_hz``, SYS_STATUS, EXTENDED_SYS_STATE (landed state) and
        ATTITUDE (the lean, for the watchdog) at 2 Hz, GPS_RAW_INT (the fix type, the receiver's altitude) at
        5 Hz; wait for positions."""
        cfg = self.config
        self.stream(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0 / cfg.telemetry_rate_hz)
        self.stream(mavlink.MAVLINK_MSG_ID_SYS_STATUS, 0.5)
        self.stream(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0.5)
        self.stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, 0.5)
        self.stream(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 0.2)
        if not self.wait(lambda: self.tel.position_seq >= 3, 5.0):
            raise LinkError("no GLOBAL_POSITION_INT telemetry after requesting it at "
                            f"{cfg.telemetry_rate_hz:g} Hz")

    def stream(self, msg_id: int, interval_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``msg_id`` every ``interval_s``, or at the shorter interval another
        component asked of it before (ATTITUDE: 2 Hz for the watchdog, twice the rangefinder's rate for its
        tilt; the autopilot keeps one interval per message, the last set). ArduPilot streams nothing on a link
        by itself beyond its SRx rates, which a companion computer's port may leave at 0."""
        interval_s = min(interval_s, self._intervals.get(msg_id, math.inf))
        self._intervals[msg_id] = interval_s
        result = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_s * 1e6, timeout_s=1.0, retries=5)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.out(f"warning: SET_MESSAGE_INTERVAL {msg_id} answered {result_name(result, 'nothing')}")

    def wait_position_estimate(self, timeout_s: float) -> None:
        """Wait until GLOBAL_POSITION_INT carries the EKF's position (ArduPilot reports lat, lon and
        altitudes 0 before it has one, ~10 s after boot on SITL); LinkError after ``timeout_s``."""
        if self.tel.has_estimate:
            return
        self.out(f"waiting for the autopilot's position estimate (up to {timeout_s:g} s)")
        if not self.wait(lambda: self.tel.has_estimate, timeout_s, poll_s=0.05):
            raise LinkError(f"the autopilot reported no position estimate within {timeout_s:g} s "
                            "(GLOBAL_POSITION_INT still at 0, 0): GNSS fix / EKF origin missing")
        self.out(f"position estimate: {self.tel.lat_deg:.7f}, {self.tel.lon_deg:.7f}, "
                 f"{self.tel.amsl_alt_m:.1f} m AMSL")

    def check_clock(self) -> None:
        """Refuse a ``speedup`` that does not match the vehicle's clock (30 % tolerance)."""
        self.wait(lambda: self.speedup_measured() is not None, 2.0 * self.config.speedup)  # 2 wall s
        measured = self.speedup_measured()
        if measured is not None and abs(measured / self.config.speedup - 1.0) > 0.3:
            raise FlightStop(EXIT_PREFLIGHT_REFUSED,
                             f"the vehicle's clock runs {measured:.2f}x the wall clock but --speedup is "
                             f"{self.config.speedup:g}; use --speedup only against the emulator, with its value")

    def check_rate(self) -> None:
        """Measure the position telemetry rate over 1 s; below 4 Hz the controller cannot run."""
        seq0, t0 = self.tel.position_seq, self.now()
        self.wait(lambda: False, 1.0)
        rate = (self.tel.position_seq - seq0) / max(self.now() - t0, 1e-3)
        self.out(f"GLOBAL_POSITION_INT at {rate:.1f} Hz")
        if rate < 4.0:
            raise LinkError(f"position telemetry arrives at {rate:.1f} Hz, below the 5 Hz the controller needs "
                            "(check SRx_POSITION / MAV_CMD_SET_MESSAGE_INTERVAL, or the link's bandwidth)")

    def read_params(self, names: tuple[str, ...]) -> None:
        """PARAM_REQUEST_READ each of ``names`` (3 tries); a missing one keeps the ArduCopter default."""
        for name in names:
            for _ in range(3):
                self.ep.send(self.ep.conn.mav.param_request_read_encode(self.ep.target_system,
                                                                        self.ep.target_component, name.encode(), -1))
                if self.wait(lambda: name in self.tel.params, 1.0):
                    break
            if name not in self.tel.params:
                self.out(f"warning: autopilot did not report {name}; assuming the ArduCopter default "
                         f"{ARDUCOPTER_DEFAULTS[name]:g}")
        shown = ", ".join(f"{n}={self.tel.params[n]:g}" for n in names if n in self.tel.params)
        self.out(f"autopilot parameters: {shown}")

    def set_params(self, values: dict[str, float]) -> None:
        """PARAM_SET each value and wait for the PARAM_VALUE confirming it."""
        if self.tel.mode == GUIDED:
            self.out("note: the vehicle is already in GUIDED; ArduCopter applies these parameters at the next "
                     "GUIDED entry, not to this flight's velocity shaping")
        for name, value in values.items():
            self.tel.params.pop(name, None)
            self.ep.send(self.ep.conn.mav.param_set_encode(self.ep.target_system, self.ep.target_component,
                                                           name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32))
            if not self.wait(lambda: name in self.tel.params, 3.0) or not math.isclose(
                    self.tel.params[name], value, rel_tol=1e-5, abs_tol=1e-6):
                raise LinkError(f"PARAM_SET {name}={value:g} not confirmed by the autopilot")
            self.out(f"set {name} = {value:g}")

    def set_mode(self, mode: int) -> None:
        """MAV_CMD_DO_SET_MODE and wait for the HEARTBEAT showing it; LinkError if refused."""
        result = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        if result != mavlink.MAV_RESULT_ACCEPTED or not self.wait(lambda: self.tel.mode == mode, 3.0):
            raise LinkError(f"autopilot refused mode {mode_name(mode)} ({result_name(result)})")

    def request_home(self) -> tuple[float, float, float]:
        """HOME_POSITION as (lat deg, lon deg, alt m AMSL), asked for up to 10 times (at 25 % loss each
        way an exchange of three messages fails 58 % of the time: 5 tries failed 6.5 % of flights)."""
        self.tel.home = None
        for _ in range(10):  # the request, its ACK or the answer may be lost
            result = self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                                  timeout_s=1.0, retries=1)
            if self.wait(lambda: self.tel.home is not None, 1.0 if result is not None else 0.0):
                break
        if self.tel.home is None:
            raise LinkError("the autopilot did not report HOME_POSITION; cannot place its relative altitude on the DEM")
        return self.tel.home
