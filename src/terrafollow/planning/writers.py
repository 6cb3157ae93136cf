"""Write a :class:`PlannedMission` as QGroundControl ``.plan``, ``QGC WPL 110``, KML or CSV.

Each format is read back by the project's own readers (:func:`terrafollow.mission.load_mission`)
into the same waypoints (tested).

* ``.plan``: QGroundControl's plan file (dev guide "Plan File Format"): top level ``fileType``
  "Plan", ``version`` 1, ``groundStation``, ``mission``, ``geoFence``, ``rallyPoints``; the mission
  object version 2 with ``cruiseSpeed``, ``hoverSpeed``, ``firmwareType`` 3 (ArduPilot),
  ``vehicleType`` 2 (quadrotor), ``globalPlanAltitudeMode``, ``plannedHomePosition`` [lat, lon,
  alt AMSL] and ``items`` of SimpleItems (``autoContinue``, ``command``, ``doJumpId`` = sequence
  number from 1, ``frame``, ``params`` [7], ``type``; items with a position also ``Altitude``,
  ``AltitudeMode`` (1 relative, 2 AMSL, 4 terrain frame: QGC's AltMode enum AltitudeModeRelative,
  AltitudeModeAbsolute, AltitudeModeTerrainFrame, with ``frame`` 3, 0, 10) and ``AMSLAltAboveTerrain``
  (null: the altitudes are not QGC's "calculated above terrain"); ``globalPlanAltitudeMode`` is the
  waypoints' mode.
* ``.waypoints`` / ``.txt``: QGC WPL 110, tab-separated, line 0 the home (frame 0, AMSL).
* ``.kml``: one LineString in ``altitudeMode`` absolute (heights above sea level in the DEM's
  datum; for a terrain-frame plan the heights AUTO targets at the waypoints), for Google Earth; KML holds no take-off, speed or end items.
* ``.csv``: one row per waypoint: ``lat_deg, lon_deg``, the height in the plan's frame
  (``rel_alt_m``, ``amsl_m``, or ``agl_m`` above ArduPilot's grid for a terrain-frame plan), ``speed_mps`` (to that waypoint), ``ground_m`` and
  ``planned_agl_m``; like KML it holds waypoints only.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from xml.sax.saxutils import escape

from terrafollow.errors import ConfigurationError
from terrafollow.planning.params import PLAN_SUFFIXES
from terrafollow.planning.planner import MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT, PlannedMission

QGC_FIRMWARE_ARDUPILOT = 3
QGC_VEHICLE_QUADROTOR = 2
QGC_ALT_MODE_RELATIVE = 1
QGC_ALT_MODE_ABSOLUTE = 2
QGC_ALT_MODE_TERRAIN_FRAME = 4
_QGC_MODES = {MAV_FRAME_GLOBAL_RELATIVE_ALT: QGC_ALT_MODE_RELATIVE, MAV_FRAME_GLOBAL_TERRAIN_ALT: QGC_ALT_MODE_TERRAIN_FRAME}
_POSITIONAL = frozenset({16, 21, 22})


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else value


def plan_document(planned: PlannedMission) -> dict:
    """The QGroundControl plan file's JSON object."""
    mode = _QGC_MODES.get(planned.frame, QGC_ALT_MODE_ABSOLUTE)
    items = []
    for seq, item in enumerate(planned.items, start=1):
        obj: dict = {}
        if item.command in _POSITIONAL:
            item_mode = _QGC_MODES.get(item.frame, QGC_ALT_MODE_ABSOLUTE)
            obj.update(AMSLAltAboveTerrain=None, Altitude=item.alt_m, AltitudeMode=item_mode)
        obj.update(autoContinue=True, command=item.command, doJumpId=seq, frame=item.frame,
                   params=[_json_number(v) for v in item.params], type="SimpleItem")
        items.append(obj)
    lat, lon, alt = planned.home
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "terrafollow",
        "mission": {
            "cruiseSpeed": planned.speed_mps,
            "firmwareType": QGC_FIRMWARE_ARDUPILOT,
            "globalPlanAltitudeMode": mode,
            "hoverSpeed": planned.speed_mps,
            "items": items,
            "plannedHomePosition": [lat, lon, alt],
            "vehicleType": QGC_VEHICLE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def write_plan(planned: PlannedMission, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    path.write_text(json.dumps(plan_document(planned), indent=4) + "\n")
    return path


def _g(value: float) -> str:
    return repr(float(value))


def write_wpl(planned: PlannedMission, path: str | os.PathLike[str]) -> Path:
    lat, lon, alt = planned.home
    lines = ["QGC WPL 110", "\t".join(["0", "1", "0", "16", "0", "0", "0", "0", _g(lat), _g(lon), _g(alt), "1"])]
    for seq, item in enumerate(planned.items, start=1):
        lines.append("\t".join([str(seq), "0", str(item.frame), str(item.command), *(_g(v) for v in item.params), "1"]))
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def write_kml(planned: PlannedMission, path: str | os.PathLike[str]) -> Path:
    coords = " ".join(f"{float(lo)!r},{float(la)!r},{z:.3f}" for la, lo, z in
                      zip(planned.waypoint_lat_deg, planned.waypoint_lon_deg, planned.waypoint_alt_m))
    p = planned.params
    text = f"""<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2">
  <Document>
    <name>{escape(planned.name)}</name>
    <Placemark>
      <name>terrain-adjusted route</name>
      <description>{escape(f"{planned.n_waypoints} waypoints planned by terrafollow at {p.agl_m:g} +- {p.tolerance_m:g} m "
                           f"above the DEM ground; absolute heights in the DEM's vertical datum ({planned.vertical_datum}); "
                           f"source {planned.source}")}</description>
      <LineString>
        <altitudeMode>absolute</altitudeMode>
        <coordinates>{coords}</coordinates>
      </LineString>
    </Placemark>
  </Document>
</kml>
"""
    path = Path(path)
    path.write_text(text, encoding="utf-8")
    return path


def write_csv(planned: PlannedMission, path: str | os.PathLike[str]) -> Path:
    column = {MAV_FRAME_GLOBAL_RELATIVE_ALT: "rel_alt_m", MAV_FRAME_GLOBAL_TERRAIN_ALT: "agl_m"}.get(planned.frame, "amsl_m")
    offset = planned.home[2] if planned.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT else 0.0
    written = [it.alt_m for it in planned.items if it.command == 16]
    path = Path(path)
    speeds = [planned.speed_mps, *planned.leg_speed_mps]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["seq", "lat_deg", "lon_deg", column, "speed_mps", f"ground_m_{planned.vertical_datum}", "planned_agl_m"])
        for i, (la, lo, z, g) in enumerate(zip(planned.waypoint_lat_deg, planned.waypoint_lon_deg,
                                               planned.waypoint_alt_m, planned.waypoint_ground_m)):
            alt = written[i] if planned.frame == MAV_FRAME_GLOBAL_TERRAIN_ALT else z - offset
            w.writerow([i, repr(float(la)), repr(float(lo)), f"{alt:.4f}", f"{speeds[i]:.2f}", f"{g:.3f}",
                        f"{z - g:.3f}"])
    return path


WRITERS = {".plan": write_plan, ".waypoints": write_wpl, ".txt": write_wpl, ".kml": write_kml, ".csv": write_csv}
assert tuple(WRITERS) == PLAN_SUFFIXES


def write_planned(planned: PlannedMission, path: str | os.PathLike[str]) -> Path:
    """Write in the format the extension names (.plan, .waypoints/.txt, .kml, .csv)."""
    suffix = Path(path).suffix.lower()
    writer = WRITERS.get(suffix)
    if writer is None:
        raise ConfigurationError(f"{path}: cannot write a plan as {suffix or '(no extension)'!r}; "
                                 f"use one of {', '.join(WRITERS)}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return writer(planned, path)

