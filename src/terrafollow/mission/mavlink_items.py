"""MAVLink mission items (MISSION_ITEM_INT semantics) -> navigation waypoints.

Shared by the QGroundControl ``.plan`` and ``QGC WPL 110`` readers. Command numbers, names and
frames come from pymavlink's ArduPilot dialect (a superset of common.xml). The rules:

* Commands with a position that the vehicle flies to become waypoints, in execution order:
  NAV_WAYPOINT 16, LOITER_UNLIM/TURNS/TIME 17/18/19, LAND 21, TAKEOFF 22, LOITER_TO_ALT 31,
  ARC_WAYPOINT 36, SPLINE_WAYPOINT 82, VTOL_TAKEOFF/LAND 84/85, PAYLOAD_PLACE 94 and
  WAYPOINT_USER_1..5 (31000-31004). Arcs, splines and loiter circles are followed as straight legs
  to their point; hold times are not modelled.
* A positional command with lat/lon both 0 or both NaN acts "where the vehicle is" (ArduPilot):
  it adds no waypoint and is listed in ``Mission.skipped``. For TAKEOFF that is "take off here":
  its altitude goes to ``Mission.takeoff_alt_m``; for LAND "land where you are":
  ``Mission.end_action`` is LAND when it is the last navigation command. TAKEOFF with a position
  is a waypoint (ArduCopter climbs at the launch point and then flies on, PX4 uses the position).
* NAV_RETURN_TO_LAUNCH 20 has no position: ``Mission.end_action`` is RETURN_TO_LAUNCH; waypoints
  after it are never flown, so they are an error.
* DO_JUMP 177 (param1 target sequence number, param2 repeat count) and DO_JUMP_TAG 601 (param1
  the tag of a JUMP_TAG 600) are unrolled: the repeated section appears again as waypoints
  (source "item 5 (pass 2)"). A repeat count of -1 (forever) is an error: there is no finite
  route to follow. A repeat count of 0 does not jump.
* DO_CHANGE_SPEED 178 with speed type 0 (airspeed) or 1 (ground speed) and param2 > 0 sets the
  speed of the following waypoints; param2 = -2 returns to the mission default; -1 keeps it.
  Climb / descent speed types (2, 3) are recorded as skipped.
* NAV_DELAY 93 (waits, no position), NAV_ROI 80 (camera), geofence / rally items, every DO_*,
  CONDITION_* and other non-navigation command are skipped and listed in ``Mission.skipped``.
* Any other navigation command (NAV_GUIDED_ENABLE, NAV_FOLLOW, NAV_SCRIPT_TIME, ...), a position
  with only one of lat/lon, or a command number unknown to MAVLink is an error, never dropped.

Frames: 0 GLOBAL and 5 GLOBAL_INT are AMSL, 3 / 6 GLOBAL_RELATIVE_ALT(_INT) are RELATIVE to home,
10 / 11 GLOBAL_TERRAIN_ALT(_INT) are TERRAIN; a positional command in any other frame (local
frames, 2 MISSION) is an error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _mav

from terrafollow.errors import MissionError
from terrafollow.mission.model import AltitudeFrame, EndAction, Mission, Waypoint, make_waypoint

_CMD = _mav.enums["MAV_CMD"]

NAV_RETURN_TO_LAUNCH = _mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = _mav.MAV_CMD_NAV_LAND
NAV_TAKEOFF = _mav.MAV_CMD_NAV_TAKEOFF
NAV_VTOL_TAKEOFF = _mav.MAV_CMD_NAV_VTOL_TAKEOFF
NAV_VTOL_LAND = _mav.MAV_CMD_NAV_VTOL_LAND
DO_JUMP = _mav.MAV_CMD_DO_JUMP
DO_JUMP_TAG = _mav.MAV_CMD_DO_JUMP_TAG
JUMP_TAG = _mav.MAV_CMD_JUMP_TAG
DO_CHANGE_SPEED = _mav.MAV_CMD_DO_CHANGE_SPEED

POSITION_COMMANDS = frozenset({
    _mav.MAV_CMD_NAV_WAYPOINT,
    _mav.MAV_CMD_NAV_LOITER_UNLIM,
    _mav.MAV_CMD_NAV_LOITER_TURNS,
    _mav.MAV_CMD_NAV_LOITER_TIME,
    _mav.MAV_CMD_NAV_LAND,
    _mav.MAV_CMD_NAV_TAKEOFF,
    _mav.MAV_CMD_NAV_LOITER_TO_ALT,
    _mav.MAV_CMD_NAV_ARC_WAYPOINT,
    _mav.MAV_CMD_NAV_SPLINE_WAYPOINT,
    _mav.MAV_CMD_NAV_VTOL_TAKEOFF,
    _mav.MAV_CMD_NAV_VTOL_LAND,
    _mav.MAV_CMD_NAV_PAYLOAD_PLACE,
    *range(_mav.MAV_CMD_WAYPOINT_USER_1, _mav.MAV_CMD_WAYPOINT_USER_5 + 1),
})
TAKEOFF_COMMANDS = frozenset({NAV_TAKEOFF, NAV_VTOL_TAKEOFF})
LAND_COMMANDS = frozenset({NAV_LAND, NAV_VTOL_LAND})
_SKIPPED_NAV = {
    _mav.MAV_CMD_NAV_DELAY: "waits before the next navigation command; no position",
    _mav.MAV_CMD_NAV_ROI: "points the camera (deprecated ROI command); no waypoint",
    _mav.MAV_CMD_NAV_LAST: "marker command; no waypoint",
}
_FENCE_RALLY = frozenset(range(5000, 5200))

FRAMES = {
    _mav.MAV_FRAME_GLOBAL: AltitudeFrame.AMSL,
    _mav.MAV_FRAME_GLOBAL_INT: AltitudeFrame.AMSL,
    _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: AltitudeFrame.RELATIVE,
    _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: AltitudeFrame.RELATIVE,
    _mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: AltitudeFrame.TERRAIN,
    _mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: AltitudeFrame.TERRAIN,
}

_MAX_UNROLLED_ITEMS = 100_000


def command_name(command: int) -> str:
    """MAVLink name of a MAV_CMD without the ``MAV_CMD_`` prefix, or "command <n>" if unknown."""
    entry = _CMD.get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def frame_name(frame: int) -> str:
    """MAVLink name of a MAV_FRAME, or "frame <n>" if unknown."""
    entry = _mav.enums["MAV_FRAME"].get(frame)
    return entry.name if entry is not None else f"frame {frame}"


def _is_navigation(command: int) -> bool:
    name = command_name(command)
    return command < _mav.MAV_CMD_NAV_LAST or name.startswith("NAV_")


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item as a file stores it.

    ``params``: param1..param7 with NaN for empty (JSON null); param5/6/7 are lat, lon (degrees) and
    alt (m). ``seq``: the sequence number DO_JUMP targets refer to. ``alt_override``: an
    (alt_m, frame) pair that replaces param7/frame as the planner's intent (QGC "calculated above
    terrain" altitude mode), else None.
    """

    seq: int
    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]
    source: str
    alt_override: tuple[float | None, AltitudeFrame] | None = None


@dataclass
class ItemsResult:
    """What a list of mission items says, before the format reader adds the mission-level facts."""

    waypoints: list[Waypoint] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    takeoff_alt_m: float | None = None
    takeoff_alt_frame: AltitudeFrame | None = None
    end_action: EndAction | None = None

    def mission(self, path: str, format: str, home: Waypoint | None, **facts: Any) -> Mission:
        """The :class:`Mission` of these items; ``facts`` are the reader's mission-level fields."""
        return Mission(path=path, waypoints=tuple(self.waypoints), home=home, name=Path(path).stem, format=format,
                       takeoff_alt_m=self.takeoff_alt_m, takeoff_alt_frame=self.takeoff_alt_frame,
                       end_action=self.end_action, skipped=tuple(self.skipped), **facts)


def _no_position(lat: float, lon: float) -> bool:
    both_nan = math.isnan(lat) and math.isnan(lon)
    both_zero = lat == 0.0 and lon == 0.0
    return both_nan or both_zero


def _unroll(items: Sequence[MissionItem], path: str) -> list[tuple[MissionItem, int]]:
    """Items in execution order with DO_JUMP / DO_JUMP_TAG followed; each with its pass number (1 = first)."""
    index_of_seq: dict[int, int] = {}
    duplicated: set[int] = set()
    index_of_tag: dict[int, int] = {}
    for i, item in enumerate(items):
        if item.seq in index_of_seq:
            duplicated.add(item.seq)
        else:
            index_of_seq[item.seq] = i
        if item.command == JUMP_TAG and math.isfinite(item.params[0]):
            index_of_tag.setdefault(int(item.params[0]), i)
    remaining: dict[int, int] = {}
    passes = [0] * len(items)
    order: list[tuple[MissionItem, int]] = []
    pc = 0
    while pc < len(items):
        item = items[pc]
        passes[pc] += 1
        order.append((item, passes[pc]))
        if len(order) > _MAX_UNROLLED_ITEMS:
            raise MissionError(f"jump loops unroll to more than {_MAX_UNROLLED_ITEMS} items", path=path, location=item.source)
        if item.command not in (DO_JUMP, DO_JUMP_TAG):
            pc += 1
            continue
        name = command_name(item.command)
        target, repeat = item.params[0], item.params[1]
        if not (math.isfinite(target) and math.isfinite(repeat)):
            raise MissionError(f"{name} needs a target (param1) and a repeat count (param2)", path=path, location=item.source)
        if repeat < 0:
            raise MissionError(
                f"{name} repeats forever (repeat count {repeat:g}): there is no finite route to follow; "
                "give it a repeat count", path=path, location=item.source)
        if item.command == DO_JUMP:
            if int(target) in duplicated:
                raise MissionError(f"DO_JUMP target sequence number {int(target)} is used by several items", path=path, location=item.source)
            if int(target) not in index_of_seq:
                raise MissionError(f"DO_JUMP target sequence number {int(target)} is not in the mission", path=path, location=item.source)
            destination = index_of_seq[int(target)]
        else:
            if int(target) not in index_of_tag:
                raise MissionError(f"DO_JUMP_TAG target tag {int(target)} has no JUMP_TAG; the mission would end here",
                                   path=path, location=item.source)
            destination = index_of_tag[int(target)]
        left = remaining.setdefault(pc, int(repeat))
        if left > 0:
            remaining[pc] = left - 1
            pc = destination
        else:
            remaining[pc] = int(repeat)
            pc += 1
    return order


def _position_frame(item: MissionItem, path: str) -> AltitudeFrame:
    frame = FRAMES.get(item.frame)
    if frame is None:
        raise MissionError(
            f"{command_name(item.command)} in {frame_name(item.frame)}: only global frames "
            "(GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_TERRAIN_ALT and their _INT forms) give a position",
            path=path, location=item.source)
    return frame


def _altitude(item: MissionItem, frame: AltitudeFrame) -> tuple[float | None, AltitudeFrame]:
    if item.alt_override is not None:
        return item.alt_override
    alt = item.params[6]
    return (None if math.isnan(alt) else alt), frame


def convert_items(items: Sequence[MissionItem], path: str, default_speed_mps: float | None) -> ItemsResult:
    """Apply the module's rules to ``items`` (file order, home excluded); see the module docstring."""
    result = ItemsResult()
    speed = default_speed_mps
    rtl_source: str | None = None
    last_nav_was_end = False
    for item, pass_no in _unroll(items, path):
        source = item.source if pass_no == 1 else f"{item.source} (pass {pass_no})"
        first_pass = pass_no == 1
        cmd = item.command
        name = command_name(cmd)
        p = item.params
        if cmd in POSITION_COMMANDS:
            lat, lon = p[4], p[5]
            if _no_position(lat, lon):
                alt_frame = FRAMES.get(item.frame, AltitudeFrame.UNSPECIFIED)
                alt, alt_frame = _altitude(item, alt_frame)
                if cmd in TAKEOFF_COMMANDS:
                    last_nav_was_end = False
                    if result.takeoff_alt_m is None and not result.waypoints:
                        result.takeoff_alt_m, result.takeoff_alt_frame = alt, alt_frame
                    reason = f"{name} without a position: climbs to {alt} m ({alt_frame.value}) where the vehicle is"
                elif cmd in LAND_COMMANDS:
                    reason = f"{name} without a position: lands where the vehicle is"
                    last_nav_was_end = True
                    result.end_action = EndAction.LAND
                else:
                    reason = (f"{name} without a position (lat/lon 0 or empty): acts where the vehicle is, "
                              f"at {alt} m ({alt_frame.value}); no new waypoint")
                if first_pass:
                    result.skipped.append((source, reason))
                continue
            if math.isnan(lat) or math.isnan(lon):
                raise MissionError(f"{name} has an incomplete position (lat {lat}, lon {lon})", path=path, location=item.source)
            if rtl_source is not None:
                raise MissionError(
                    f"{name} comes after NAV_RETURN_TO_LAUNCH ({rtl_source}) and would never be flown",
                    path=path, location=item.source)
            alt, alt_frame = _altitude(item, _position_frame(item, path))
            result.waypoints.append(make_waypoint(path, lat, lon, alt, alt_frame, speed, source, cmd))
            last_nav_was_end = cmd in LAND_COMMANDS
            if cmd in LAND_COMMANDS:
                result.end_action = EndAction.LAND
            continue
        if cmd == NAV_RETURN_TO_LAUNCH:
            rtl_source = rtl_source or item.source
            last_nav_was_end = True
            result.end_action = EndAction.RETURN_TO_LAUNCH
            if first_pass:
                result.skipped.append((source, "NAV_RETURN_TO_LAUNCH: flies back to home; no waypoint"))
            continue
        if cmd == DO_CHANGE_SPEED:
            speed, reason = _change_speed(item, speed, default_speed_mps, path)
            if first_pass:
                result.skipped.append((source, reason))
            continue
        if cmd in (DO_JUMP, DO_JUMP_TAG, JUMP_TAG):
            if first_pass:
                result.skipped.append((source, _jump_reason(cmd, p)))
            continue
        if cmd in _SKIPPED_NAV:
            if first_pass:
                result.skipped.append((source, f"{name}: {_SKIPPED_NAV[cmd]}"))
            continue
        if cmd in _FENCE_RALLY and cmd in _CMD:
            if first_pass:
                result.skipped.append((source, f"{name}: geofence / rally item, not flown"))
            continue
        if cmd not in _CMD:
            raise MissionError(f"command {cmd} is not a MAVLink MAV_CMD; cannot tell whether it moves the vehicle",
                               path=path, location=item.source)
        if _is_navigation(cmd):
            raise MissionError(f"navigation command {name} has no waypoint terrafollow can follow", path=path, location=item.source)
        if first_pass:
            result.skipped.append((source, f"{name}: not a navigation command"))
    if not last_nav_was_end and result.end_action is not None:
        result.end_action = None
    return result


def _jump_reason(command: int, params: tuple[float, ...]) -> str:
    if command == JUMP_TAG:
        return f"JUMP_TAG {int(params[0])}: jump target marker"
    target = f"sequence number {int(params[0])}" if command == DO_JUMP else f"tag {int(params[0])}"
    repeat = int(params[1])
    if repeat == 0:
        return f"{command_name(command)} to {target} with repeat count 0: does not jump"
    return f"{command_name(command)} to {target}, {repeat} more time(s): the repeated waypoints are unrolled"


def _change_speed(item: MissionItem, speed: float | None, default: float | None, path: str) -> tuple[float | None, str]:
    speed_type, value = item.params[0], item.params[1]
    kind = 0 if math.isnan(speed_type) else int(speed_type)
    if kind in (2, 3):
        label = "climb" if kind == 2 else "descent"
        return speed, f"DO_CHANGE_SPEED: {label} speed {value} m/s, not a horizontal speed"
    if kind not in (0, 1):
        raise MissionError(f"DO_CHANGE_SPEED speed type {kind} is not a MAVLink SPEED_TYPE (0-3)", path=path, location=item.source)
    label = "airspeed" if kind == 0 else "ground speed"
    if math.isfinite(value) and value > 0.0:
        return float(value), f"DO_CHANGE_SPEED: {label} {value} m/s for the following waypoints"
    if value == -2.0:
        return default, f"DO_CHANGE_SPEED: back to the default speed ({default} m/s)"
    return speed, f"DO_CHANGE_SPEED: {label} unchanged (param2 {value})"
