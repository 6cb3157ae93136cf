"""Re-targeting a GUIDED flight against the emulator: a route from the control socket or uploaded by a
ground station replaces the current one after the pre-flight check; a refused one keeps it."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from terrafollow.cli.main import main
from terrafollow.link import EXIT_COMPLETE, FlyConfig, fly
from terrafollow.link.emulator import Emulator, EmulatorConfig
from terrafollow.link.emulator.mission import StoredItem
from terrafollow.link.limits import CommandLimits
from terrafollow.link.retarget import send_route
from terrafollow.mission import load_mission
from tests.test_fly import AGL_M, FRAME, HOME, MIN_CLEARANCE_M, SPEEDUP, controller, free_port, terrain, write_mission  # noqa: F401


def _start(tmp_path, terrain, mission_path, **cfg_kwargs):  # noqa: F811
    port = free_port()
    emu = Emulator(EmulatorConfig(listen=f"tcpin:127.0.0.1:{port}", home_lat_deg=HOME[0],
                                  home_lon_deg=HOME[1], home_alt_m=terrain.height_m(HOME[0], HOME[1]),
                                  speedup=SPEEDUP, airborne_agl_m=AGL_M), ground=terrain.height_m).start()
    lines: list[str] = []
    cfg = FlyConfig(connect=f"tcp:127.0.0.1:{port}", controller=controller(), speedup=SPEEDUP,
                    limits=CommandLimits(min_clearance_m=MIN_CLEARANCE_M), log_path=tmp_path / "fly.csv",
                    tlog_path=tmp_path / "fly.tlog", heartbeat_timeout_s=10.0, **cfg_kwargs)
    box: dict = {}
    thread = threading.Thread(target=lambda: box.update(result=fly(terrain, load_mission(mission_path), cfg,
                                                                   out=lines.append)), daemon=True)
    thread.start()
    return emu, thread, box, lines


def _wait(condition, timeout_s=60.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.05)
    return False


def _final_en(emu):
    last = [s for s in emu.truth if s.armed][-1]
    east, north = FRAME.to_local(last.lat_deg, last.lon_deg)
    return float(east), float(north)


def test_control_socket_route_is_checked_then_followed(tmp_path, terrain):  # noqa: F811
    first = write_mission(tmp_path, [(0.0, 0.0), (300.0, 0.0)], "first.waypoints")
    new = write_mission(tmp_path, [(-100.0, 150.0), (-200.0, 150.0)], "new.waypoints")
    off_dem = write_mission(tmp_path, [(0.0, 400.0), (0.0, 900.0)], "off.waypoints")
    sock = tmp_path / "fly.sock"
    emu, thread, box, lines = _start(tmp_path, terrain, first, control_socket=sock)
    try:
        assert _wait(lambda: emu.mission_time_s is not None and emu.mission_time_s > 10.0)
        answer = send_route(sock, off_dem)
        assert answer.startswith("refused:") and "DEM" in answer
        assert any("REFUSED, keeping the current one" in line for line in lines)
        assert thread.is_alive()  # the flight goes on
        answer = send_route(sock, new)
        assert answer.startswith("accepted: 2 waypoints")
        thread.join(timeout=120.0)
    finally:
        emu.stop()
    assert box["result"].exit_code == EXIT_COMPLETE, lines[-4:]
    east, north = _final_en(emu)
    assert np.hypot(east + 200.0, north - 150.0) < 10.0  # ended at the new route's last waypoint
    assert not sock.exists()


def test_mission_uploaded_by_the_ground_station_becomes_the_route(tmp_path, terrain):  # noqa: F811
    first = write_mission(tmp_path, [(0.0, 0.0), (300.0, 0.0)], "first.waypoints")
    emu, thread, box, lines = _start(tmp_path, terrain, first, follow_gcs_missions=True)
    try:
        assert _wait(lambda: emu.mission_time_s is not None and emu.mission_time_s > 10.0)
        lat, lon = FRAME.to_geodetic([100.0, 100.0], [-100.0, -250.0])
        emu.mission.store_from_ground_station(
            [StoredItem(16, 10, (0.0, 0.0, 0.0, 0.0, float(la), float(lo), AGL_M)) for la, lo in zip(lat, lon)])
        thread.join(timeout=120.0)
    finally:
        emu.stop()
    assert box["result"].exit_code == EXIT_COMPLETE, lines[-4:]
    assert any("new route from mission uploaded to the autopilot" in line for line in lines)
    east, north = _final_en(emu)
    assert np.hypot(east - 100.0, north + 250.0) < 10.0


def test_retarget_cli_without_fly_is_an_input_error(tmp_path, capsys):
    mission = write_mission(tmp_path, [(0.0, 0.0), (10.0, 0.0)])
    assert main(["retarget", "--socket", str(tmp_path / "none.sock"), "--mission", str(mission), "--timeout", "1"]) == 2
    assert "no terrafollow fly listening" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["retarget", "--socket", str(tmp_path / "none.sock")])
