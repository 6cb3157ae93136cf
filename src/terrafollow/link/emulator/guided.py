"""The emulator's GUIDED command handling, after ArduCopter: arming, take-off, land, mode changes,
velocity setpoints.

- MAV_CMD_COMPONENT_ARM_DISARM: arming is refused with COMMAND_ACK FAILED and the STATUSTEXT
  "Arm: Need Position Estimate" until ``prearm_delay_s`` (and ``position_delay_s``) after boot, and in
  modes that cannot arm;
  arming sets home; disarming only on the ground (or forced with 21196);
- MAV_CMD_NAV_TAKEOFF only in GUIDED, armed and landed; MAV_CMD_NAV_LAND switches to LAND;
- SET_MODE and MAV_CMD_DO_SET_MODE;
- SET_POSITION_TARGET_GLOBAL_INT velocity-only setpoints (NED) are obeyed only in GUIDED, armed and
  not taking off; the first one starts the fault clock (``EmulatedCopter.mission_time_s``).
"""

from __future__ import annotations

import numpy as np

from terrafollow.link.emulator.copter import EmulatedCopter
from terrafollow.link.emulator.dispatch import Dispatcher
from terrafollow.link.emulator.wire import Wire
from terrafollow.link.mav import MODE_NAMES, mavlink

_VEL_IGNORE_BITS = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_POS_IGNORE_BITS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, mavlink.MAV_FRAME_GLOBAL,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
_ARMABLE_MODES = ("GUIDED", "STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD")


class GuidedCommands:
    """Arming, take-off, landing, mode changes and velocity setpoints; counts the setpoints."""

    def __init__(self, copter: EmulatedCopter, wire: Wire) -> None:
        self.copter = copter
        self.wire = wire
        self.setpoints_received = 0
        self.setpoints_ignored = 0

    def install(self, dispatcher: Dispatcher) -> None:
        dispatcher.on_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, self._arm_disarm)
        dispatcher.on_command(mavlink.MAV_CMD_NAV_TAKEOFF, self._takeoff)
        dispatcher.on_command(mavlink.MAV_CMD_NAV_LAND, self._land)
        dispatcher.on_command(mavlink.MAV_CMD_DO_SET_MODE, self._do_set_mode)
        dispatcher.on_message("SET_MODE", self._set_mode)
        dispatcher.on_message("SET_POSITION_TARGET_GLOBAL_INT", self._setpoint)

    def _arm_disarm(self, command: int, p: list[float]) -> None:
        c, w = self.copter, self.wire
        if p[0] == 1.0:
            if c.armed:
                w.ack(command, mavlink.MAV_RESULT_ACCEPTED)
            elif c.t_s < max(c.config.prearm_delay_s, c.config.position_delay_s):
                w.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Need Position Estimate")
                w.ack(command, mavlink.MAV_RESULT_FAILED)
                c.event("arming refused: pre-arm checks")
            elif any(check() for check in c.arm_checks):
                w.statustext(mavlink.MAV_SEVERITY_CRITICAL, next(filter(None, (check() for check in c.arm_checks))))
                w.ack(command, mavlink.MAV_RESULT_FAILED)
                c.event("arming refused: pre-arm checks")
            elif c.mode not in _ARMABLE_MODES:
                w.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
                w.ack(command, mavlink.MAV_RESULT_FAILED)
            else:
                c.armed = True
                c.home_enu = c.position_m.copy()
                c.hold_enu = c.home_enu.copy()
                c.armed_on_ground_t = 0.0
                w.statustext(mavlink.MAV_SEVERITY_INFO, "Arming motors")
                w.ack(command, mavlink.MAV_RESULT_ACCEPTED)
                c.event("armed")
                c.request_heartbeat()
        elif c.landed or p[1] == 21196:
            c.armed = False
            w.ack(command, mavlink.MAV_RESULT_ACCEPTED)
            c.event("disarmed")
            c.request_heartbeat()
        else:
            w.ack(command, mavlink.MAV_RESULT_FAILED)

    def _takeoff(self, command: int, p: list[float]) -> None:
        c = self.copter
        if c.mode == "GUIDED" and c.armed and c.landed and p[6] > 0:
            c.hold_enu = c.position_m.copy()
            c.takeoff_alt_m = c.home_enu[2] + float(p[6])
            self.wire.ack(command, mavlink.MAV_RESULT_ACCEPTED)
            c.event(f"takeoff to {p[6]:g} m")
        else:
            self.wire.ack(command, mavlink.MAV_RESULT_FAILED)
            c.event("takeoff refused")

    def _land(self, command: int, p: list[float]) -> None:
        self.copter.set_mode("LAND", "MAV_CMD_NAV_LAND")
        self.wire.ack(command, mavlink.MAV_RESULT_ACCEPTED)

    def _do_set_mode(self, command: int, p: list[float]) -> None:
        ok = int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and self.copter.set_mode(
            MODE_NAMES.get(int(p[1]), ""), "MAV_CMD_DO_SET_MODE")
        self.wire.ack(command, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED)

    def _set_mode(self, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system in (0, 1):
            if not self.copter.set_mode(MODE_NAMES.get(int(msg.custom_mode), ""), "SET_MODE"):
                self.copter.event(f"SET_MODE {msg.custom_mode} refused")

    def _setpoint(self, msg: mavlink.MAVLink_message) -> None:
        c = self.copter
        self.setpoints_received += 1
        if c.mode != "GUIDED" or not c.armed or c.takeoff_alt_m is not None:
            self.setpoints_ignored += 1
            return
        if msg.coordinate_frame not in _GLOBAL_FRAMES:
            self.setpoints_ignored += 1
            return
        if (msg.type_mask & _POS_IGNORE_BITS) != _POS_IGNORE_BITS or (msg.type_mask & _VEL_IGNORE_BITS):
            self.setpoints_ignored += 1  # only the velocity-only form is emulated
            return
        if c.setpoint_t0 is None:
            c.setpoint_t0 = c.t_s
            c.event("first velocity setpoint")
        c.last_setpoint_t = c.t_s
        k_east, k_north = c.metre_scale   # the setpoint is in ArduPilot's NED metres, the model in true ones
        c.command_velocity(np.array([[msg.vy / k_east, msg.vx / k_north, -msg.vz]], dtype=float))
