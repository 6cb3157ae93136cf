"""A :class:`~terrafollow.mission.Mission` read from a file, as the MAVLink items to upload for AUTO.

The inverse of the mission readers for what they keep: a take-off "here" (``takeoff_alt_m``), the
speed in force for each waypoint (DO_CHANGE_SPEED where it changes), the waypoints in their frames
(relative to home 3, AMSL 0, above terrain 10) and the end item (RTL, or LAND where it ends).
A waypoint without a usable height (KML clampToGround, CSV without a height column) cannot be
flown in AUTO: a MissionError names it.
"""

from __future__ import annotations

from terrafollow.errors import MissionError
from terrafollow.mission import AltitudeFrame, EndAction, Mission
from terrafollow.planning.planner import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_MISSION,
    Item,
)

MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
_FRAMES = {AltitudeFrame.RELATIVE: MAV_FRAME_GLOBAL_RELATIVE_ALT, AltitudeFrame.AMSL: MAV_FRAME_GLOBAL,
           AltitudeFrame.TERRAIN: MAV_FRAME_GLOBAL_TERRAIN_ALT}


def items_from_mission(mission: Mission) -> tuple[Item, ...]:
    """The mission items (after home, seq 1..) that fly ``mission`` in AUTO."""
    items: list[Item] = []
    if mission.takeoff_alt_m is not None:
        frame = _FRAMES.get(mission.takeoff_alt_frame or AltitudeFrame.RELATIVE, MAV_FRAME_GLOBAL_RELATIVE_ALT)
        items.append(Item(MAV_CMD_NAV_TAKEOFF, frame, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, mission.takeoff_alt_m), "take-off"))
    speed = None
    for w in mission.waypoints:
        if w.alt_m is None or w.alt_frame not in _FRAMES:
            raise MissionError("waypoint has no height the autopilot can fly to in AUTO (plan the mission with "
                               "`terrafollow plan` first)", path=mission.path, location=w.source)
        if w.speed_mps is not None and w.speed_mps != speed:
            speed = w.speed_mps
            items.append(Item(MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, (1.0, speed, -1.0, 0.0, 0.0, 0.0, 0.0),
                              f"speed to {w.source}"))
        command = w.command if w.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND) else MAV_CMD_NAV_WAYPOINT
        items.append(Item(command, _FRAMES[w.alt_frame], (0.0, 0.0, 0.0, 0.0, w.lat_deg, w.lon_deg, w.alt_m), w.source))
    if mission.end_action is EndAction.RETURN_TO_LAUNCH:
        items.append(Item(MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_FRAME_MISSION, (0.0,) * 7, "end: RTL"))
    elif mission.end_action is EndAction.LAND and items[-1].command != MAV_CMD_NAV_LAND:
        items.append(Item(MAV_CMD_NAV_LAND, MAV_FRAME_GLOBAL_RELATIVE_ALT, (0.0,) * 7, "end: land here"))
    return tuple(items)
