"""The emulator's terrain protocol: ArduPilot's side of TERRAIN_REQUEST / TERRAIN_DATA, from
:class:`~terrafollow.link.emulator.ap_terrain.ApTerrain` at the emulated vehicle's position.

TERRAIN_REQUEST and TERRAIN_REPORT are streams (1 Hz, as ArduPilot's MSG_TERRAIN_REQUEST /
MSG_TERRAIN_REPORT slots; MAV_CMD_SET_MESSAGE_INTERVAL changes them); ``AP_Terrain::update`` runs
once a vehicle second; TERRAIN_DATA and TERRAIN_CHECK are handled as they come. The waypoints whose
terrain is prefetched are the NAV_WAYPOINT / NAV_SPLINE_WAYPOINT items of the mission uploaded to the
emulator (``MissionProtocol``; a new upload or a clear restarts the check, as ArduPilot's
``last_change_time_ms``), and before any upload ``EmulatorConfig.terrain_mission``. AUTO flies
terrain-frame items on this grid (``MissionProtocol.terrain_height``), and arming is refused
("PreArm: waiting for terrain data") while a mission with terrain-frame items lacks terrain.
"""

from __future__ import annotations

from terrafollow.link.emulator.ap_terrain import ApTerrain
from terrafollow.link.emulator.copter import EmulatedCopter
from terrafollow.link.emulator.dispatch import Dispatcher
from terrafollow.link.emulator.mission import MissionProtocol
from terrafollow.link.emulator.streams import TelemetryStreams
from terrafollow.link.emulator.wire import Wire
from terrafollow.link.mav import mavlink

_UPDATE_INTERVAL_S = 1.0
_WAYPOINT_COMMANDS = (16, 82)   # MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_SPLINE_WAYPOINT (TerrainMission.cpp)
_TERRAIN_FRAMES = (10, 11)      # MAV_FRAME_GLOBAL_TERRAIN_ALT(_INT)


class TerrainProtocol:
    """AP_Terrain with TERRAIN_SPACING ``spacing_m`` on the emulator's link."""

    def __init__(self, copter: EmulatedCopter, wire: Wire, streams: TelemetryStreams, spacing_m: int,
                 missions: MissionProtocol, initial_mission: tuple[tuple[float, float], ...] = ()) -> None:
        self.copter = copter
        self.wire = wire
        self.streams = streams
        self.missions = missions
        self._items_seen = missions.items
        self.model = ApTerrain(spacing_m)
        self.model.home = (copter.config.home_lat_deg, copter.config.home_lon_deg)
        self.model.set_mission(list(initial_mission))
        self._next_update_s = 0.0
        missions.terrain_height = self.model.height_amsl
        copter.arm_checks.append(self._prearm)

    def _prearm(self) -> str | None:
        """``AP_Terrain::pre_arm_checks`` for a mission with terrain-frame items: nothing pending, home's and the
        vehicle's heights known, every waypoint's terrain found."""
        if not any(it.frame in _TERRAIN_FRAMES for it in self.missions.items):
            return None
        lat, lon, _ = self._where()
        m = self.model
        if (m.statistics()[0] > 0 or not m.mission_checked or m.height_amsl(lat, lon) is None
                or m.height_amsl(*m.home) is None):
            return "PreArm: waiting for terrain data"
        return None

    def install(self, dispatcher: Dispatcher) -> None:
        dispatcher.on_message("TERRAIN_DATA", self._message)
        dispatcher.on_message("TERRAIN_CHECK", self._message)
        self.streams.add_stream(mavlink.MAVLINK_MSG_ID_TERRAIN_REQUEST, self._request, 1.0)
        self.streams.add_stream(mavlink.MAVLINK_MSG_ID_TERRAIN_REPORT, self._report, 1.0)

    def _where(self) -> tuple[float, float, float]:
        c = self.copter
        pos = c.position_m
        lat, lon = c.frame.to_geodetic(pos[0], pos[1])
        return float(lat), float(lon), float(pos[2] - c.home_enu[2])

    def tick(self) -> None:
        """A step hook: ``AP_Terrain::update`` once a vehicle second."""
        if self.copter.t_s + 1e-9 < self._next_update_s:
            return
        self._next_update_s = self.copter.t_s + _UPDATE_INTERVAL_S
        if self.missions.items is not self._items_seen:   # an upload or a clear replaces the list
            self._items_seen = self.missions.items
            self.model.set_mission([(it.params[4], it.params[5]) for it in self._items_seen
                                    if it.command in _WAYPOINT_COMMANDS and (it.params[4], it.params[5]) != (0.0, 0.0)])
        lat, lon, _ = self._where()
        self.model.update(self.copter.t_s, lat, lon)

    def _request(self) -> mavlink.MAVLink_message | None:
        lat, lon, _ = self._where()
        return self.model.request(self.copter.t_s, lat, lon, self.wire.mav)

    def _report(self) -> mavlink.MAVLink_message:
        lat, lon, rel = self._where()
        return self.model.report(self.wire.mav, lat, lon, rel)

    def _message(self, msg: mavlink.MAVLink_message) -> None:
        lat, lon, rel = self._where()
        for out in self.model.handle(msg, self.wire.mav, lat, lon, rel):
            self.wire.queue(out)
