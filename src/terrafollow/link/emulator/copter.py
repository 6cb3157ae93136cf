"""The emulated vehicle's state and physics: ArduCopter's flight modes around the ``Multicopter`` model.

:class:`EmulatedCopter` holds what the autopilot knows (mode, armed, home, parameters, battery) and
advances the model one physics step at a time. Each flight mode is a driver in ``mode_drivers``
(mode name -> ``driver(position_enu)`` that sets the velocity command); a mode without one holds
position, as LOITER, BRAKE, POSHOLD and ALT_HOLD do. ``mode_checks`` (mode name -> ``check()``
returning why the mode cannot be entered, or None) lets a protocol refuse a mode change.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from terrafollow.errors import TerrafollowError
from terrafollow.geodesy import LocalFrame, ardupilot_metre_scale
from terrafollow.link.autopilot import ARDUCOPTER_DEFAULTS, vehicle_params_from_autopilot
from terrafollow.link.emulator.config import EmulatorConfig, GroundFunction
from terrafollow.link.mav import COPTER_MODES

_BATTERY_FULL_V = 16.8   # 4S LiPo, V
_BATTERY_EMPTY_V = 13.2
_LOW_BATTERY_PCT = 10

ModeDriver = Callable[[np.ndarray], None]
"""``driver(position_enu)``: set the velocity command for this physics step in one flight mode."""


@dataclass(frozen=True)
class TruthSample:
    """The emulated vehicle's true state at one physics step (heights m AMSL, DEM datum; ``lean_*``: the
    horizontal acceleration its thrust leans for, m/s^2, which points a body-fixed sensor)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    ground_m: float
    mode: str
    armed: bool
    lean_east_mps2: float = 0.0
    lean_north_mps2: float = 0.0


class EmulatedCopter:
    """ArduCopter's state machine and the vehicle model it flies; times are vehicle seconds.

    ``truth`` lists :class:`TruthSample` every 0.2 vehicle seconds; ``events`` lists (t_s, text) of
    what happened (mode changes, faults, commands refused).
    """

    def __init__(self, config: EmulatorConfig, ground: GroundFunction | None = None) -> None:
        from terrafollow.vehicle import Multicopter  # the project's model of ArduCopter GUIDED

        self._Multicopter = Multicopter
        self.config = config
        self.frame = LocalFrame(config.home_lat_deg, config.home_lon_deg)
        self.metre_scale = ardupilot_metre_scale(config.home_lat_deg)   # (east, north) ArduPilot m per true m
        self._ground_fn = ground
        self._last_ground_m = float(config.home_alt_m)
        self._off_dem = False
        spacing = config.terrain_spacing_m
        self.params: dict[str, float] = {**ARDUCOPTER_DEFAULTS, "TERRAIN_ENABLE": float(spacing is not None),
                                         "TERRAIN_SPACING": float(spacing or 100), **config.params}
        self.truth: list[TruthSample] = []
        self.events: list[tuple[float, str]] = []
        self.t_s = 0.0
        self.armed = False
        self.mode = "STABILIZE"
        self.home_enu = np.array([0.0, 0.0, config.home_alt_m])
        self.landed = True
        self.setpoint_t0: float | None = None
        self.last_setpoint_t = -math.inf
        self.hold_enu: np.ndarray | None = None
        self.takeoff_alt_m: float | None = None
        self.armed_on_ground_t = 0.0
        self.battery_low = False
        self.stuck = False  # a fault: hover in place whatever the mode asks
        self.heartbeat_request_t: float | None = None
        self._rtl_phase = ""
        self._energy_offset_j = 0.0
        self.mode_drivers: dict[str, ModeDriver] = {"GUIDED": self._guided, "LAND": self._land, "RTL": self._rtl}
        self.mode_checks: dict[str, Callable[[], str | None]] = {}  # mode name -> why entering it is refused
        self.arm_checks: list[Callable[[], str | None]] = []  # pre-arm checks: the STATUSTEXT refusing arming, or None
        self._make_vehicle(np.array([0.0, 0.0, config.home_alt_m]))
        if config.airborne_agl_m is not None:
            self._make_vehicle(np.array([0.0, 0.0, config.home_alt_m + config.airborne_agl_m]))
            self.armed, self.mode, self.landed = True, config.airborne_mode, False
            self.hold_enu = self.position_m.copy()

    # ----------------------------------------------------------------- model
    def _make_vehicle(self, position_enu: np.ndarray) -> None:
        """(Re)build the vehicle model, hovering at ``position_enu``, from the current parameters."""
        old = getattr(self, "veh", None)
        if old is not None:
            self._energy_offset_j += float(old.energy_j[0])
        self._vparams = vehicle_params_from_autopilot(self.params)
        self.veh = self._Multicopter(self._vparams, position_m=np.asarray(position_enu, float).reshape(1, 3),
                                     wind=self.config.wind)
        self._built_params = dict(self.params)
        self.cmd_enu = np.zeros(3)

    @property
    def position_m(self) -> np.ndarray:
        """True position, local east/north m and m AMSL (a view into the model's state)."""
        return self.veh.position_m[0]

    @property
    def active_vehicle_params(self):
        """The :class:`VehicleParams` the model flies with now (parameters as of the last mode entry)."""
        return self._vparams

    @property
    def mission_time_s(self) -> float | None:
        """Vehicle seconds since the first GUIDED velocity setpoint (None before it)."""
        return None if self.setpoint_t0 is None else self.t_s - self.setpoint_t0

    def command_velocity(self, v_enu: np.ndarray) -> None:
        self.cmd_enu = np.asarray(v_enu, float).reshape(3)
        self.veh.set_velocity_command(self.cmd_enu[None])

    def ground_m(self, east_m: float, north_m: float) -> float:
        """Ground height under a local point, m AMSL; off the DEM (or on a void) the last known one."""
        if self._ground_fn is None:
            return float(self.config.home_alt_m)
        lat, lon = self.frame.to_geodetic(east_m, north_m)
        try:
            self._last_ground_m = float(self._ground_fn(float(lat), float(lon)))
        except TerrafollowError:
            if not self._off_dem:
                self.event("vehicle over ground the emulator's DEM does not cover: keeping the last ground height")
            self._off_dem = True
            return self._last_ground_m
        self._off_dem = False
        return self._last_ground_m

    def place_on_ground(self, east_m: float, north_m: float) -> None:
        """Put the vehicle at rest on the ground at a local point (touchdown, or a fault pinning it)."""
        self._make_vehicle(np.array([east_m, north_m, self.ground_m(east_m, north_m)]))
        self.landed = True

    def event(self, text: str) -> None:
        self.events.append((self.t_s, text))

    def request_heartbeat(self) -> None:
        """Ask for a HEARTBEAT at once (ArduPilot sends one on every mode or arming change)."""
        self.heartbeat_request_t = self.t_s

    def set_mode(self, name: str, reason: str) -> bool:
        if name not in COPTER_MODES:
            return False
        check = self.mode_checks.get(name)
        refusal = check() if check is not None else None
        if refusal is not None:
            self.event(f"mode {name} refused ({reason}): {refusal}")
            return False
        self.mode = name
        if self.params != self._built_params:  # parameters take effect at mode entry
            self._make_vehicle(self.position_m)
        self.hold_enu = self.position_m.copy()
        self.takeoff_alt_m = None
        self.last_setpoint_t = -math.inf
        self._rtl_phase = "climb"
        self.event(f"mode {name} ({reason})")
        self.request_heartbeat()
        return True

    # ----------------------------------------------------------------- physics
    def hold_velocity(self, target: np.ndarray, max_h: float, max_up: float, max_dn: float) -> np.ndarray:
        """Velocity toward ``target`` (position P gain), limited horizontally and vertically, m/s ENU."""
        err = target - self.position_m
        v = np.array([err[0], err[1], err[2]]) * self._vparams.psc_posxy_p
        h = math.hypot(v[0], v[1])
        if h > max_h:
            v[:2] *= max_h / h
        v[2] = float(np.clip(v[2], -max_dn, max_up))
        return v

    def step(self, dt: float) -> None:
        """Drive the model ``dt`` vehicle seconds in the current mode; touchdown, disarm, truth."""
        pos = self.position_m
        if not self.armed:
            self.command_velocity(np.zeros((1, 3)))
        else:
            self.mode_drivers.get(self.mode, self._hold)(pos)
            if self.stuck:
                self.command_velocity(np.zeros(3))
        if self.armed and (not self.landed or self.cmd_enu[2] > 0):
            self.veh.advance(dt)
        pos = self.position_m
        ground = self.ground_m(pos[0], pos[1])
        v_up = float(self.veh.velocity_mps[0, 2])
        if pos[2] < ground - 1e-6 or (pos[2] <= ground and v_up < 0.0):
            if not self.landed:
                self.event(f"touchdown, v_up {v_up:+.2f} m/s")
            self.place_on_ground(pos[0], pos[1])
        elif pos[2] > ground + 0.3:
            self.landed = False
        if self.armed and self.landed and (self.mode == "LAND" or (self.mode == "RTL" and self._rtl_phase == "land")):
            self.armed = False
            self.event("disarmed after landing")
            self.request_heartbeat()
        if self.armed and self.landed and self.takeoff_alt_m is None:
            self.armed_on_ground_t += dt
            if self.armed_on_ground_t > self.params["DISARM_DELAY"]:
                self.armed = False
                self.event("auto-disarm: armed on the ground without take-off")
                self.request_heartbeat()
        else:
            self.armed_on_ground_t = 0.0
        self.t_s += dt
        if not self.truth or self.t_s - self.truth[-1].t_s >= 0.2 - 1e-9:
            lat, lon = self.frame.to_geodetic(pos[0], pos[1])
            lean = self.veh.lean_accel_mps2[0]
            self.truth.append(TruthSample(self.t_s, float(lat), float(lon), float(pos[2]),
                                          self.ground_m(pos[0], pos[1]), self.mode, self.armed,
                                          float(lean[0]), float(lean[1])))

    def _guided(self, pos: np.ndarray) -> None:
        """Take-off to ``takeoff_alt_m``, hold until the first setpoint, then keep the last setpoint."""
        if self.takeoff_alt_m is not None:
            target = np.array([self.hold_enu[0], self.hold_enu[1], self.takeoff_alt_m])
            self.command_velocity(self.hold_velocity(target, 1.0, self._vparams.wpnav_speed_up_mps, 1.0)[None])
            if abs(pos[2] - self.takeoff_alt_m) < 0.2:
                self.event("takeoff complete")
                self.takeoff_alt_m = None
                self.hold_enu = pos.copy()
        elif self.last_setpoint_t == -math.inf:
            hold = np.zeros(3) if self.landed else self.hold_velocity(self.hold_enu, 2.0, 1.0, 1.0)
            self.command_velocity(hold[None])

    def _land(self, pos: np.ndarray) -> None:
        v = self.hold_velocity(self.hold_enu, 2.0, 1.0, 1.0)
        v[2] = -self.params["LAND_SPEED"] / 100.0
        self.command_velocity(v[None])

    def _hold(self, pos: np.ndarray) -> None:
        hold = np.zeros(3) if self.landed else self.hold_velocity(self.hold_enu, 5.0, 2.5, 1.5)
        self.command_velocity(hold[None])

    def _rtl(self, pos: np.ndarray) -> None:
        rtl_alt = self.home_enu[2] + self.params["RTL_ALT"] / 100.0
        speed = self.params["WPNAV_SPEED"] / 100.0
        if self._rtl_phase == "climb":
            target = np.array([self.hold_enu[0], self.hold_enu[1], max(rtl_alt, self.hold_enu[2])])
            if pos[2] >= target[2] - 0.3:
                self._rtl_phase = "return"
        elif self._rtl_phase == "return":
            target = np.array([self.home_enu[0], self.home_enu[1], pos[2]])
            if math.hypot(*(target[:2] - pos[:2])) < 1.0:
                self._rtl_phase = "land"
                self.hold_enu = target.copy()
        else:
            target = np.array([self.hold_enu[0], self.hold_enu[1], pos[2] - 10.0])
        v = self.hold_velocity(target, speed, 2.5, 1.5)
        if self._rtl_phase == "land":
            v[2] = -self.params["LAND_SPEED"] / 100.0
        self.command_velocity(v[None])

    # ----------------------------------------------------------------- battery
    def used_mah(self) -> float:
        energy_j = self._energy_offset_j + float(self.veh.energy_j[0])
        return energy_j / (3.6 * 0.5 * (_BATTERY_FULL_V + _BATTERY_EMPTY_V))

    def battery_pct(self) -> int:
        if self.battery_low:
            return _LOW_BATTERY_PCT
        return int(max(0.0, 100.0 * (1.0 - self.used_mah() / self.params["BATT_CAPACITY"])))

    def battery_voltage(self) -> float:
        if self.battery_low:
            return self.params["BATT_LOW_VOLT"] - 0.1
        return _BATTERY_EMPTY_V + (_BATTERY_FULL_V - _BATTERY_EMPTY_V) * self.battery_pct() / 100.0
