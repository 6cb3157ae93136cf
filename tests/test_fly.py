"""``fly`` against the emulator over loopback sockets: whole missions, each fault and its documented reaction.

The DEM is a generated GeoTIFF (a 6 % slope with a 12 m hill on the route) read through
``Terrain``; the vehicle is the project's ``Multicopter`` inside the emulator; the pre-flight
check is the real ``check_mission``. Both sides run ``SPEEDUP`` times faster than real time.
"""

from __future__ import annotations

import json

import socket
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from terrafollow.cli.main import main
from terrafollow.control import ControllerParams
from terrafollow.geodesy import LocalFrame
from terrafollow.link import (EXIT_AUTOPILOT_REFUSED, EXIT_COMPLETE, EXIT_LINK_LOST, EXIT_PILOT_TAKEOVER,
                              EXIT_PREFLIGHT_REFUSED, EXIT_SAFETY_STOP, FlyConfig, fly)
from terrafollow.link.emulator import Emulator, EmulatorConfig, Faults
from terrafollow.link.limits import CommandLimits
from terrafollow.link.mav import signing_key
from terrafollow.mission import load_mission
from terrafollow.sim.log import COLUMN_NAMES, FlightLog
from terrafollow.terrain import Terrain
from terrafollow.vehicle import vehicle_profile

pytestmark = pytest.mark.wallclock

SPEEDUP = 6.0
HOME = (32.90, -98.10)
FRAME = LocalFrame(*HOME)
AGL_M = 40.0
MIN_CLEARANCE_M = 10.0
SPEED_MPS = 8.0
DEM_HALF_WIDTH_M = 550.0


def ground_model(east_m, north_m):
    """Ground of the test DEM, m (orthometric): 300 m at home, 6 % up to the east, a 12 m hill at 200 m east."""
    east_m, north_m = np.asarray(east_m, float), np.asarray(north_m, float)
    return 300.0 + 0.06 * east_m + 12.0 * np.exp(-((east_m - 200.0) ** 2 + north_m**2) / (2 * 50.0**2))


@pytest.fixture(scope="module")
def terrain(tmp_path_factory):
    path = tmp_path_factory.mktemp("dem") / "slope_hill.tif"
    cell = 0.0001  # degrees, ~11 m x 9 m
    lat_n, lon_w = HOME[0] + 0.005, HOME[1] - 0.006
    rows, cols = 100, 120
    lon = lon_w + (np.arange(cols) + 0.5) * cell
    lat = lat_n - (np.arange(rows) + 0.5) * cell
    lon2, lat2 = np.meshgrid(lon, lat)
    east, north = FRAME.to_local(lat2, lon2)
    z = ground_model(east, north).astype("float32")
    with rasterio.open(path, "w", driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(lon_w, lat_n, cell, cell), nodata=-9999.0) as ds:
        ds.write(z, 1)
    with Terrain.open(path, vertical_datum="orthometric") as t:
        yield t


def write_mission(tmp_path: Path, points_en: list[tuple[float, float]], name: str = "m.waypoints",
                  frame: LocalFrame = FRAME) -> Path:
    lat, lon = frame.to_geodetic([p[0] for p in points_en], [p[1] for p in points_en])
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat[0]:.8f}\t{lon[0]:.8f}\t300\t1"]
    for i, (la, lo) in enumerate(zip(lat, lon), start=1):
        lines.append(f"{i}\t0\t10\t16\t0\t0\t0\t0\t{la:.8f}\t{lo:.8f}\t{AGL_M:g}\t1")  # frame 10: terrain alt
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def controller(**kw) -> ControllerParams:
    return ControllerParams(target_agl_m=AGL_M, max_v_hor_mps=SPEED_MPS, steering="leg", **kw)


def run_flight(tmp_path, terrain, mission_path, *, faults=Faults(), airborne_agl_m=AGL_M, start_en=(0.0, 0.0),
               emu_kwargs=None, udp=False, preflight=None, status=None, **fly_kwargs):
    """Fly ``mission_path`` against a fresh emulator; returns (FlyResult, Emulator, FlightLog or None, output lines).

    TCP as with SITL (emulator listens, fly connects), or with ``udp`` as with a telemetry radio
    behind mavlink-router (emulator sends to the port fly listens on)."""
    port = free_port(socket.SOCK_DGRAM if udp else socket.SOCK_STREAM)
    listen, connect = ((f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}") if udp
                       else (f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"))
    lat, lon = (fly_kwargs.pop("frame", FRAME)).to_geodetic(*start_en)
    emu = Emulator(EmulatorConfig(listen=listen, home_lat_deg=float(lat), home_lon_deg=float(lon),
                                  home_alt_m=terrain.height_m(float(lat), float(lon)), speedup=SPEEDUP,
                                  airborne_agl_m=airborne_agl_m, faults=faults, **(emu_kwargs or {})),
                   ground=terrain.height_m)
    lines: list[str] = []
    cfg = dict(connect=connect, controller=controller(), speedup=SPEEDUP,
               limits=CommandLimits(min_clearance_m=MIN_CLEARANCE_M), log_path=tmp_path / "fly.csv",
               tlog_path=tmp_path / "fly.tlog", heartbeat_timeout_s=10.0)
    cfg.update(fly_kwargs)
    with emu:
        result = fly(terrain, load_mission(mission_path), FlyConfig(**cfg), out=lines.append, preflight=preflight,
                     status=status)
    log = FlightLog.read_csv(cfg["log_path"]) if result.rows else None
    return result, emu, log, lines


def true_agl(emu: Emulator) -> np.ndarray:
    """True height above the DEM ground of the emulated vehicle while flying, m."""
    return np.array([s.alt_m - s.ground_m for s in emu.truth if s.armed and s.alt_m - s.ground_m > 0.5])


def assert_clearance_kept(emu: Emulator) -> None:
    agl = true_agl(emu)
    assert agl.size and agl.min() >= MIN_CLEARANCE_M, f"went down to {agl.min():.1f} m above the ground"


def events(emu: Emulator, text: str) -> list[float]:
    return [t for t, e in emu.events if text in e]


@pytest.fixture(scope="module")
def two_legs(tmp_path_factory) -> Path:
    return write_mission(tmp_path_factory.mktemp("m"), [(0.0, 0.0), (250.0, 0.0), (250.0, 80.0)])


@pytest.fixture(scope="module")
def short_leg(tmp_path_factory) -> Path:
    return write_mission(tmp_path_factory.mktemp("m"), [(0.0, 0.0), (150.0, 0.0)])


def test_clean_flight_matches_the_simulation(tmp_path, terrain, two_legs):
    from terrafollow.sim.simulator import simulate

    # the simulation's vertical clamp is the controller's 5 m/s: give fly the same hard limits
    limits = CommandLimits(min_clearance_m=MIN_CLEARANCE_M, max_climb_mps=5.0, max_descent_mps=5.0)
    result, emu, log, lines = run_flight(tmp_path, terrain, two_legs, limits=limits)
    assert result.exit_code == EXIT_COMPLETE, result.reason
    assert result.commanded_speed_mps == SPEED_MPS
    assert set(np.unique(log.waypoint_index)) >= {1.0, 2.0}
    assert_clearance_kept(emu)
    sim = simulate(terrain, load_mission(two_legs), controller()).log
    fly_err = true_agl(emu) - AGL_M
    sim_err = sim.agl_m - AGL_M
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    p95 = lambda e: float(np.percentile(np.abs(e), 95))  # noqa: E731
    # Same controller, same vehicle model; they differ by the sensor-noise realisation and the
    # telemetry sampling (10 Hz, up to one sample old). Across noise seeds the simulation's RMS
    # error spreads by ~0.1 m and its 95th percentile by ~0.3 m: margins 0.3 m and 0.6 m. The
    # maximum is a tail figure (a late tick on a loaded machine shows there): only the paper's
    # 5 m bound (99.7 % of its errors) is asserted on it.
    assert abs(rms(fly_err) - rms(sim_err)) < 0.3, (rms(fly_err), rms(sim_err))
    assert abs(p95(fly_err) - p95(sim_err)) < 0.6, (p95(fly_err), p95(sim_err))
    assert np.abs(fly_err).max() < 5.0
    assert abs(log.t_s[-1] - sim.t_s[-1]) < 2.0  # same mission time within 10 periods
    # the corner overshoot at 8 m/s is the controller's, the same in both (within 2 m)
    assert np.nanmax(np.abs(log.cross_track_m)) < np.max(np.abs(sim.cross_track_m)) + 2.0
    assert result.timing.ticks == result.rows and np.all(np.isfinite(log.t_s))


def test_preview_controller_flies_as_simulated(tmp_path, terrain, two_legs):
    """fly --controller preview against the emulator: the figures simulate predicts (issue 9: within 20 %;
    AGL errors this small are compared within the 0.3 m the noise realisation spreads them)."""
    from terrafollow.control.preview import PreviewParams
    from terrafollow.sim.simulator import simulate

    params = PreviewParams(target_agl_m=AGL_M, max_v_hor_mps=SPEED_MPS)
    limits = CommandLimits(min_clearance_m=MIN_CLEARANCE_M, max_climb_mps=5.0, max_descent_mps=5.0)
    result, emu, log, lines = run_flight(tmp_path, terrain, two_legs, limits=limits, controller=params)
    assert result.exit_code == EXIT_COMPLETE, result.reason
    assert any("preview-plan" in line for line in lines)  # its own pre-flight check
    assert_clearance_kept(emu)
    sim = simulate(terrain, load_mission(two_legs), params).log
    fly_err, sim_err = true_agl(emu) - AGL_M, sim.agl_m - AGL_M
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert abs(rms(fly_err) - rms(sim_err)) < max(0.3, 0.2 * rms(sim_err)), (rms(fly_err), rms(sim_err))
    assert np.min(true_agl(emu)) == pytest.approx(np.min(sim.agl_m), rel=0.2)
    assert log.t_s[-1] == pytest.approx(sim.t_s[-1], rel=0.2)


def test_takeoff_waits_for_prearm_then_lands_via_the_cli(tmp_path, terrain, short_leg, capsys):
    from terrafollow.cli.main import build_parser
    from terrafollow.link.fly import _Flight  # noqa: F401  (imports done before the vehicle boots)
    from terrafollow.safety.preflight import check_mission  # noqa: F401

    build_parser()
    port = free_port()
    with Emulator(EmulatorConfig(listen=f"tcpin:127.0.0.1:{port}", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                                 home_alt_m=300.0, speedup=SPEEDUP, prearm_delay_s=15.0), ground=terrain.height_m) as emu:
        code = main(["fly", "--connect", f"tcp:127.0.0.1:{port}", "--dem", str(terrain.info()[0].path),
                     "--vertical-datum", "orthometric", "--mission", str(short_leg), "--agl", "20",
                     "--speed", str(SPEED_MPS), "--takeoff", "--land", "--speedup", str(SPEEDUP),
                     "--set-params", "WPNAV_ACCEL_Z=150",
                     "--log", str(tmp_path / "f.csv")])
    out = capsys.readouterr().out
    assert code == EXIT_COMPLETE, out
    assert "Need Position Estimate" in out and "arming refused (FAILED" in out
    assert events(emu, "armed")[0] >= 15.0 and events(emu, "takeoff to 20 m")
    assert events(emu, "mode LAND")
    assert (tmp_path / "f.tlog").stat().st_size > 0
    # set before GUIDED was entered, so the flight flew with it
    assert events(emu, "param WPNAV_ACCEL_Z = 150")[0] < events(emu, "mode GUIDED")[0]
    assert emu.active_vehicle_params.wpnav_accel_z_mps2 == 1.5
    # the flight leaves its settings and its report beside the log, and replays from them
    assert json.loads((tmp_path / "f.json").read_text())["target_agl_m"] == 20.0
    assert "plotly" in (tmp_path / "f.html").read_text()[:3_000_000]
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "f.csv"), "--window", "2", "--closed-loop", "--vehicle", "arducopter-sitl",
                 "--accel-z", "1.5"]) == 0
    table = {line[:26].strip(): line[26:].split() for line in capsys.readouterr().out.splitlines()}
    recorded, simulated = (float(x) for x in table["flight time"][:2])
    assert simulated == pytest.approx(recorded, rel=0.1)     # the emulator flies the same vehicle model


def test_speed_cap_uses_the_altitude_the_autopilot_reports_once_it_has_a_position(tmp_path, monkeypatch):
    """Issue 8: at Mulhacén's 2506 m home the lean-limited top speed is ~11.3 m/s (thinner air), not
    the sea-level 10.0 m/s; the autopilot reports altitude 0 until its EKF has a position (SITL ~10 s)."""
    from conftest import shared_file

    from terrafollow.safety.preflight import check_mission
    from terrafollow.vehicle import VehicleParams
    from terrafollow.vehicle.aero import max_level_speed_mps

    home = (37.028, -3.322)  # the SITL recording mulhacen_paper_L4's home, 2506 m AMSL
    frame = LocalFrame(*home)
    mission = write_mission(tmp_path, [(0.0, 0.0), (0.0, 120.0)], frame=frame)
    seen: list[float] = []

    def preflight(terrain, mission, limits, vehicle):
        seen.append(limits.speed_mps)
        return check_mission(terrain, mission, limits, vehicle)

    # the controller is built (numba kernels compiled or loaded) and stepped once before the vehicle is armed
    from terrafollow.control.terrain_following import TerrainFollowingController
    from terrafollow.link.emulator.guided import GuidedCommands

    calls: list[str] = []
    step, arm = TerrainFollowingController.step, GuidedCommands._arm_disarm
    monkeypatch.setattr(TerrainFollowingController, "step", lambda self, obs: calls.append("step") or step(self, obs))
    monkeypatch.setattr(GuidedCommands, "_arm_disarm", lambda self, c, p: calls.append("arm") or arm(self, c, p))
    fast = ControllerParams(target_agl_m=AGL_M, max_v_hor_mps=15.0, steering="leg")
    with Terrain.open([shared_file("dem", "N37W004.hgt")]) as terrain:
        result, emu, _, lines = run_flight(
            tmp_path, terrain, mission, airborne_agl_m=None, frame=frame, controller=fast, takeoff=True,
            limits=CommandLimits(min_clearance_m=MIN_CLEARANCE_M, max_horizontal_mps=15.0),
            emu_kwargs={"position_delay_s": 15.0, "prearm_delay_s": 17.0}, max_time_s=5.0, preflight=preflight)
        ground_m = terrain.height_m(*home)
    assert result.exit_code == EXIT_SAFETY_STOP and "time limit" in result.reason, result.reason
    sea_level = 0.9 * float(max_level_speed_mps(VehicleParams(), 0.0))
    expected = 0.9 * float(max_level_speed_mps(VehicleParams(), ground_m))
    assert ground_m == pytest.approx(2506.0, abs=2.0) and expected > sea_level + 1.0
    assert result.commanded_speed_mps == pytest.approx(expected, rel=0.01)
    assert seen == [pytest.approx(result.commanded_speed_mps)]  # the pre-flight check judged the same speed
    assert emu.setpoints_received > 0
    assert any("waiting for the autopilot's position estimate" in line for line in lines)
    assert "arm" in calls and calls.index("step") < calls.index("arm")


def test_pilot_takeover_stops_commands_within_one_period(tmp_path, terrain, two_legs):
    from terrafollow.vehicle import VehicleParams
    from terrafollow.vehicle.aero import max_level_speed_mps

    fast = ControllerParams(target_agl_m=AGL_M, max_v_hor_mps=15.0, steering="leg")  # more than it can fly
    result, emu, log, lines = run_flight(tmp_path, terrain, two_legs, faults=Faults(pilot_mode_at_s=4.0),
                                         controller=fast, limits=CommandLimits(max_horizontal_mps=15.0))
    assert result.exit_code == EXIT_PILOT_TAKEOVER and "LOITER" in result.reason
    reach = float(max_level_speed_mps(VehicleParams(), 340.0))
    assert result.commanded_speed_mps == pytest.approx(0.9 * reach, rel=0.02)
    assert np.nanmax(np.hypot(log.v_cmd_east_mps, log.v_cmd_north_mps)) <= result.commanded_speed_mps + 1e-6
    assert any("vehicle reaches" in line for line in lines)
    assert emu.setpoints_ignored <= 1          # at most the one in flight when the mode changed
    assert emu.mode == "LOITER"               # never switched back
    assert_clearance_kept(emu)


def test_link_loss_holds_then_hands_over_to_the_autopilot(tmp_path, terrain, two_legs):
    result, emu, log, _ = run_flight(tmp_path, terrain, two_legs, faults=Faults(link_drop_at_s=4.0))
    assert result.exit_code == EXIT_LINK_LOST
    assert 4.0 + 5.0 <= log.t_s[-1] + 0.5 < 4.0 + 5.0 + 1.0   # gave up 5 s after the last telemetry
    assert_clearance_kept(emu)


def test_short_link_drop_and_frozen_telemetry_hold_then_resume(tmp_path, terrain, short_leg):
    result, emu, log, _ = run_flight(tmp_path, terrain, short_leg,
                                     faults=Faults(link_drop_at_s=4.0, link_drop_for_s=2.0,
                                                   freeze_at_s=10.0, freeze_for_s=2.5))
    assert result.exit_code == EXIT_COMPLETE, result.reason
    states = np.loadtxt(tmp_path / "fly.csv", delimiter=",", skiprows=1, usecols=len(COLUMN_NAMES), dtype=str)  # the first link column: state
    t = log.t_s
    held = states == "hold"
    assert held.any() and np.all(log.v_cmd_east_mps[held] == 0.0) and np.all(log.v_cmd_up_mps[held] == 0.0)
    assert np.any(held & (t > 5.0) & (t < 6.5)) and np.any(held & (t > 11.0) & (t < 13.0))
    assert_clearance_kept(emu)


def test_frozen_telemetry_counts_as_lost(tmp_path, terrain, two_legs):
    result, emu, _, _ = run_flight(tmp_path, terrain, two_legs, faults=Faults(freeze_at_s=4.0))
    assert result.exit_code == EXIT_LINK_LOST
    assert_clearance_kept(emu)


def test_gnss_jump_is_a_safety_stop_without_descent(tmp_path, terrain, two_legs):
    result, emu, log, _ = run_flight(tmp_path, terrain, two_legs, faults=Faults(gnss_jump_at_s=4.0, gnss_jump_m=40.0))
    assert result.exit_code == EXIT_SAFETY_STOP and "GNSS position jump" in result.reason
    states = np.loadtxt(tmp_path / "fly.csv", delimiter=",", skiprows=1, usecols=len(COLUMN_NAMES), dtype=str)  # the first link column: state
    stop = states == "stop"
    assert stop.any() and np.all(log.v_cmd_east_mps[stop] == 0) and np.all(log.v_cmd_up_mps[stop] >= 0)
    assert_clearance_kept(emu)


def test_low_battery_stops_and_lands(tmp_path, terrain, two_legs):
    result, emu, _, lines = run_flight(tmp_path, terrain, two_legs, faults=Faults(low_battery_at_s=4.0))
    assert result.exit_code == EXIT_SAFETY_STOP and "low battery" in result.reason
    assert any("Battery 1 is low" in line for line in lines)
    assert events(emu, "mode LAND")


def test_leaving_the_dem_stops_and_climbs_never_descends(tmp_path, terrain):
    mission = write_mission(tmp_path, [(380.0, 0.0), (700.0, 0.0)], "off_edge.waypoints")
    refused, emu, _, _ = run_flight(tmp_path, terrain, mission, start_en=(380.0, 0.0))
    assert refused.exit_code == EXIT_PREFLIGHT_REFUSED and "pre-flight" in refused.reason
    assert emu.setpoints_received == 0
    result, emu, log, _ = run_flight(tmp_path, terrain, mission, start_en=(380.0, 0.0), force=True)
    assert result.exit_code == EXIT_SAFETY_STOP and "DEM does not cover" in result.reason
    assert log.east_m.max() < DEM_HALF_WIDTH_M         # stopped before flying off the DEM
    assert_clearance_kept(emu)


def test_a_vehicle_that_stops_obeying_is_a_safety_stop_within_the_progress_bound(tmp_path, terrain, two_legs):
    from terrafollow.link.watchdog import progress_bound_s

    result, emu, log, _ = run_flight(tmp_path, terrain, two_legs, faults=Faults(stuck_at_s=6.0), max_time_s=30.0)
    assert result.exit_code == EXIT_SAFETY_STOP and "no progress along the route" in result.reason, result.reason
    bound = progress_bound_s(SPEED_MPS, emu.active_vehicle_params.wpnav_accel_mps2, 1.0)
    assert 7.0 < bound < 10.0   # 3 x 10 m / 8 m/s + 8 / 2.5 s + 1 s hold
    import csv

    with open(tmp_path / "fly.csv", newline="") as fh:  # the hold's rows follow the stop (state "stop")
        t_stop = next(float(r["t_s"]) for r in csv.DictReader(fh) if r["state"] == "stop")
    assert 6.0 + bound - 1.0 < t_stop < 6.0 + bound + 2.5, t_stop
    assert_clearance_kept(emu)


@pytest.mark.parametrize("text", [True, False], ids=["statustext", "landed-state"])
def test_ground_contact_while_following_stops_and_lands(tmp_path, terrain, two_legs, text):
    result, emu, _, lines = run_flight(tmp_path, terrain, two_legs, faults=Faults(ground_at_s=5.0, ground_text=text),
                                       max_time_s=30.0)
    assert result.exit_code == EXIT_SAFETY_STOP, result.reason
    if text:
        assert "ground contact" in result.reason and "SIM Hit ground" in result.reason
    else:
        assert "on the ground (EXTENDED_SYS_STATE" in result.reason
    assert "landing" in result.reason and events(emu, "mode LAND")
    hit = events(emu, "hit the ground")[0]
    # noticed within a second: STATUSTEXT at once, EXTENDED_SYS_STATE at 2 Hz, plus the 3 s stop hold
    assert events(emu, "mode LAND")[0] - hit < 3.0 + 1.5


def test_refuses_a_vehicle_flying_in_another_mode(tmp_path, terrain, short_leg):
    result, emu, _, _ = run_flight(tmp_path, terrain, short_leg, emu_kwargs={"airborne_mode": "LOITER"})
    assert result.exit_code == EXIT_PREFLIGHT_REFUSED and "LOITER, not GUIDED" in result.reason
    assert emu.setpoints_received == 0 and emu.mode == "LOITER"


def test_signing_key_mismatch_is_refused_and_matching_key_flies_over_a_lossy_udp_link(tmp_path, terrain, short_leg):
    key = signing_key("terrafollow test key")
    wrong, _, _, _ = run_flight(tmp_path, terrain, short_leg, emu_kwargs={"signing_key": key},
                                signing_key=signing_key("another key"), heartbeat_timeout_s=3.0)
    assert wrong.exit_code == EXIT_AUTOPILOT_REFUSED and "signing" in wrong.reason
    ok, emu, _, _ = run_flight(tmp_path, terrain, short_leg, emu_kwargs={"signing_key": key}, signing_key=key,
                               faults=Faults(loss_fraction=0.15, delay_s=0.1, seed=3), udp=True)
    assert ok.exit_code == EXIT_COMPLETE, ok.reason
    assert_clearance_kept(emu)


def test_tlog_records_both_directions(tmp_path, terrain, two_legs):
    from terrafollow.link.mav import mavutil

    run_flight(tmp_path, terrain, two_legs, faults=Faults(pilot_mode_at_s=4.0))
    counts: dict[str, int] = {}
    tlog = mavutil.mavlink_connection(str(tmp_path / "fly.tlog"))
    while (m := tlog.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["SET_POSITION_TARGET_GLOBAL_INT"] >= 8 and counts["GLOBAL_POSITION_INT"] >= 8
    assert counts["PARAM_VALUE"] >= 5 and counts["COMMAND_ACK"] >= 2


def test_takeoff_measures_the_altitude_lag_and_the_preview_uses_it(tmp_path, terrain, short_leg):
    """The emulated vehicle (``arducopter``: its altitude trails climbs by the profile's lag, 0 as measured on
    SITL, with 0.04 m of noise; true climb rate): the take-off climb measures the lag (link.sensing), the preview
    flies with it; a given one wins."""
    from terrafollow.control.preview import PreviewParams

    params = PreviewParams(target_agl_m=AGL_M, max_v_hor_mps=SPEED_MPS)
    result, emu, log, lines = run_flight(tmp_path, terrain, short_leg, controller=params, airborne_agl_m=None,
                                         takeoff=True)
    assert result.exit_code == EXIT_COMPLETE, result.reason
    measured = [line for line in lines if line.startswith("altitude lag behind the climb measured")]
    assert measured and "the preview uses" in measured[0], lines
    profile = vehicle_profile(None)
    assert result.sensing_lag_s_measured == pytest.approx(profile.sensing_delay_s + profile.sensing_lag_s, abs=0.05)
    given = PreviewParams(target_agl_m=AGL_M, max_v_hor_mps=SPEED_MPS, sensing_lag_s=0.0)
    result, emu, log, lines = run_flight(tmp_path, terrain, short_leg, controller=given, airborne_agl_m=None,
                                         takeoff=True)
    assert any("the given sensing_lag_s 0.0 s wins" in line for line in lines), lines
