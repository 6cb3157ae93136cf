"""Telemetry the emulator streams, as ArduCopter encodes it, and the commands that set the streams.

HEARTBEAT, SYS_STATUS (battery), GLOBAL_POSITION_INT (the model's sensed state), HOME_POSITION,
LOCAL_POSITION_NED, ATTITUDE (roll and pitch of the model's lean, yaw 0), GPS_RAW_INT (a 3-D fix once the EKF has a position) and EXTENDED_SYS_STATE (landed state, as ArduCopter's land detector) at the intervals MAV_CMD_SET_MESSAGE_INTERVAL asks for, or once
on MAV_CMD_REQUEST_MESSAGE / MAV_CMD_GET_HOME_POSITION (HOME_POSITION only once the EKF has a position).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from terrafollow.link.emulator.copter import EmulatedCopter
from terrafollow.link.emulator.dispatch import Dispatcher
from terrafollow.link.emulator.faults import FaultInjector
from terrafollow.link.emulator.wire import Wire
from terrafollow.link.mav import COPTER_MODES, mavlink
from terrafollow.vehicle.rangefinder import attitude_from_lean

_GUIDED_FLAG_MODES = {"AUTO", "RTL", "LOITER", "AVOID_ADSB", "GUIDED", "CIRCLE", "POSHOLD", "BRAKE", "SMART_RTL"}
_DEFAULT_INTERVALS_S = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.5,
}
_STREAMABLE = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
               mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
               mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_ATTITUDE,
               mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_WIND}


class TelemetryStreams:
    """Encodes the vehicle's state and queues each stream when it is due (``send_due`` every step)."""

    def __init__(self, copter: EmulatedCopter, faults: FaultInjector, wire: Wire, rng: np.random.Generator) -> None:
        self.copter = copter
        self.faults = faults
        self.wire = wire
        self._rng = rng
        self._intervals = dict(_DEFAULT_INTERVALS_S)
        self._next_send: dict[int, float] = {}
        self._frozen_gpi: mavlink.MAVLink_message | None = None
        self._sources: dict[int, tuple[Callable[[], mavlink.MAVLink_message | None], float]] = {}

    def add_stream(self, msg_id: int, encode: Callable[[], mavlink.MAVLink_message | None],
                   interval_s: float | None) -> None:
        """Another protocol's periodic message (``encode()`` -> the message, or None when there is none
        to send), streamed every ``interval_s`` (None: only once MAV_CMD_SET_MESSAGE_INTERVAL asks for it)
        unless MAV_CMD_SET_MESSAGE_INTERVAL changes it."""
        self._sources[msg_id] = (encode, interval_s)
        if interval_s is not None:
            self._intervals[msg_id] = interval_s

    def install(self, dispatcher: Dispatcher) -> None:
        dispatcher.on_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, self._set_interval)
        dispatcher.on_command(mavlink.MAV_CMD_REQUEST_MESSAGE, self._request)
        dispatcher.on_command(mavlink.MAV_CMD_GET_HOME_POSITION, self._request)

    def _set_interval(self, command: int, p: list[float]) -> None:
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in _STREAMABLE and msg_id not in self._sources:
            self.wire.ack(command, mavlink.MAV_RESULT_FAILED)
            return
        if interval_us < 0:
            self._intervals.pop(msg_id, None)
        elif interval_us == 0:
            default = _DEFAULT_INTERVALS_S.get(msg_id) or self._sources.get(msg_id, (None, None))[1]
            if default is not None:
                self._intervals[msg_id] = default
            else:
                self._intervals.pop(msg_id, None)
        else:
            self._intervals[msg_id] = interval_us * 1e-6
        self._next_send[msg_id] = self.copter.t_s
        self.wire.ack(command, mavlink.MAV_RESULT_ACCEPTED)

    def _request(self, command: int, p: list[float]) -> None:
        msg_id = int(p[0]) if command == mavlink.MAV_CMD_REQUEST_MESSAGE else mavlink.MAVLINK_MSG_ID_HOME_POSITION
        msg = self._encode(msg_id) if msg_id in _STREAMABLE or msg_id in self._sources else None
        self.wire.ack(command, mavlink.MAV_RESULT_ACCEPTED if msg is not None else mavlink.MAV_RESULT_FAILED)
        if msg is not None:
            self.wire.queue(msg)

    def boot_ms(self) -> int:
        """The autopilot's clock, ms since boot (uint32)."""
        return int(self.copter.t_s * 1000.0) & 0xFFFFFFFF

    def _encode(self, msg_id: int) -> mavlink.MAVLink_message | None:
        if msg_id in self._sources:
            return self._sources[msg_id][0]()
        c, mav = self.copter, self.wire.mav
        pos = c.position_m
        vel = c.veh.velocity_mps[0]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            # as GCS_MAVLINK_Copter::base_mode() and vehicle_system_status() (ArduCopter/GCS_Mavlink.cpp)
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
            if c.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            if c.mode in _GUIDED_FLAG_MODES:
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            state = mavlink.MAV_STATE_STANDBY if c.landed else mavlink.MAV_STATE_ACTIVE
            if c.battery_low:
                state = mavlink.MAV_STATE_CRITICAL
            return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        base, COPTER_MODES[c.mode], state)
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if self.faults.telemetry_frozen():
                if self._frozen_gpi is None:
                    self._frozen_gpi = self._encode_gpi(pos, vel)
                    c.event("telemetry frozen")
                return self._frozen_gpi
            self._frozen_gpi = None
            return self._encode_gpi(pos, vel)
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0
            return mav.sys_status_encode(sensors, sensors, sensors, 200, int(c.battery_voltage() * 1000),
                                         int(float(np.asarray(c.veh.power_w).reshape(-1)[0])
                                             / c.battery_voltage() * 100), c.battery_pct(),
                                         0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            if c.t_s < c.config.position_delay_s:
                return None     # ArduCopter sets home once the EKF has a position; until then nothing
            lat, lon = c.frame.to_geodetic(c.home_enu[0], c.home_enu[1])
            return mav.home_position_encode(int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                                            int(round(c.home_enu[2] * 1000)), 0.0, 0.0, 0.0,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(self.boot_ms(), pos[1], pos[0], -(pos[2] - c.home_enu[2]),
                                                 vel[1], vel[0], -vel[2])
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if not c.armed or c.landed:
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif c.takeoff_alt_m is not None:
                landed = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif c.mode == "LAND":
                landed = mavlink.MAV_LANDED_STATE_LANDING
            else:
                landed = mavlink.MAV_LANDED_STATE_IN_AIR
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            return self._encode_gps(pos)
        if msg_id == mavlink.MAVLINK_MSG_ID_WIND:
            # GCS_MAVLINK::send_wind: degrees(atan2(-wind.y, -wind.x)) of the NED wind (the from-direction), its length
            w = c.config.wind
            east, north = (0.0, 0.0) if w is None else w.velocity_enu_mps[:2]
            speed = math.hypot(east, north)
            return mav.wind_encode(math.degrees(math.atan2(-east, -north)) if speed > 0 else 0.0, speed, 0.0)
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch = attitude_from_lean(c.veh.lean_accel_mps2)  # the lean into the thrust, nose north
            return mav.attitude_encode(self.boot_ms(), float(roll[0]), float(pitch[0]), 0.0, 0.0, 0.0, 0.0)
        return None

    def _encode_gps(self, pos: np.ndarray) -> mavlink.MAVLink_message:
        """GPS_RAW_INT of a plain GNSS receiver: no fix until the EKF has a position, then a 3-D fix with the
        model's position noise as its accuracy (the emulator's noise is not RTK's)."""
        c, mav = self.copter, self.wire.mav
        if c.t_s < c.config.position_delay_s:
            return mav.gps_raw_int_encode(int(c.t_s * 1e6), mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535,
                                          0, 65535, 0)
        lat, lon = c.frame.to_geodetic(pos[0], pos[1])
        accuracy_mm = int(round(c.veh.params.gnss_noise_m * 1000))
        return mav.gps_raw_int_encode(int(c.t_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(round(float(lat) * 1e7)),
                                      int(round(float(lon) * 1e7)), int(round(pos[2] * 1000)), 80, 120, 0, 65535,
                                      12, h_acc=accuracy_mm, v_acc=2 * accuracy_mm)

    def _encode_gpi(self, pos: np.ndarray, vel: np.ndarray) -> mavlink.MAVLink_message:
        """GLOBAL_POSITION_INT as the EKF would report it: the model's sensed (noisy, delayed) state;
        all zeros before the EKF has a position (ArduPilot sends its zero-initialised location)."""
        c = self.copter
        if c.t_s < c.config.position_delay_s:
            return self.wire.mav.global_position_int_encode(self.boot_ms(), 0, 0, 0, 0, 0, 0, 0, 0)
        sensed = c.veh.sense(self._rng)
        east = float(sensed.position_m[0, 0]) + self.faults.gnss_offset_east_m
        north = float(sensed.position_m[0, 1])
        alt = float(sensed.alt_m[0]) if not c.landed else float(pos[2])
        lat, lon = c.frame.to_geodetic(east, north)
        heading = math.degrees(math.atan2(vel[0], vel[1])) % 360.0 if math.hypot(vel[0], vel[1]) > 0.5 else 0.0
        k_east, k_north = c.metre_scale   # reported in ArduPilot's NED metres
        return self.wire.mav.global_position_int_encode(
            self.boot_ms(), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
            int(round(alt * 1000)), int(round((alt - c.home_enu[2]) * 1000)),
            int(round(vel[1] * k_north * 100)), int(round(vel[0] * k_east * 100)), int(round(-vel[2] * 100)),
            int(heading * 100))

    def send_due(self) -> None:
        """Queue every stream whose interval has passed, and a HEARTBEAT the copter asked for."""
        hb = mavlink.MAVLINK_MSG_ID_HEARTBEAT
        if self.copter.heartbeat_request_t is not None:
            self._next_send[hb] = self.copter.heartbeat_request_t
            self.copter.heartbeat_request_t = None
        t_s = self.copter.t_s
        for msg_id, interval in self._intervals.items():
            due = self._next_send.get(msg_id, t_s)
            if t_s + 1e-9 >= due:
                msg = self._encode(msg_id)
                if msg is not None:
                    self.wire.queue(msg)
                self._next_send[msg_id] = max(due + interval, t_s)
        # an immediate heartbeat requested by a mode change, even if the regular one is not due
        if hb not in self._intervals and self._next_send.get(hb, math.inf) <= t_s:
            self.wire.queue(self._encode(hb))
            self._next_send[hb] = math.inf
