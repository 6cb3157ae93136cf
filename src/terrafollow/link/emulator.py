"""A MAVLink vehicle that behaves like ArduCopter's GUIDED subset, driven by ``Multicopter``.

It speaks MAVLink 2 over a real socket (``udpout:``, ``tcpin:`` or any pymavlink URL) as system 1,
component 1 (MAV_COMP_ID_AUTOPILOT1), HEARTBEAT type QUADROTOR / autopilot ARDUPILOTMEGA with
ArduCopter mode numbers in ``custom_mode``. What it does, after ArduCopter:

- arming (MAV_CMD_COMPONENT_ARM_DISARM) is refused with COMMAND_ACK FAILED and the STATUSTEXT
  "Arm: Need Position Estimate" until ``prearm_delay_s`` after boot; arming sets home; an armed
  vehicle left on the ground disarms after DISARM_DELAY;
- MAV_CMD_NAV_TAKEOFF only in GUIDED, armed and landed; MAV_CMD_NAV_LAND switches to LAND;
- SET_MODE and MAV_CMD_DO_SET_MODE; every mode change sends a HEARTBEAT at once;
- SET_POSITION_TARGET_GLOBAL_INT velocity setpoints (NED) are obeyed only in GUIDED; the model
  keeps the last one GUID_TIMEOUT, then brakes; LOITER, BRAKE, POSHOLD, ALT_HOLD hold position;
  LAND descends at LAND_SPEED and disarms on the ground; RTL climbs to RTL_ALT, returns and lands;
- MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE, PARAM_REQUEST_READ/LIST, PARAM_SET; a
  parameter set while in a mode takes effect at the next mode entry (ArduCopter re-initialises
  its position controller from the parameters at mode entry);
- GLOBAL_POSITION_INT, SYS_STATUS (battery), HOME_POSITION, LOCAL_POSITION_NED, STATUSTEXT.

Time runs ``speedup`` times faster than the wall clock; ``time_boot_ms`` is vehicle time.
Faults (:class:`Faults`) are timed in vehicle seconds after the first GUIDED velocity setpoint.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.geodesy import LocalFrame
from terrafollow.link.autopilot import ARDUCOPTER_DEFAULTS, vehicle_params_from_autopilot
from terrafollow.link.mav import COPTER_MODES, MODE_NAMES, Endpoint, mavlink, mavutil, open_endpoint, param_name

_GUIDED_FLAG_MODES = {"AUTO", "RTL", "LOITER", "AVOID_ADSB", "GUIDED", "CIRCLE", "POSHOLD", "BRAKE", "SMART_RTL"}
_VEL_IGNORE_BITS = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_POS_IGNORE_BITS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_DEFAULT_INTERVALS_S = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.5,
}
_STREAMABLE = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
               mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
               mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_ATTITUDE}
_BATTERY_FULL_V = 16.8   # 4S LiPo, V
_BATTERY_EMPTY_V = 13.2
_LOW_BATTERY_PCT = 10


@dataclass(frozen=True)
class Faults:
    """Faults the emulator injects; times in vehicle seconds after the first GUIDED velocity setpoint.

    loss_fraction: each message, either way, is dropped with this probability.
    delay_s: every outgoing message is delayed by this long.
    link_drop_at_s / link_drop_for_s: nothing goes either way during this window.
    freeze_at_s / freeze_for_s: GLOBAL_POSITION_INT repeats the same content (same time_boot_ms).
    pilot_mode_at_s / pilot_mode: the pilot switches to this mode (RC mode switch).
    gnss_jump_at_s / gnss_jump_m: the reported position jumps this far east and stays offset.
    low_battery_at_s: the battery reads 10 % and the autopilot warns "Battery 1 is low".
    """

    loss_fraction: float = 0.0
    delay_s: float = 0.0
    link_drop_at_s: float | None = None
    link_drop_for_s: float = math.inf
    freeze_at_s: float | None = None
    freeze_for_s: float = math.inf
    pilot_mode_at_s: float | None = None
    pilot_mode: str = "LOITER"
    gnss_jump_at_s: float | None = None
    gnss_jump_m: float = 60.0
    low_battery_at_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss_fraction < 1.0:
            raise ConfigurationError(f"fault loss_fraction must be in [0, 1), got {self.loss_fraction!r}")
        if not self.delay_s >= 0:
            raise ConfigurationError(f"fault delay_s must be >= 0, got {self.delay_s!r}")
        if self.pilot_mode.upper() not in COPTER_MODES:
            raise ConfigurationError(f"fault pilot_mode {self.pilot_mode!r} is not an ArduCopter mode")


@dataclass(frozen=True)
class EmulatorConfig:
    """Where the emulator listens and how it starts.

    listen: pymavlink URL (``udpout:127.0.0.1:14550`` to a GCS listening, ``tcpin:127.0.0.1:5760`` as SITL).
    home_lat_deg, home_lon_deg: WGS84 degrees; home_alt_m: ground height at home, m AMSL (DEM datum).
    speedup: vehicle seconds per wall second (1 = real time).
    prearm_delay_s: vehicle seconds after boot before arming is allowed (SITL: ~40 s of EKF start).
    params: ArduPilot parameter overrides (ArduPilot units).
    airborne_agl_m: start armed, hovering this high above home in ``airborne_mode`` (None: disarmed on
        the ground in STABILIZE).
    step_s: physics step, vehicle seconds.
    """

    listen: str
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float = 0.0
    speedup: float = 1.0
    prearm_delay_s: float = 0.0
    params: dict[str, float] = field(default_factory=dict)
    airborne_agl_m: float | None = None
    airborne_mode: str = "GUIDED"
    signing_key: bytes | None = None
    faults: Faults = Faults()
    step_s: float = 0.05

    def __post_init__(self) -> None:
        if not (self.speedup > 0 and math.isfinite(self.speedup)):
            raise ConfigurationError(f"emulator speedup must be > 0, got {self.speedup!r}")
        if not 0 < self.step_s <= 0.1:
            raise ConfigurationError(f"emulator step_s must be in (0, 0.1] s, got {self.step_s!r}")
        if self.airborne_mode not in COPTER_MODES:
            raise ConfigurationError(f"emulator airborne_mode {self.airborne_mode!r} is not an ArduCopter mode")
        unknown = sorted(set(self.params) - set(ARDUCOPTER_DEFAULTS))
        if unknown:
            raise ConfigurationError(f"emulator: unknown parameters {unknown}; known: {sorted(ARDUCOPTER_DEFAULTS)}")


@dataclass(frozen=True)
class TruthSample:
    """The emulated vehicle's true state at one physics step (heights m AMSL, DEM datum)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    ground_m: float
    mode: str
    armed: bool


GroundFunction = Callable[[float, float], float]
"""``ground(lat_deg, lon_deg) -> height m AMSL`` for touchdown; default: flat at home height."""


class Emulator:
    """The emulated vehicle; ``start()`` runs it on a thread, ``stop()`` ends it (also a context manager).

    ``truth`` lists :class:`TruthSample` every 0.2 vehicle seconds; ``events`` lists (t_s, text) of
    what happened (mode changes, faults, commands refused).
    """

    def __init__(self, config: EmulatorConfig, ground: GroundFunction | None = None) -> None:
        from terrafollow.vehicle import Multicopter  # the project's model of ArduCopter GUIDED

        self._Multicopter = Multicopter
        self.config = config
        self.frame = LocalFrame(config.home_lat_deg, config.home_lon_deg)
        self._ground_fn = ground
        self._last_ground_m = float(config.home_alt_m)
        self._off_dem = False
        self.params: dict[str, float] = {**ARDUCOPTER_DEFAULTS, **config.params}
        self._rng = np.random.default_rng(config.faults.seed)
        self.truth: list[TruthSample] = []
        self.events: list[tuple[float, str]] = []
        self.t_s = 0.0
        self.armed = False
        self.mode = "STABILIZE"
        self.home_enu = np.array([0.0, 0.0, config.home_alt_m])
        self.landed = True
        self._setpoint_t0: float | None = None
        self._last_setpoint_t = -math.inf
        self._hold_enu: np.ndarray | None = None
        self._takeoff_alt_m: float | None = None
        self._armed_on_ground_t = 0.0
        self._rtl_phase = ""
        self._intervals = dict(_DEFAULT_INTERVALS_S)
        self._next_send: dict[int, float] = {}
        self._frozen_gpi: mavlink.MAVLink_message | None = None
        self._pilot_done = self._jump_active = self._battery_low = False
        self._outbox: deque[tuple[float, mavlink.MAVLink_message]] = deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ep: Endpoint | None = None
        self.setpoints_received = 0
        self.error: Exception | None = None
        self.setpoints_ignored = 0
        self._make_vehicle(np.array([0.0, 0.0, config.home_alt_m]))
        if config.airborne_agl_m is not None:
            self._make_vehicle(np.array([0.0, 0.0, config.home_alt_m + config.airborne_agl_m]))
            self.armed, self.mode, self.landed = True, config.airborne_mode, False
            self._hold_enu = self._veh.position_m[0].copy()

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> Emulator:
        """Open the socket and run on a daemon thread."""
        self._ep = open_endpoint(self.config.listen, source_system=1, source_component=1,
                                 key=self.config.signing_key)
        self._thread = threading.Thread(target=self._run, name="terrafollow-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """End the thread and close the socket; re-raises an error that stopped the emulator."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._ep is not None:
            self._ep.close()
        if self.error is not None:
            raise RuntimeError(f"the emulator failed: {self.error!r}") from self.error

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(self) -> None:
        """Run in the calling thread until interrupted (the CLI)."""
        self._ep = open_endpoint(self.config.listen, source_system=1, source_component=1,
                                 key=self.config.signing_key)
        try:
            self._run()
        finally:
            self._ep.close()

    # ----------------------------------------------------------------- model
    def _make_vehicle(self, position_enu: np.ndarray) -> None:
        """(Re)build the vehicle model, hovering at ``position_enu``, from the current parameters."""
        old = getattr(self, "_veh", None)
        if old is not None:
            self._energy_offset_j += float(old.energy_j[0])
        else:
            self._energy_offset_j = 0.0
        self._vparams = vehicle_params_from_autopilot(self.params)
        self._veh = self._Multicopter(self._vparams, position_m=np.asarray(position_enu, float).reshape(1, 3))
        self._built_params = dict(self.params)
        self._cmd_enu = np.zeros(3)

    def _command_velocity(self, v_enu: np.ndarray) -> None:
        self._cmd_enu = np.asarray(v_enu, float).reshape(3)
        self._veh.set_velocity_command(self._cmd_enu[None])

    def _place(self, position_enu: np.ndarray) -> None:
        """Put the vehicle at rest at ``position_enu`` (touchdown)."""
        self._make_vehicle(position_enu)

    def ground_m(self, east_m: float, north_m: float) -> float:
        """Ground height under a local point, m AMSL; off the DEM (or on a void) the last known one."""
        if self._ground_fn is None:
            return float(self.config.home_alt_m)
        lat, lon = self.frame.to_geodetic(east_m, north_m)
        try:
            self._last_ground_m = float(self._ground_fn(float(lat), float(lon)))
        except TerrafollowError:
            if not self._off_dem:
                self._event("vehicle over ground the emulator's DEM does not cover: keeping the last ground height")
            self._off_dem = True
            return self._last_ground_m
        self._off_dem = False
        return self._last_ground_m

    def _event(self, text: str) -> None:
        self.events.append((self.t_s, text))

    def _set_mode(self, name: str, reason: str) -> bool:
        if name not in COPTER_MODES:
            return False
        self.mode = name
        if self.params != self._built_params:  # parameters take effect at mode entry
            self._make_vehicle(self._veh.position_m[0])
        self._hold_enu = self._veh.position_m[0].copy()
        self._takeoff_alt_m = None
        self._last_setpoint_t = -math.inf
        self._rtl_phase = "climb"
        self._event(f"mode {name} ({reason})")
        self._next_send[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = self.t_s  # ArduPilot sends a heartbeat at once
        return True

    def _hold_velocity(self, target: np.ndarray, max_h: float, max_up: float, max_dn: float) -> np.ndarray:
        err = target - self._veh.position_m[0]
        v = np.array([err[0], err[1], err[2]]) * self._vparams.psc_posxy_p
        h = math.hypot(v[0], v[1])
        if h > max_h:
            v[:2] *= max_h / h
        v[2] = float(np.clip(v[2], -max_dn, max_up))
        return v

    def _physics(self, dt: float) -> None:
        vp = self._vparams
        pos = self._veh.position_m[0]
        self._faults_tick()
        if not self.armed:
            self._command_velocity(np.zeros((1, 3)))
        elif self.mode == "GUIDED":
            if self._takeoff_alt_m is not None:
                target = np.array([self._hold_enu[0], self._hold_enu[1], self._takeoff_alt_m])
                self._command_velocity(self._hold_velocity(target, 1.0, vp.wpnav_speed_up_mps, 1.0)[None])
                if abs(pos[2] - self._takeoff_alt_m) < 0.2:
                    self._event("takeoff complete")
                    self._takeoff_alt_m = None
                    self._hold_enu = pos.copy()
            elif self._last_setpoint_t == -math.inf:
                hold = np.zeros(3) if self.landed else self._hold_velocity(self._hold_enu, 2.0, 1.0, 1.0)
                self._command_velocity(hold[None])
        elif self.mode == "LAND":
            v = self._hold_velocity(self._hold_enu, 2.0, 1.0, 1.0)
            v[2] = -self.params["LAND_SPEED"] / 100.0
            self._command_velocity(v[None])
        elif self.mode == "RTL":
            self._rtl(pos)
        else:
            hold = np.zeros(3) if self.landed else self._hold_velocity(self._hold_enu, 5.0, 2.5, 1.5)
            self._command_velocity(hold[None])
        if self.armed and (not self.landed or self._cmd_enu[2] > 0):
            self._veh.advance(dt)
        pos = self._veh.position_m[0]
        ground = self.ground_m(pos[0], pos[1])
        v_up = float(self._veh.velocity_mps[0, 2])
        if pos[2] < ground - 1e-6 or (pos[2] <= ground and v_up < 0.0):
            if not self.landed:
                self._event(f"touchdown, v_up {v_up:+.2f} m/s")
            self._place(np.array([pos[0], pos[1], ground]))
            self.landed = True
        elif pos[2] > ground + 0.3:
            self.landed = False
        if self.armed and self.landed and (self.mode == "LAND" or (self.mode == "RTL" and self._rtl_phase == "land")):
            self.armed = False
            self._event("disarmed after landing")
            self._next_send[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = self.t_s
        if self.armed and self.landed and self._takeoff_alt_m is None:
            self._armed_on_ground_t += dt
            if self._armed_on_ground_t > self.params["DISARM_DELAY"]:
                self.armed = False
                self._event("auto-disarm: armed on the ground without take-off")
                self._next_send[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = self.t_s
        else:
            self._armed_on_ground_t = 0.0
        self.t_s += dt
        if not self.truth or self.t_s - self.truth[-1].t_s >= 0.2 - 1e-9:
            lat, lon = self.frame.to_geodetic(pos[0], pos[1])
            self.truth.append(TruthSample(self.t_s, float(lat), float(lon), float(pos[2]),
                                          self.ground_m(pos[0], pos[1]), self.mode, self.armed))

    def _rtl(self, pos: np.ndarray) -> None:
        rtl_alt = self.home_enu[2] + self.params["RTL_ALT"] / 100.0
        speed = self.params["WPNAV_SPEED"] / 100.0
        if self._rtl_phase == "climb":
            target = np.array([self._hold_enu[0], self._hold_enu[1], max(rtl_alt, self._hold_enu[2])])
            if pos[2] >= target[2] - 0.3:
                self._rtl_phase = "return"
        elif self._rtl_phase == "return":
            target = np.array([self.home_enu[0], self.home_enu[1], pos[2]])
            if math.hypot(*(target[:2] - pos[:2])) < 1.0:
                self._rtl_phase = "land"
                self._hold_enu = target.copy()
        else:
            target = np.array([self._hold_enu[0], self._hold_enu[1], pos[2] - 10.0])
        v = self._hold_velocity(target, speed, 2.5, 1.5)
        if self._rtl_phase == "land":
            v[2] = -self.params["LAND_SPEED"] / 100.0
        self._command_velocity(v[None])

    def _faults_tick(self) -> None:
        f = self.config.faults
        t = self.mission_time_s
        if t is None:
            return
        if f.pilot_mode_at_s is not None and not self._pilot_done and t >= f.pilot_mode_at_s:
            self._pilot_done = True
            self._set_mode(f.pilot_mode.upper(), "pilot RC switch")
        if f.gnss_jump_at_s is not None and not self._jump_active and t >= f.gnss_jump_at_s:
            self._jump_active = True
            self._event(f"GNSS jump {f.gnss_jump_m} m east")
        if f.low_battery_at_s is not None and not self._battery_low and t >= f.low_battery_at_s:
            self._battery_low = True
            self._event("battery low")
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                             f"Battery 1 is low {self._battery_voltage():.2f}V used {self._used_mah():.0f} mAh")

    @property
    def active_vehicle_params(self):
        """The :class:`VehicleParams` the model flies with now (parameters as of the last mode entry)."""
        return self._vparams

    @property
    def mission_time_s(self) -> float | None:
        """Vehicle seconds since the first GUIDED velocity setpoint (None before it)."""
        return None if self._setpoint_t0 is None else self.t_s - self._setpoint_t0

    def _in_window(self, at: float | None, length: float) -> bool:
        t = self.mission_time_s
        return at is not None and t is not None and at <= t < at + length

    # ----------------------------------------------------------------- battery
    def _used_mah(self) -> float:
        energy_j = self._energy_offset_j + float(self._veh.energy_j[0])
        return energy_j / (3.6 * 0.5 * (_BATTERY_FULL_V + _BATTERY_EMPTY_V))

    def _battery_pct(self) -> int:
        if self._battery_low:
            return _LOW_BATTERY_PCT
        return int(max(0.0, 100.0 * (1.0 - self._used_mah() / self.params["BATT_CAPACITY"])))

    def _battery_voltage(self) -> float:
        if self._battery_low:
            return self.params["BATT_LOW_VOLT"] - 0.1
        return _BATTERY_EMPTY_V + (_BATTERY_FULL_V - _BATTERY_EMPTY_V) * self._battery_pct() / 100.0

    # ----------------------------------------------------------------- messages out
    def _queue(self, msg: mavlink.MAVLink_message) -> None:
        self._outbox.append((self.t_s + self.config.faults.delay_s, msg))

    def _flush(self) -> None:
        f = self.config.faults
        while self._outbox and self._outbox[0][0] <= self.t_s:
            _, msg = self._outbox.popleft()
            if self._in_window(f.link_drop_at_s, f.link_drop_for_s):
                continue
            if f.loss_fraction and self._rng.random() < f.loss_fraction:
                continue
            self._ep.send(msg)

    def _statustext(self, severity: int, text: str) -> None:
        self._queue(self._ep.conn.mav.statustext_encode(severity, text.encode()[:50]))

    def _ack(self, command: int, result: int) -> None:
        self._queue(self._ep.conn.mav.command_ack_encode(command, result, 0, 0, 0, 0))

    def _boot_ms(self) -> int:
        return int(self.t_s * 1000.0) & 0xFFFFFFFF

    def _encode(self, msg_id: int) -> mavlink.MAVLink_message | None:
        mav = self._ep.conn.mav
        pos = self._veh.position_m[0]
        vel = self._veh.velocity_mps[0]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            # as GCS_MAVLINK_Copter::base_mode() and vehicle_system_status() (ArduCopter/GCS_Mavlink.cpp)
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
            if self.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if self.mode in _GUIDED_FLAG_MODES:
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            state = mavlink.MAV_STATE_STANDBY if self.landed else mavlink.MAV_STATE_ACTIVE
            if self._battery_low:
                state = mavlink.MAV_STATE_CRITICAL
            return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        base, COPTER_MODES[self.mode], state)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            f = self.config.faults
            if self._in_window(f.freeze_at_s, f.freeze_for_s):
                if self._frozen_gpi is None:
                    self._frozen_gpi = self._encode_gpi(pos, vel)
                    self._event("telemetry frozen")
                return self._frozen_gpi
            self._frozen_gpi = None
            return self._encode_gpi(pos, vel)
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0
            return mav.sys_status_encode(sensors, sensors, sensors, 200, int(self._battery_voltage() * 1000),
                                         int(float(np.asarray(self._veh.power_w).reshape(-1)[0])
                                             / self._battery_voltage() * 100), self._battery_pct(),
                                         0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon = self.frame.to_geodetic(self.home_enu[0], self.home_enu[1])
            return mav.home_position_encode(int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                                            int(round(self.home_enu[2] * 1000)), 0.0, 0.0, 0.0,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(self._boot_ms(), pos[1], pos[0], -(pos[2] - self.home_enu[2]),
                                                 vel[1], vel[0], -vel[2])
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return mav.attitude_encode(self._boot_ms(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return None

    def _encode_gpi(self, pos: np.ndarray, vel: np.ndarray) -> mavlink.MAVLink_message:
        """GLOBAL_POSITION_INT as the EKF would report it: the model's sensed (noisy, delayed) state."""
        sensed = self._veh.sense(self._rng)
        east = float(sensed.position_m[0, 0]) + (self.config.faults.gnss_jump_m if self._jump_active else 0.0)
        north = float(sensed.position_m[0, 1])
        alt = float(sensed.alt_m[0]) if not self.landed else float(pos[2])
        lat, lon = self.frame.to_geodetic(east, north)
        heading = math.degrees(math.atan2(vel[0], vel[1])) % 360.0 if math.hypot(vel[0], vel[1]) > 0.5 else 0.0
        return self._ep.conn.mav.global_position_int_encode(
            self._boot_ms(), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
            int(round(alt * 1000)), int(round((alt - self.home_enu[2]) * 1000)),
            int(round(vel[1] * 100)), int(round(vel[0] * 100)), int(round(-vel[2] * 100)), int(heading * 100))

    def _send_due(self) -> None:
        for msg_id, interval in self._intervals.items():
            due = self._next_send.get(msg_id, self.t_s)
            if self.t_s + 1e-9 >= due:
                msg = self._encode(msg_id)
                if msg is not None:
                    self._queue(msg)
                self._next_send[msg_id] = max(due + interval, self.t_s)
        # an immediate heartbeat requested by a mode change, even if the regular one is not due
        hb = mavlink.MAVLINK_MSG_ID_HEARTBEAT
        if hb not in self._intervals and self._next_send.get(hb, math.inf) <= self.t_s:
            self._queue(self._encode(hb))
            self._next_send[hb] = math.inf

    # ----------------------------------------------------------------- messages in
    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        f = self.config.faults
        if self._in_window(f.link_drop_at_s, f.link_drop_for_s):
            return
        if f.loss_fraction and self._rng.random() < f.loss_fraction:
            return
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            if msg.target_system in (0, 1):
                self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4,
                                            msg.param5, msg.param6, msg.param7])
        elif kind == "SET_MODE":
            if msg.target_system in (0, 1):
                if not self._set_mode(MODE_NAMES.get(int(msg.custom_mode), ""), "SET_MODE"):
                    self._event(f"SET_MODE {msg.custom_mode} refused")
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._setpoint(msg)
        elif kind == "PARAM_REQUEST_READ":
            name = param_name(msg)
            names = sorted(self.params)
            if msg.param_index >= 0 and not name:
                if msg.param_index < len(names):
                    self._param_value(names[msg.param_index])
            elif name in self.params:
                self._param_value(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in sorted(self.params):
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = param_name(msg)
            if name in self.params and math.isfinite(msg.param_value):
                self.params[name] = float(msg.param_value)
                self._event(f"param {name} = {msg.param_value:g} (active at next mode entry)")
                self._param_value(name)

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self._queue(self._ep.conn.mav.param_value_encode(name.encode(), float(self.params[name]),
                                                          mavlink.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)))

    def _setpoint(self, msg: mavlink.MAVLink_message) -> None:
        self.setpoints_received += 1
        if self.mode != "GUIDED" or not self.armed or self._takeoff_alt_m is not None:
            self.setpoints_ignored += 1
            return
        if msg.coordinate_frame not in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, mavlink.MAV_FRAME_GLOBAL,
                                        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            self.setpoints_ignored += 1
            return
        if (msg.type_mask & _POS_IGNORE_BITS) != _POS_IGNORE_BITS or (msg.type_mask & _VEL_IGNORE_BITS):
            self.setpoints_ignored += 1  # only the velocity-only form is emulated
            return
        if self._setpoint_t0 is None:
            self._setpoint_t0 = self.t_s
            self._event("first velocity setpoint")
        self._last_setpoint_t = self.t_s
        self._command_velocity(np.array([[msg.vy, msg.vx, -msg.vz]], dtype=float))

    def _command(self, command: int, p: list[float]) -> None:
        c = mavlink
        if command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                if self.armed:
                    self._ack(command, c.MAV_RESULT_ACCEPTED)
                elif self.t_s < self.config.prearm_delay_s:
                    self._statustext(c.MAV_SEVERITY_CRITICAL, "Arm: Need Position Estimate")
                    self._ack(command, c.MAV_RESULT_FAILED)
                    self._event("arming refused: pre-arm checks")
                elif self.mode not in ("GUIDED", "STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD"):
                    self._statustext(c.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
                    self._ack(command, c.MAV_RESULT_FAILED)
                else:
                    self.armed = True
                    self.home_enu = self._veh.position_m[0].copy()
                    self._hold_enu = self.home_enu.copy()
                    self._armed_on_ground_t = 0.0
                    self._statustext(c.MAV_SEVERITY_INFO, "Arming motors")
                    self._ack(command, c.MAV_RESULT_ACCEPTED)
                    self._event("armed")
                    self._next_send[c.MAVLINK_MSG_ID_HEARTBEAT] = self.t_s
            else:
                if self.landed or p[1] == 21196:
                    self.armed = False
                    self._ack(command, c.MAV_RESULT_ACCEPTED)
                    self._event("disarmed")
                    self._next_send[c.MAVLINK_MSG_ID_HEARTBEAT] = self.t_s
                else:
                    self._ack(command, c.MAV_RESULT_FAILED)
        elif command == c.MAV_CMD_NAV_TAKEOFF:
            if self.mode == "GUIDED" and self.armed and self.landed and p[6] > 0:
                self._hold_enu = self._veh.position_m[0].copy()
                self._takeoff_alt_m = self.home_enu[2] + float(p[6])
                self._ack(command, c.MAV_RESULT_ACCEPTED)
                self._event(f"takeoff to {p[6]:g} m")
            else:
                self._ack(command, c.MAV_RESULT_FAILED)
                self._event("takeoff refused")
        elif command == c.MAV_CMD_NAV_LAND:
            self._set_mode("LAND", "MAV_CMD_NAV_LAND")
            self._ack(command, c.MAV_RESULT_ACCEPTED)
        elif command == c.MAV_CMD_DO_SET_MODE:
            ok = int(p[0]) & c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and self._set_mode(
                MODE_NAMES.get(int(p[1]), ""), "MAV_CMD_DO_SET_MODE")
            self._ack(command, c.MAV_RESULT_ACCEPTED if ok else c.MAV_RESULT_FAILED)
        elif command == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if msg_id not in _STREAMABLE:
                self._ack(command, c.MAV_RESULT_FAILED)
                return
            if interval_us < 0:
                self._intervals.pop(msg_id, None)
            elif interval_us == 0:
                if msg_id in _DEFAULT_INTERVALS_S:
                    self._intervals[msg_id] = _DEFAULT_INTERVALS_S[msg_id]
                else:
                    self._intervals.pop(msg_id, None)
            else:
                self._intervals[msg_id] = interval_us * 1e-6
            self._next_send[msg_id] = self.t_s
            self._ack(command, c.MAV_RESULT_ACCEPTED)
        elif command in (c.MAV_CMD_REQUEST_MESSAGE, c.MAV_CMD_GET_HOME_POSITION):
            msg_id = int(p[0]) if command == c.MAV_CMD_REQUEST_MESSAGE else c.MAVLINK_MSG_ID_HOME_POSITION
            msg = self._encode(msg_id) if msg_id in _STREAMABLE else None
            self._ack(command, c.MAV_RESULT_ACCEPTED if msg is not None else c.MAV_RESULT_FAILED)
            if msg is not None:
                self._queue(msg)
        else:
            self._ack(command, c.MAV_RESULT_UNSUPPORTED)

    def _reap_closed_tcp(self) -> None:
        """In ``tcpin:`` server mode, forget a client that hung up so the next one is accepted (as SITL)."""
        conn = self._ep.conn
        port = getattr(conn, "port", None)
        if not isinstance(conn, mavutil.mavtcpin) or port is None:
            return
        try:
            readable, _, _ = select.select([port], [], [], 0)
            closed = bool(readable) and port.recv(1, socket.MSG_PEEK) == b""
        except OSError:
            closed = True
        if closed:
            port.close()
            conn.port = None
            conn.fd = conn.listen.fileno()
            self._event("ground station disconnected")

    # ----------------------------------------------------------------- main loop
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # noqa: BLE001 - surfaced through ``error`` and ``stop()``
            self.error = exc
            self._event(f"emulator stopped by an internal error: {exc!r}")
            if threading.current_thread() is threading.main_thread():
                raise

    def _loop(self) -> None:
        speed = self.config.speedup
        step = self.config.step_s
        wall0 = time.monotonic()
        t_base = self.t_s
        next_reap = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_reap:
                next_reap = time.monotonic() + 0.5
                self._reap_closed_tcp()
            for msg in self._ep.recv_all():
                self._handle(msg)
            target_t = t_base + (time.monotonic() - wall0) * speed
            while self.t_s + step <= target_t + 1e-9:
                self._physics(step)
                self._send_due()
                self._flush()
            self._flush()
            next_wall = wall0 + (self.t_s + step - t_base) / speed
            time.sleep(min(max(next_wall - time.monotonic(), 0.0005), 0.02))
