"""QGroundControl .plan and QGC WPL 110 missions, written the way the ground stations write them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from terrafollow.errors import MissionError
from terrafollow.geodesy import path_length_m
from terrafollow.mission import AltitudeFrame, EndAction, load_mission

HOME = (39.4437, -0.5589, 241.3)


def _simple(command, frame, params, seq, alt_mode=1, **extra):
    """A SimpleItem as QGC 4.x saves it (Altitude fields only on items with a coordinate)."""
    item = {"autoContinue": True, "command": command, "doJumpId": seq, "frame": frame,
            "params": params, "type": "SimpleItem"}
    if command in (16, 22, 21, 17, 18, 19, 31, 82) and len(params) == 7:
        item.update({"AMSLAltAboveTerrain": None, "Altitude": params[6], "AltitudeMode": alt_mode})
    item.update(extra)
    return item


def _survey(first_seq: int) -> dict:
    """A Survey ComplexItem with its generated items (two transects, camera trigger on/off)."""
    pts = [(39.4400, -0.5600), (39.4400, -0.5570), (39.4390, -0.5570), (39.4390, -0.5600)]
    items = [{"autoContinue": True, "command": 206, "doJumpId": first_seq, "frame": 2,
              "params": [25, 0, 1, 0, 0, 0, 0], "type": "SimpleItem"}]
    for k, (lat, lon) in enumerate(pts, start=1):
        items.append({"autoContinue": True, "command": 16, "doJumpId": first_seq + k, "frame": 3,
                      "params": [0, 0, 0, None, lat, lon, 60], "type": "SimpleItem"})
    items.append({"autoContinue": True, "command": 206, "doJumpId": first_seq + 5, "frame": 2,
                  "params": [0, 0, 1, 0, 0, 0, 0], "type": "SimpleItem"})
    return {
        "TransectStyleComplexItem": {
            "CameraCalc": {"AdjustedFootprintFrontal": 25, "AdjustedFootprintSide": 25,
                           "CameraName": "Manual (no camera specs)", "DistanceMode": 1,
                           "DistanceToSurface": 60, "version": 1},
            "CameraShots": 12, "CameraTriggerInTurnAround": True, "HoverAndCapture": False,
            "Items": items, "Refly90Degrees": False, "TurnAroundDistance": 10,
            "VisualTransectPoints": [list(p) for p in pts], "version": 2},
        "angle": 90, "complexItemType": "survey", "entryLocation": 0, "flyAlternateTransects": False,
        "polygon": [[39.4401, -0.5601], [39.4401, -0.5569], [39.4389, -0.5569], [39.4389, -0.5601]],
        "type": "ComplexItem", "version": 5,
    }


def _plan(items, vehicle_type=2, home=HOME) -> dict:
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {"cruiseSpeed": 15, "firmwareType": 3, "globalPlanAltitudeMode": 1, "hoverSpeed": 5,
                    "items": items, "plannedHomePosition": list(home), "vehicleType": vehicle_type, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def _write(tmp_path: Path, name: str, content) -> Path:
    path = tmp_path / name
    if isinstance(content, (dict, list)):
        path.write_text(json.dumps(content, indent=4), encoding="utf-8")
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    return path


def full_plan() -> dict:
    """Takeoff at home, speed change, two waypoints, a survey, a waypoint, RTL."""
    return _plan([
        _simple(22, 3, [0, 0, 0, None, HOME[0], HOME[1], 30], 1),
        {"autoContinue": True, "command": 178, "doJumpId": 2, "frame": 2, "params": [1, 8, -1, 0, 0, 0, 0], "type": "SimpleItem"},
        _simple(16, 3, [0, 0, 0, None, 39.4420, -0.5589, 40], 3),
        _simple(16, 3, [0, 0, 0, None, 39.4405, -0.5595, 40], 4),
        _survey(5),
        _simple(16, 3, [0, 0, 0, None, 39.4380, -0.5585, 45], 11),
        {"autoContinue": True, "command": 20, "doJumpId": 12, "frame": 2, "params": [0, 0, 0, 0, 0, 0, 0], "type": "SimpleItem"},
    ])


def test_qgc_plan_navigation_items_in_flight_order(tmp_path):
    m = load_mission(_write(tmp_path, "survey.plan", full_plan()))
    assert m.format == "plan"
    assert [w.command for w in m.waypoints] == [22, 16, 16, 16, 16, 16, 16, 16]
    assert m.lat_deg.tolist() == [HOME[0], 39.4420, 39.4405, 39.4400, 39.4400, 39.4390, 39.4390, 39.4380]
    assert m.waypoints[1].source == "item 3"
    assert m.waypoints[3].source == "item 5 (survey) generated item 2"
    assert all(w.alt_frame is AltitudeFrame.RELATIVE for w in m.waypoints)
    assert [w.alt_m for w in m.waypoints] == [30, 40, 40, 60, 60, 60, 60, 45]
    assert m.home is not None and (m.home.lat_deg, m.home.lon_deg, m.home.alt_m) == HOME
    assert m.home.alt_frame is AltitudeFrame.AMSL
    assert m.end_action is EndAction.RETURN_TO_LAUNCH
    assert m.vehicle_type == 2


def test_qgc_plan_speed_from_hover_default_then_do_change_speed(tmp_path):
    m = load_mission(_write(tmp_path, "survey.plan", full_plan()))
    assert m.default_speed_mps == 5.0
    speeds = [w.speed_mps for w in m.waypoints]
    assert speeds == [5.0] + [8.0] * 7


def test_qgc_plan_fixed_wing_uses_cruise_speed(tmp_path):
    plan = full_plan()
    plan["mission"]["vehicleType"] = 1
    m = load_mission(_write(tmp_path, "fw.plan", plan))
    assert m.default_speed_mps == 15.0
    assert m.waypoints[0].speed_mps == 15.0


def test_qgc_plan_records_every_skipped_item(tmp_path):
    m = load_mission(_write(tmp_path, "survey.plan", full_plan()))
    skipped = dict(m.skipped)
    assert set(skipped) == {"item 2", "item 5 (survey) generated item 1", "item 5 (survey) generated item 6", "item 7"}
    assert "DO_CHANGE_SPEED" in skipped["item 2"] and "8" in skipped["item 2"]
    assert "DO_SET_CAM_TRIGG_DIST" in skipped["item 5 (survey) generated item 1"]
    assert "RETURN_TO_LAUNCH" in skipped["item 7"]


def test_qgc_plan_takeoff_without_position_is_not_a_waypoint_at_null_island(tmp_path):
    for lat_lon in ([None, None], [0, 0]):
        plan = _plan([
            _simple(22, 3, [0, 0, 0, None, *lat_lon, 25], 1),
            _simple(16, 3, [0, 0, 0, None, 39.4420, -0.5589, 40], 2),
            _simple(21, 3, [0, 0, 0, None, 39.4410, -0.5589, 0], 3),
        ])
        m = load_mission(_write(tmp_path, "takeoff.plan", plan))
        assert [w.command for w in m.waypoints] == [16, 21]
        assert m.takeoff_alt_m == 25 and m.takeoff_alt_frame is AltitudeFrame.RELATIVE
        assert m.end_action is EndAction.LAND
        assert "without a position" in dict(m.skipped)["item 1"]


def test_qgc_plan_calc_above_terrain_keeps_planned_height_above_ground(tmp_path):
    # AltitudeMode 3: QGC writes frame GLOBAL with its own AMSL conversion in param7 and the
    # planner's height above terrain in "Altitude".
    item = _simple(16, 0, [0, 0, 0, None, 39.4420, -0.5589, 301.7], 1, alt_mode=3)
    item["Altitude"] = 40
    item["AMSLAltAboveTerrain"] = 301.7
    m = load_mission(_write(tmp_path, "terrain.plan", _plan([item])))
    wp = m.waypoints[0]
    assert (wp.alt_m, wp.alt_frame) == (40, AltitudeFrame.TERRAIN)


def test_qgc_plan_terrain_and_amsl_frames(tmp_path):
    m = load_mission(_write(tmp_path, "frames.plan", _plan([
        _simple(16, 10, [0, 0, 0, None, 39.4420, -0.5589, 40], 1, alt_mode=4),
        _simple(16, 0, [0, 0, 0, None, 39.4410, -0.5589, 300], 2, alt_mode=2),
        _simple(16, 6, [0, 0, 0, None, 39.4400, -0.5589, 50], 3),
    ])))
    assert [w.alt_frame for w in m.waypoints] == [AltitudeFrame.TERRAIN, AltitudeFrame.AMSL, AltitudeFrame.RELATIVE]


def test_qgc_plan_landing_pattern_becomes_approach_and_land(tmp_path):
    landing = {"altitudesAreRelative": True, "complexItemType": "fwLandingPattern",
               "landCoordinate": [39.4380, -0.5589, 0], "landingApproachCoordinate": [39.4420, -0.5600, 40],
               "loiterClockwise": True, "loiterRadius": 75, "stopTakingPhotos": True, "stopVideoPhotos": True,
               "type": "ComplexItem", "useLoiterToAlt": True, "version": 2}
    m = load_mission(_write(tmp_path, "land.plan", _plan([_simple(16, 3, [0, 0, 0, None, 39.4450, -0.5589, 50], 1), landing], vehicle_type=1)))
    assert [w.command for w in m.waypoints] == [16, 31, 21]
    assert m.waypoints[-1].lat_deg == 39.4380
    assert m.end_action is EndAction.LAND


def test_qgc_plan_structure_scan_is_refused_not_dropped(tmp_path):
    scan = {"Altitude": 50, "complexItemType": "StructureScan", "Layers": 1, "StructureHeight": 25,
            "altitudeRelative": True, "polygon": [[39.44, -0.55], [39.44, -0.54], [39.43, -0.54]],
            "type": "ComplexItem", "version": 3}
    with pytest.raises(MissionError, match=r"item 2.*StructureScan"):
        load_mission(_write(tmp_path, "scan.plan", _plan([_simple(16, 3, [0, 0, 0, None, 39.4, -0.5, 50], 1), scan])))


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t39.443700\t-0.558900\t241.300000\t1
1\t0\t3\t22\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t30.000000\t1
2\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t39.442000\t-0.558900\t40.000000\t1
3\t0\t0\t183\t9.000000\t1900.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1
4\t0\t3\t178\t1.000000\t6.000000\t-1.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1
5\t0\t10\t16\t2.000000\t0.000000\t0.000000\t0.000000\t39.440500\t-0.559500\t40.000000\t1
6\t0\t3\t82\t0.000000\t0.000000\t0.000000\t0.000000\t39.438000\t-0.558500\t45.000000\t1
7\t0\t3\t20\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1
"""


def test_mission_planner_waypoints_home_line_and_skipped_servo(tmp_path):
    m = load_mission(_write(tmp_path, "mp.waypoints", WPL))
    assert m.format == "wpl"
    assert m.home is not None and (m.home.lat_deg, m.home.lon_deg, m.home.alt_m) == HOME
    assert m.home.alt_frame is AltitudeFrame.AMSL and m.home.source == "line 2 (home)"
    assert [w.source for w in m.waypoints] == ["line 4", "line 7", "line 8"]
    assert [w.command for w in m.waypoints] == [16, 16, 82]
    assert [w.alt_frame for w in m.waypoints] == [AltitudeFrame.RELATIVE, AltitudeFrame.TERRAIN, AltitudeFrame.RELATIVE]
    assert [w.speed_mps for w in m.waypoints] == [None, 6.0, 6.0]
    assert (m.takeoff_alt_m, m.takeoff_alt_frame) == (30.0, AltitudeFrame.RELATIVE)
    assert m.end_action is EndAction.RETURN_TO_LAUNCH
    assert "DO_SET_SERVO" in dict(m.skipped)["line 5"]


def test_wpl_spaces_instead_of_tabs_and_txt_extension(tmp_path):
    m = load_mission(_write(tmp_path, "mp.txt", WPL.replace("\t", "  ")))
    assert len(m.waypoints) == 3


def test_wpl_do_jump_is_unrolled(tmp_path):
    text = "\n".join([
        "QGC WPL 110",
        "0\t1\t0\t16\t0\t0\t0\t0\t39.4437\t-0.5589\t241.3\t1",
        "1\t0\t3\t16\t0\t0\t0\t0\t39.4420\t-0.5589\t40\t1",
        "2\t0\t3\t16\t0\t0\t0\t0\t39.4410\t-0.5580\t40\t1",
        "3\t0\t0\t177\t1\t2\t0\t0\t0\t0\t0\t1",
        "4\t0\t3\t16\t0\t0\t0\t0\t39.4400\t-0.5589\t40\t1",
    ])
    m = load_mission(_write(tmp_path, "loop.waypoints", text))
    assert [w.source for w in m.waypoints] == [
        "line 3", "line 4", "line 3 (pass 2)", "line 4 (pass 2)", "line 3 (pass 3)", "line 4 (pass 3)", "line 6"]
    a, b, end = (39.4420, -0.5589), (39.4410, -0.5580), (39.4400, -0.5589)
    flown = [a, b, a, b, a, b, end]
    assert m.length_m == pytest.approx(path_length_m([p[0] for p in flown], [p[1] for p in flown]), abs=1e-6)


def test_wpl_120_has_no_home_line(tmp_path):
    text = "QGC WPL 120\n0\t1\t3\t16\t0\t0\t0\t0\t39.4420\t-0.5589\t40\t1\n1\t0\t3\t16\t0\t0\t0\t0\t39.4410\t-0.5589\t40\t1\n"
    m = load_mission(_write(tmp_path, "old.txt", text))
    assert m.home is None and len(m.waypoints) == 2


@pytest.mark.parametrize("text, where, what", [
    ("QGC WPL 100\n0\t1\t0\t16\t0\t0\t0\t0\t1\t1\t1\t1\n", "line 1", "header"),
    ("lat,lon\n39.4,-0.5\n", "line 1", "header"),
    (WPL.replace("1\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t39.442000", "1\t0\t3\t16\t0.000000\t0.000000\t0.000000\t39.442000", 0)
     + "8\t0\t3\t16\t0\t0\t0\t39.44\t-0.55\t40\t1\n", "line 10", "12 fields"),
    (WPL.replace("39.442000", "139.442000"), "line 4", "latitude"),
    (WPL.replace("-0.559500", "-190.559500"), "line 7", "longitude"),
    (WPL.replace("39.442000", "nan"), "line 4", "incomplete position"),
    (WPL.replace("\t183\t", "\t31999\t"), "line 5", "not a MAVLink"),
    (WPL.replace("3\t0\t0\t183\t9.000000\t1900.000000", "3\t0\t0\t177\t2.000000\t-1.000000"), "line 5", "forever"),
    (WPL.replace("6\t0\t3\t82", "6\t0\t1\t82"), "line 8", "MAV_FRAME_LOCAL_NED"),
    (WPL + "8\t0\t3\t16\t0\t0\t0\t0\t39.44\t-0.55\t40\t1\n", "line 10", "after NAV_RETURN_TO_LAUNCH"),
    (WPL.replace("6\t0\t3\t82", "6\t0\t3\t92"), "line 8", "GUIDED_ENABLE"),
])
def test_wpl_errors_name_the_line(tmp_path, text, where, what):
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "bad.waypoints", text))
    assert info.value.location == where
    assert what in str(info.value)
    assert str(tmp_path / "bad.waypoints") in str(info.value)


@pytest.mark.parametrize("content, where, what", [
    ('{"fileType": "Plan", "mission": {"items": [}', "line 1, column 44", "not valid JSON"),
    ({"fileType": "Mission", "mission": {"items": []}}, None, "fileType"),
    (_plan([{"autoContinue": True, "command": 178, "frame": 2, "params": [1, 5, -1, 0, 0, 0, 0], "type": "SimpleItem"}]),
     None, "no navigation waypoint"),
    (_plan([_simple(16, 3, [0, 0, 0, None, 39.44, -0.55], 1)]), "item 1", "7 values"),
    (_plan([_simple(16, 3, [0, 0, 0, None, 39.44, "east", 40], 1)]), "item 1", "param6"),
    (_plan([_simple(16, 3, [0, 0, 0, None, 95.0, -0.55, 40], 1)]), "item 1", "latitude 95.0"),
    (_plan([_simple(16, 3, [0, 0, 0, None, 0, 0, 40], 1)]), None, "no navigation waypoint"),
    (_plan([_simple(16, 3, [0, 0, 0, None, 39.44, None, 40], 1)]), "item 1", "incomplete position"),
    (_plan([{"type": "Waypoint"}]), "item 1", "unknown mission item type"),
    (_plan([_simple(16, 3, [0, 0, 0, None, 39.44, -0.55, 40], 1)], home=(120.0, 0.5, 10)), "plannedHomePosition", "latitude"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "line 3", "binary"),
])
def test_plan_errors_name_the_item(tmp_path, content, where, what):
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "bad.plan", content))
    assert info.value.location == where
    assert what in str(info.value)


def test_plan_nan_literal_altitude_is_no_altitude(tmp_path):
    text = json.dumps(_plan([_simple(16, 3, [0, 0, 0, None, 39.44, -0.55, math.nan], 1)]))
    assert "NaN" in text
    m = load_mission(_write(tmp_path, "nan.plan", text))
    assert m.waypoints[0].alt_m is None


def test_wpl_comments_jump_tags_and_loiter_here(tmp_path):
    # As ArduPilot's autotest missions are written: '#' comment lines, a loiter with no position
    # of its own, a JUMP_TAG / DO_JUMP_TAG loop and a DO_JUMP that does not repeat.
    text = "\n".join([
        "QGC WPL 110",
        "# home",
        "0\t1\t0\t16\t0\t0\t0\t0\t-35.362938\t149.165085\t585\t1",
        "1\t0\t3\t22\t15\t0\t0\t0\t-35.361279\t149.164230\t40\t1",
        "# one turn where the aircraft is",
        "2\t0\t3\t18\t1\t0\t80\t0\t0\t0\t100\t1",
        "3\t0\t0\t600\t7\t0\t0\t0\t0\t0\t0\t1",
        "4\t0\t3\t16\t0\t0\t0\t0\t-35.367430\t149.155171\t100\t1",
        "5\t0\t3\t16\t0\t0\t0\t0\t-35.365633\t149.161780\t100\t1",
        "6\t0\t0\t601\t7\t1\t0\t0\t0\t0\t0\t1",
        "7\t0\t0\t177\t1\t0\t0\t0\t0\t0\t0\t1",
        "8\t0\t3\t21\t0\t0\t0\t1\t-35.363041\t149.165222\t0\t1",
    ])
    m = load_mission(_write(tmp_path, "tags.txt", text))
    assert [w.source for w in m.waypoints] == ["line 4", "line 8", "line 9", "line 8 (pass 2)", "line 9 (pass 2)", "line 12"]
    skipped = dict(m.skipped)
    assert "where the vehicle is" in skipped["line 6"]
    assert "does not jump" in skipped["line 11"]
    assert m.end_action is EndAction.LAND


def test_plan_terrain_following_survey_keeps_distance_to_surface(tmp_path):
    survey = _survey(2)
    survey["TransectStyleComplexItem"]["CameraCalc"]["DistanceMode"] = 3
    for item in survey["TransectStyleComplexItem"]["Items"]:
        item["frame"] = 0
        item["params"][6] = 312.5
    m = load_mission(_write(tmp_path, "tf.plan", _plan([_simple(16, 3, [0, 0, 0, None, 39.4420, -0.5589, 40], 1), survey])))
    assert [(w.alt_m, w.alt_frame) for w in m.waypoints[1:]] == [(60.0, AltitudeFrame.TERRAIN)] * 4


def test_plan_mission_version_1_is_refused(tmp_path):
    plan = {"fileType": "Plan", "mission": {"version": 1, "complexItems": [], "items": []}, "version": 1}
    with pytest.raises(MissionError, match="version 1"):
        load_mission(_write(tmp_path, "old.plan", plan))


def test_do_change_speed_minus_two_returns_to_default(tmp_path):
    speed = lambda value: {"autoContinue": True, "command": 178, "frame": 2, "params": [1, value, -1, 0, 0, 0, 0], "type": "SimpleItem"}
    m = load_mission(_write(tmp_path, "speeds.plan", _plan([
        speed(9), _simple(16, 3, [0, 0, 0, None, 39.4420, -0.5589, 40], 2),
        speed(-1), _simple(16, 3, [0, 0, 0, None, 39.4410, -0.5589, 40], 4),
        speed(-2), _simple(16, 3, [0, 0, 0, None, 39.4400, -0.5589, 40], 6),
    ])))
    assert [w.speed_mps for w in m.waypoints] == [9.0, 9.0, 5.0]


def test_wpl_110_without_home_line_keeps_every_item(tmp_path):
    text = "QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t39.4420\t-0.5589\t40\t1\n2\t0\t3\t16\t0\t0\t0\t0\t39.4410\t-0.5589\t40\t1\n"
    m = load_mission(_write(tmp_path, "nohome.waypoints", text))
    assert m.home is None and [w.source for w in m.waypoints] == ["line 2", "line 3"]


# ---------------------------------------------------------------- hostile JSON (issue 13)

@pytest.mark.parametrize("text, what", [
    ("[" * 100_000 + "]" * 100_000, "JSON nested too deeply"),                      # RecursionError in json
    ('{"fileType": "Plan", "version": ' + "1" * 5000 + "}", "not a usable JSON plan"),  # int digit limit
])
def test_plan_json_that_python_cannot_hold_is_a_mission_error(tmp_path, text, what):
    with pytest.raises(MissionError, match=rf"deep\.plan: {what}"):
        load_mission(_write(tmp_path, "deep.plan", text))


def test_plan_number_beyond_float_range_is_a_mission_error_naming_the_item(tmp_path):
    plan = _plan([_simple(16, 3, [0, 0, 0, None, 39.44, -0.558, 10 ** 400], 1)])
    with pytest.raises(MissionError, match=r"big\.plan: item 1: param7 1000.*far out of range"):
        load_mission(_write(tmp_path, "big.plan", plan))
