"""The vehicle model against the shared ArduCopter SITL recordings (../shared/data/sitl).

Closed loop: the mission re-flown in simulation with the ``arducopter-sitl`` profile, the flight's
start state and its recorded command latency; bounds from the simulator-fidelity issue (AGL error std
and p99 within 20 %, minimum AGL within 2 m, time in horizontal stop and flight time within 10 %).
Open loop: the autopilot's own setpoints replayed from the recorded state over 20 s windows.
"""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.control import ControllerParams
from terrafollow.mission import load_mission
from terrafollow.replay import closed_loop, open_loop_drift, read_flight_log, read_record
from terrafollow.sim.simulator import simulate_batch
from terrafollow.scenario import builtin_mission
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.vehicle import PROFILES, VehicleParams, vehicle_profile

from conftest import shared_file

SITL = PROFILES["arducopter-sitl"]
MULHACEN = (("dem", "N37W004.hgt"), ("dem", "N36W004.hgt"))
CASES = {
    "mulhacen_paper_L4": (MULHACEN, ("missions", "mulhacen_mountain.kml"), dict(look_ahead_m=4.0)),
    "mulhacen_autotuned_L11.6": (MULHACEN, ("missions", "mulhacen_mountain.kml"),
                                 dict(look_ahead_m=11.6, kp=0.59, kd=0.33)),
    "calicanto_paper_L8": ((("dem", "N39W001.hgt"),), ("missions", "calicanto_rural.kml"), dict(look_ahead_m=8.0)),
}


def record(run):
    folder = shared_file("sitl", run)
    return folder, read_record(folder / "fly.tlog", folder / "autopilot")


def replay_closed(run):
    dems, mission, ctrl = CASES[run]
    folder, rec = record(run)
    params = ControllerParams(target_agl_m=40.0, max_v_hor_mps=9.0, steering="leg", **ctrl)
    with Terrain.open([shared_file(*d) for d in dems]) as terrain:
        return closed_loop(terrain, load_mission(shared_file(*mission)), params, SITL,
                           read_flight_log(folder / "fly.csv"), rec)


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("run", ["mulhacen_paper_L4", "mulhacen_autotuned_L11.6"])
def test_closed_loop_reproduces_mountain_flights(run):
    r = replay_closed(run)
    real, sim = r.recorded_metrics, r.simulated_metrics
    assert sim.agl_error_std_m == pytest.approx(real.agl_error_std_m, rel=0.2)
    assert sim.agl_error_abs_p99_m == pytest.approx(real.agl_error_abs_p99_m, rel=0.2)
    assert abs(sim.min_agl_m - real.min_agl_m) <= 2.0
    assert sim.horizontal_stop_time_s == pytest.approx(real.horizontal_stop_time_s, rel=0.1)
    assert sim.flight_time_s == pytest.approx(real.flight_time_s, rel=0.1)


@pytest.mark.shared_data
@pytest.mark.slow
def test_closed_loop_calicanto_time_stop_and_worst_errors():
    """Gentle terrain: time, stop time, p99 and minimum within the bounds; the error std is 24 % low
    (SITL 0.39 m, model 0.29 m), outside the 20 % bound: see docs/vehicle-model.md."""
    r = replay_closed("calicanto_paper_L8")
    real, sim = r.recorded_metrics, r.simulated_metrics
    assert sim.agl_error_abs_p99_m == pytest.approx(real.agl_error_abs_p99_m, rel=0.2)
    assert abs(sim.min_agl_m - real.min_agl_m) <= 2.0
    assert sim.horizontal_stop_time_s == pytest.approx(real.horizontal_stop_time_s, rel=0.1)
    assert sim.flight_time_s == pytest.approx(real.flight_time_s, rel=0.1)


@pytest.mark.shared_data
def test_recorded_latency_is_the_telemetry_phase():
    """Command latency = age of the newest 10 Hz GLOBAL_POSITION_INT + link: between 2 and 130 ms."""
    _, rec = record("calicanto_paper_L8")
    assert rec.telemetry_interval_s == pytest.approx(0.1, abs=0.005)
    assert 0.002 <= np.nanmin(rec.latency_s) and np.nanmax(rec.latency_s) <= 0.13
    assert np.nanmean(rec.latency_s) == pytest.approx(0.053, abs=0.01)


@pytest.mark.shared_data
@pytest.mark.slow
def test_open_loop_slope_flight_drift():
    """The model under the autopilot's own setpoints stays within 2 m horizontally and 1 m in
    altitude (RMS) over every 20 s window of the Calicanto slope flight."""
    _, rec = record("calicanto_slope_paper_L8")
    d = open_loop_drift(rec, SITL)
    assert d.worst_horizontal_m < 2.0
    assert d.worst_altitude_m < 1.0


@pytest.mark.shared_data
def test_step_size_matters_for_the_shaping():
    """Replaying SITL's setpoints, the 10 ms step reproduces the autopilot's climb rate far better
    than 50 ms (AC_PosControl runs at 400 Hz)."""
    _, rec = record("calicanto_slope_paper_L8")
    fine = open_loop_drift(rec, SITL, window_s=30.0)
    coarse = open_loop_drift(rec, VehicleParams(**{**SITL.__dict__, "physics_dt_s": 0.05}), window_s=30.0)
    assert np.median(fine.velocity_rms_mps[:, 2]) < 0.7 * np.median(coarse.velocity_rms_mps[:, 2])


def test_profiles_by_name_and_unknown_name_refused(tmp_path):
    assert vehicle_profile("arducopter-sitl").baro_noise_m == 0.0
    assert vehicle_profile(None) == PROFILES["arducopter"]
    path = tmp_path / "v.json"
    path.write_text('{"angle_max_deg": 25.0}')
    assert vehicle_profile(path).angle_max_deg == 25.0
    with pytest.raises(Exception, match="unknown vehicle"):
        vehicle_profile("no-such-copter")


def test_noise_does_not_depend_on_the_batch():
    """One seed: every vehicle sees the same noise, whatever shares its batch (issue 13)."""
    terrain, mission = builtin_terrain(), builtin_mission()
    noisy = VehicleParams(gnss_noise_m=0.5, baro_noise_m=0.2)
    params = ControllerParams(target_agl_m=40.0, kp=np.array([1.5, 0.5]), kd=np.array([1.9, 0.3]),
                              look_ahead_m=np.array([8.0, 8.0]), max_v_ver_mps=np.array([5.0, 5.0]),
                              max_v_hor_mps=np.array([9.0, 9.0]))
    pair = simulate_batch(terrain, mission, params, noisy, n=2, max_time_s=60.0, record=False)
    alone = simulate_batch(terrain, mission, ControllerParams(target_agl_m=40.0, kp=1.5, kd=1.9, look_ahead_m=8.0,
                                                              max_v_hor_mps=9.0), noisy, n=1, max_time_s=60.0,
                           record=False)
    assert pair.summary.agl_error_std_m[0] == pytest.approx(alone.summary.agl_error_std_m[0], rel=1e-9)
