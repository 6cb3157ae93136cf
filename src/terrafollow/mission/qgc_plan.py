"""QGroundControl ``.plan`` files (JSON, fileType "Plan", mission version 2).

Follows QGC's dev guide "Plan File Format" and its loader (MissionController, SimpleMissionItem,
TransectStyleComplexItem, LandingComplexItem):

* ``mission.items`` holds SimpleItem objects (``command``, ``frame``, ``params`` = param1..7 with
  null for NaN, lat/lon/alt in params 5-7, ``doJumpId`` = sequence number) and ComplexItem objects.
  The old item form with a separate ``coordinate`` [lat, lon, alt] and four params is accepted.
* ``AltitudeMode`` 3 ("calculated above terrain"): QGC stores the planner's height above terrain
  in ``Altitude`` and its own AMSL conversion (from its terrain tiles) in param7 with frame GLOBAL.
  The waypoint keeps the intent: ``Altitude`` metres, TERRAIN frame. Other modes follow the frame.
* Survey and CorridorScan ComplexItems carry the generated simple items in
  ``TransectStyleComplexItem.Items``: those are used as they are (their frames and altitudes),
  except when the transect is planned "calculated above terrain" (CameraCalc ``DistanceMode`` 3,
  or ``FollowTerrain`` in version-1 transects): like a SimpleItem in AltitudeMode 3 they then keep
  the intent, ``DistanceToSurface`` metres above TERRAIN.
  Landing patterns (``fwLandingPattern``, ``vtolLandingPattern``) become their final-approach
  point and their land point, as QGC uploads them. A StructureScan stores no generated items, so
  it is an error (QGC would regenerate them; terrafollow does not re-implement that geometry).
* ``plannedHomePosition`` [lat, lon, alt AMSL] is the home (None if 0, 0). ``hoverSpeed`` is the
  default speed for multirotors (and when ``vehicleType`` is absent), ``cruiseSpeed`` for fixed
  wing and VTOL types; it is QGC's planning default, used as the waypoints' speed until a
  DO_CHANGE_SPEED says otherwise.

The mission object of QGC 3.2 and older (version 1, separate ``complexItems``) is refused with
a message rather than misread. Sources are "item N", the N-th entry (from 1) of ``mission.items``,
which is QGroundControl's item number while no complex item precedes it; the generated items of
a complex item are "item N (survey) generated item k" (from 1).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _mav

from terrafollow.errors import MissionError
from terrafollow.mission._text import decode_text
from terrafollow.mission.mavlink_items import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_VTOL_LAND,
    MissionItem,
    convert_items,
)
from terrafollow.mission.model import AltitudeFrame, Mission, make_waypoint

_ALT_MODE_CALC_ABOVE_TERRAIN = 3
_FIXED_WING_TYPES = frozenset(
    k for k, entry in _mav.enums["MAV_TYPE"].items()
    if entry.name == "MAV_TYPE_FIXED_WING" or entry.name.startswith("MAV_TYPE_VTOL_")
)


def _number(value: Any, what: str, path: str, location: str) -> float:
    """A JSON number (null -> NaN); MissionError otherwise."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionError(f"{what} must be a number or null, got {value!r}"[:200], path=path, location=location)
    try:
        return float(value)
    except OverflowError:
        raise MissionError(f"{what} {str(value)[:20]}... is far out of range", path=path, location=location) from None


def _integer(value: Any, what: str, path: str, location: str) -> int:
    number = _number(value, what, path, location)
    if not math.isfinite(number) or number != int(number):
        raise MissionError(f"{what} must be an integer, got {value!r}", path=path, location=location)
    return int(number)


def _simple_item(obj: Any, seq: int, path: str, source: str) -> MissionItem:
    if not isinstance(obj, dict):
        raise MissionError("mission item is not a JSON object", path=path, location=source)
    for key in ("command", "frame", "params"):
        if key not in obj:
            raise MissionError(f"SimpleItem has no '{key}'", path=path, location=source)
    command = _integer(obj["command"], "command", path, source)
    frame = _integer(obj["frame"], "frame", path, source)
    params = obj["params"]
    if not isinstance(params, list):
        raise MissionError("'params' must be a list", path=path, location=source)
    if len(params) == 4 and isinstance(obj.get("coordinate"), list) and len(obj["coordinate"]) == 3:
        params = params + obj["coordinate"]
    if len(params) != 7:
        raise MissionError(f"'params' must hold 7 values (param1..4, lat, lon, alt), got {len(params)}", path=path, location=source)
    values = tuple(_number(v, f"param{i + 1}", path, source) for i, v in enumerate(params))
    if "doJumpId" in obj:
        seq = _integer(obj["doJumpId"], "doJumpId", path, source)
    override = None
    if obj.get("AltitudeMode") == _ALT_MODE_CALC_ABOVE_TERRAIN and "Altitude" in obj:
        above = _number(obj["Altitude"], "Altitude", path, source)
        override = (None if math.isnan(above) else above, AltitudeFrame.TERRAIN)
    return MissionItem(seq, command, frame, values, source, override)  # type: ignore[arg-type]


def _terrain_intent(transect: dict, path: str, source: str) -> tuple[float, AltitudeFrame] | None:
    """(height above terrain, TERRAIN) for a transect planned "calculated above terrain", else None.

    That is CameraCalc ``DistanceMode`` 3, or ``FollowTerrain`` true in version-1 transects. QGC
    then writes the generated items in frame GLOBAL with AMSL altitudes from its own terrain tiles.
    """
    camera = transect.get("CameraCalc")
    camera = camera if isinstance(camera, dict) else {}
    follows = camera.get("DistanceMode") == _ALT_MODE_CALC_ABOVE_TERRAIN or transect.get("FollowTerrain") is True
    if not follows:
        return None
    height = _number(camera.get("DistanceToSurface"), "CameraCalc.DistanceToSurface", path, source)
    if not (math.isfinite(height) and height > 0.0):
        raise MissionError(f"terrain-following transect with DistanceToSurface {height} m", path=path, location=source)
    return height, AltitudeFrame.TERRAIN


def _coordinate(value: Any, what: str, path: str, location: str) -> tuple[float, float, float]:
    if not (isinstance(value, list) and len(value) == 3):
        raise MissionError(f"{what} must be [lat, lon, alt]", path=path, location=location)
    lat, lon, alt = (_number(v, what, path, location) for v in value)
    return lat, lon, alt


def _landing_items(obj: dict, kind: str, seq: int, path: str, source: str) -> list[MissionItem]:
    """The items QGC uploads for a landing pattern: [DO_CHANGE_SPEED], final approach, land."""
    approach_key = "landingApproachCoordinate" if "landingApproachCoordinate" in obj else "loiterCoordinate"
    if approach_key not in obj or "landCoordinate" not in obj:
        raise MissionError(f"{kind} needs 'landingApproachCoordinate' (or 'loiterCoordinate') and 'landCoordinate'",
                           path=path, location=source)
    approach = _coordinate(obj[approach_key], approach_key, path, source)
    land = _coordinate(obj["landCoordinate"], "landCoordinate", path, source)
    if "altitudesAreRelative" in obj:
        relative = bool(obj["altitudesAreRelative"])
    else:
        relative = bool(obj.get("loiterAltitudeRelative", True)) or bool(obj.get("landAltitudeRelative", True))
    frame = _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative else _mav.MAV_FRAME_GLOBAL
    nan = math.nan
    items = []
    if obj.get("useDoChangeSpeed") and obj.get("finalApproachSpeed") is not None:
        speed = _number(obj["finalApproachSpeed"], "finalApproachSpeed", path, source)
        items.append(MissionItem(seq, DO_CHANGE_SPEED, _mav.MAV_FRAME_MISSION,
                                 (0.0, speed, -1.0, 0.0, 0.0, 0.0, 0.0), f"{source} approach speed"))
        seq += 1
    loiter = obj.get("useLoiterToAlt", True)
    approach_cmd = _mav.MAV_CMD_NAV_LOITER_TO_ALT if loiter else _mav.MAV_CMD_NAV_WAYPOINT
    items.append(MissionItem(seq, approach_cmd, frame, (nan, nan, nan, nan, *approach), f"{source} final approach"))
    land_cmd = NAV_VTOL_LAND if kind == "vtolLandingPattern" else NAV_LAND
    items.append(MissionItem(seq + 1, land_cmd, frame, (nan, nan, nan, nan, *land), f"{source} land"))
    return items


def read_plan(data: bytes, path: str) -> Mission:
    """Read a QGroundControl ``.plan`` file's bytes; see the module docstring for the rules."""
    text = decode_text(data, path, "QGroundControl JSON plan")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(f"not valid JSON: {exc.msg}", path=path, location=f"line {exc.lineno}, column {exc.colno}") from None
    except RecursionError:
        raise MissionError("JSON nested too deeply to be a QGroundControl plan", path=path) from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise MissionError(f"not a usable JSON plan: {exc}", path=path) from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        found = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
        raise MissionError(f"not a QGroundControl plan: fileType is {found!r}, expected 'Plan'", path=path)
    mission = doc.get("mission")
    if isinstance(mission, dict) and (mission.get("version") == 1 or "complexItems" in mission):
        raise MissionError("mission object version 1 (QGroundControl 3.2 and older) is not supported; "
                           "open and save the plan in a current QGroundControl", path=path, location="mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionError("plan has no 'mission' object with an 'items' list", path=path, location="mission")

    home = None
    if "plannedHomePosition" in mission:
        lat, lon, alt = _coordinate(mission["plannedHomePosition"], "plannedHomePosition", path, "plannedHomePosition")
        if not (lat == 0.0 and lon == 0.0):
            home = make_waypoint(path, lat, lon, None if math.isnan(alt) else alt, AltitudeFrame.AMSL, None,
                                 "plannedHomePosition")

    vehicle_type = None
    if mission.get("vehicleType") is not None:
        vehicle_type = _integer(mission["vehicleType"], "vehicleType", path, "mission")
    speed_key = "cruiseSpeed" if vehicle_type in _FIXED_WING_TYPES else "hoverSpeed"
    default_speed = None
    if mission.get(speed_key) is not None:
        default_speed = _number(mission[speed_key], speed_key, path, "mission")
        if not (math.isfinite(default_speed) and default_speed > 0.0):
            raise MissionError(f"{speed_key} {default_speed} m/s must be positive", path=path, location="mission")

    items: list[MissionItem] = []
    seq = 1
    for i, obj in enumerate(mission["items"], start=1):
        source = f"item {i}"
        if not isinstance(obj, dict):
            raise MissionError("mission item is not a JSON object", path=path, location=source)
        kind = obj.get("type")
        if kind == "SimpleItem":
            item = _simple_item(obj, seq, path, source)
            items.append(item)
            seq = item.seq + 1
        elif kind == "ComplexItem":
            ctype = obj.get("complexItemType")
            if isinstance(obj.get("TransectStyleComplexItem"), dict):
                transect = obj["TransectStyleComplexItem"]
                inner = transect.get("Items")
                if not isinstance(inner, list):
                    raise MissionError(f"{ctype} complex item has no generated 'Items' list", path=path, location=source)
                override = _terrain_intent(transect, path, source)
                for k, sub in enumerate(inner, start=1):
                    sub_item = _simple_item(sub, seq, path, f"{source} ({ctype}) generated item {k}")
                    if override is not None:
                        sub_item = replace(sub_item, alt_override=override)
                    items.append(sub_item)
                    seq = sub_item.seq + 1
            elif ctype in ("survey", "CorridorScan"):
                raise MissionError(f"{ctype} complex item has no 'TransectStyleComplexItem' with its generated items",
                                   path=path, location=source)
            elif ctype in ("fwLandingPattern", "vtolLandingPattern"):
                landing = _landing_items(obj, ctype, seq, path, source)
                items.extend(landing)
                seq = landing[-1].seq + 1
            elif ctype == "StructureScan":
                raise MissionError(
                    "StructureScan complex item: QGroundControl stores no generated waypoints for it in the "
                    "plan; upload it to a vehicle (or SITL) and save the mission from there as .waypoints",
                    path=path, location=source)
            else:
                raise MissionError(f"unsupported complex item type {ctype!r}", path=path, location=source)
        else:
            raise MissionError(f"unknown mission item type {kind!r} (expected SimpleItem or ComplexItem)", path=path, location=source)

    if not items:
        raise MissionError("plan has no mission items", path=path, location="mission.items")
    return convert_items(items, path, default_speed).mission(path, "plan", home, default_speed_mps=default_speed,
                                                             vehicle_type=vehicle_type)
