"""The vehicle model against the shared ArduCopter SITL recordings (../shared/data/sitl).

Closed loop: the mission re-flown in simulation with the ``arducopter-sitl`` profile, the flight's
start state and its recorded command latency; bounds from the simulator-fidelity issue (AGL error std
and p99 within 20 %, minimum AGL within 2 m, time in horizontal stop and flight time within 10 %).
Open loop: the autopilot's own setpoints replayed from the recorded state over 20 s windows.
"""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.analysis.metrics import along_track_m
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
    "calicanto_slope_paper_L8": ((("dem", "N39W001.hgt"),), ("sitl", "calicanto_slope_paper_L8", "calicanto_slope.kml"),
                                 dict(look_ahead_m=8.0)),
}


def record(run):
    folder = shared_file("sitl", run)
    return folder, read_record(folder / "fly.tlog", folder / "autopilot")


def replay_closed(run, vehicle=SITL, recorded_latency=True):
    """The recording re-flown; ``recorded_latency`` False: at the vehicle's constant command latency."""
    dems, mission, ctrl = CASES[run]
    folder, rec = record(run)
    params = ControllerParams(target_agl_m=40.0, max_v_hor_mps=9.0, steering="leg", **ctrl)
    with Terrain.open([shared_file(*d) for d in dems]) as terrain:
        return closed_loop(terrain, load_mission(shared_file(*mission)), params, vehicle,
                           read_flight_log(folder / "fly.csv"), rec if recorded_latency else None)


def assert_within_fidelity_bounds(r):
    real, sim = r.recorded_metrics, r.simulated_metrics
    assert sim.agl_error_std_m == pytest.approx(real.agl_error_std_m, rel=0.2)
    assert sim.agl_error_abs_p99_m == pytest.approx(real.agl_error_abs_p99_m, rel=0.2)
    assert abs(sim.min_agl_m - real.min_agl_m) <= 2.0
    assert sim.horizontal_stop_time_s == pytest.approx(real.horizontal_stop_time_s, rel=0.1)
    assert sim.flight_time_s == pytest.approx(real.flight_time_s, rel=0.1)


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("run", ["mulhacen_paper_L4", "mulhacen_autotuned_L11.6", "calicanto_paper_L8"])
def test_closed_loop_reproduces_the_recorded_flights(run):
    assert_within_fidelity_bounds(replay_closed(run))




@pytest.mark.shared_data
@pytest.mark.slow
def test_closed_loop_slope_flight_at_its_recorded_latencies():
    """The 111 s slope flight sits on the edge of a stop-go limit cycle of the paper's controller: over
    its recorded 17-30 ms of command latency the model's time in horizontal stop jumps between 4 and
    9 s (3.8 s recorded). Flight time and minimum AGL hold the fidelity bounds at every latency of the
    recorded range; the AGL error std and p99 do not: the model's are 8-42 % and 12-57 % high (bound
    20 %; docs/vehicle-model.md), asserted at that level so that it cannot silently get worse."""
    from dataclasses import replace

    run = "calicanto_slope_paper_L8"
    _, rec = record(run)
    runs = [replay_closed(run, replace(SITL, command_latency_s=float(lat)), recorded_latency=False)
            for lat in np.nanpercentile(rec.latency_s, [10, 50, 90])]
    real = runs[0].recorded_metrics
    for r in runs:
        assert r.simulated_metrics.flight_time_s == pytest.approx(real.flight_time_s, rel=0.1)
        assert abs(r.simulated_metrics.min_agl_m - real.min_agl_m) <= 2.0
    for attr in ("agl_error_std_m", "agl_error_abs_p99_m"):
        spread = [getattr(r.simulated_metrics, attr) / getattr(real, attr) for r in runs]
        assert 0.8 <= min(spread) and max(spread) <= 1.7, (attr, spread)


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("restart_m", [280.0, 300.0, 320.0])
def test_closed_loop_slope_flight_restarted_past_its_first_stop(restart_m):
    """The slope flight's excess stop time is its first stop (at 253 m, where the slope begins): 0.6 s
    in SITL and 0.6 or 1.2 s in the model depending on the phase of the vertical loop's ~1.8 s
    oscillation when the slope starts. Restarted from the recorded state once that stop is over, the
    model climbs the 340-440 m stretch without a single stop, as SITL did, and the rest of the fidelity
    bounds hold (the stop at the summit, 3.2 s recorded, comes out 0.2-0.8 s longer)."""
    dems, mission, ctrl = CASES["calicanto_slope_paper_L8"]
    folder, rec = record("calicanto_slope_paper_L8")
    flown = read_flight_log(folder / "fly.csv")
    params = ControllerParams(target_agl_m=40.0, max_v_hor_mps=9.0, steering="leg", **ctrl)
    with Terrain.open([shared_file(*d) for d in dems]) as terrain:
        r = closed_loop(terrain, load_mission(shared_file(*mission)), params, SITL, flown, rec, restart_m=restart_m)
    real, sim = r.recorded_metrics, r.simulated_metrics
    for log in (flown, r.simulated):  # recorded: no stop there either
        track = along_track_m(log.east_m, log.north_m)
        assert not log.horizontal_stop[(track > 300.0) & (track < 500.0)].any()
    assert sim.agl_error_std_m == pytest.approx(real.agl_error_std_m, rel=0.2)
    assert sim.agl_error_abs_p99_m == pytest.approx(real.agl_error_abs_p99_m, rel=0.2)
    assert abs(sim.min_agl_m - real.min_agl_m) <= 2.0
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
@pytest.mark.parametrize("run", ["calicanto_slope_paper_L8", "calicanto_paper_L8", "mulhacen_paper_L4",
                                 "mulhacen_autotuned_L11.6"])
def test_open_loop_drift(run):
    """The model under the autopilot's own setpoints, restarted from the recorded (desired and
    estimated) state at each 20 s window: position within 2 m and altitude within 1 m RMS in every
    window (the fidelity issue's bounds), a few decimetres typically."""
    _, rec = record(run)
    assert rec.up_datum == "AMSL"  # the model flies in the recorded flight's air
    d = open_loop_drift(rec, SITL)
    assert d.worst_altitude_m < 1.0
    assert d.worst_horizontal_m < 2.0
    assert np.median(d.horizontal_rms_m) < 0.3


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


@pytest.mark.shared_data
@pytest.mark.slow
def test_identified_from_one_recording_predicts_another():
    """`tune identify --flight` on the 0.94 km slope flight, started far from the truth, recovers
    ArduCopter's defaults (WPNAV_ACCEL_Z 1, PSC_JERK_Z 5, WPNAV_ACCEL 2.5 m/s^2, PSC_JERK_XY 5,
    ATC_INPUT_TC 0.15 s, hover throttle 0.39) and the profile it gives predicts the 6.2 km Mulhacén
    flight (auto-tuned gains) within the fidelity bounds."""
    from dataclasses import replace

    from terrafollow.tuning.identify_flight import identify_flight

    _, rec = record("calicanto_slope_paper_L8")
    start = replace(SITL, wpnav_accel_z_mps2=2.0, psc_jerk_z_mps3=10.0, mot_thst_hover=0.6,
                    wpnav_accel_mps2=4.0, psc_jerk_xy_mps3=10.0, atc_input_tc_s=0.3)
    fit = identify_flight(rec, start, windows=8)
    assert fit.fitted["wpnav_accel_z_mps2"] == pytest.approx(1.0, rel=0.2)
    assert fit.fitted["psc_jerk_z_mps3"] == pytest.approx(5.0, rel=0.2)
    assert fit.fitted["mot_thst_hover"] == pytest.approx(0.39, abs=0.05)
    assert fit.fitted["wpnav_accel_mps2"] == pytest.approx(2.5, rel=0.15)
    assert fit.fitted["psc_jerk_xy_mps3"] == pytest.approx(5.0, rel=0.2)
    assert fit.fitted["atc_input_tc_s"] == pytest.approx(0.15, abs=0.05)
    assert fit.measured["baro_noise_m"] < 0.05 and fit.measured["gnss_noise_m"] < 0.05  # SITL: noise-free
    assert np.all(fit.rms_after_mps[1:] < 0.5 * fit.rms_before_mps[1:])  # north and up, where it flew
    r = replay_closed("mulhacen_autotuned_L11.6", fit.vehicle)
    assert_within_fidelity_bounds(r)


@pytest.mark.shared_data
@pytest.mark.slow
def test_replay_cli_open_and_closed_loop(tmp_path, capsys):
    from terrafollow.cli.main import main

    folder = shared_file("sitl", "calicanto_slope_paper_L8")
    code = main(["replay", str(folder / "fly.csv"), "--closed-loop", "--dem", str(shared_file("dem", "N39W001.hgt")),
                 "--mission", str(folder / "calicanto_slope.kml"), "--agl", "40", "--look-ahead", "8",
                 "--steering", "leg", "--speed", "9", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    assert "open loop, worst 20 s window" in out and "time in horizontal stop" in out
    assert (tmp_path / "replay_drift.png").stat().st_size > 10_000
    assert (tmp_path / "replay_simulated.csv").exists()
    flags = ["--dem", str(shared_file("dem", "N39W001.hgt")), "--mission", str(folder / "calicanto_slope.kml"),
             "--agl", "40", "--look-ahead", "8", "--steering", "leg", "--speed", "9"]
    assert main(["replay", str(folder / "fly.csv"), "--restart-at", "300"]) == 2
    assert "--restart-at needs --closed-loop" in capsys.readouterr().err
    assert main(["replay", str(folder / "fly.csv"), "--closed-loop", "--restart-at", "3000", *flags]) == 2
    assert "restart at 3000 m: the recorded mission leg is 941 m long" in capsys.readouterr().err


def test_replay_refuses_bad_logs_naming_them(tmp_path, capsys):
    from terrafollow.cli.main import main

    assert main(["replay", str(tmp_path / "missing.tlog")]) == 2
    assert "missing.tlog" in capsys.readouterr().err
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"\x00\x01not a tlog" * 50)
    assert main(["replay", str(junk)]) == 2
    assert "junk.tlog" in capsys.readouterr().err


@pytest.mark.shared_data
def test_recorded_climb_rate_lag_is_bounded_by_the_model():
    """The real climb rate trails the position controller's target by ~0.12 s (PSCD TVD -> VD); the
    model's acceleration-loop lag, which `check` uses, bounds it from above by at most 0.1 s."""
    from terrafollow.replay import read_dataflash

    d = read_dataflash(shared_file("sitl", "mulhacen_paper_L4", "autopilot"))["PSCD"]
    t, target, actual = d["TimeUS"] * 1e-6, -d["TVD"], -d["VD"]
    lags = np.arange(0.0, 0.4, 0.01)
    rms = [np.sqrt(np.mean((actual - np.interp(t - lag, t, target)) ** 2)) for lag in lags]
    recorded = float(lags[int(np.argmin(rms))])
    assert 0.08 <= recorded <= 0.16
    assert recorded <= PROFILES["arducopter"].vertical_response_lag_s <= recorded + 0.1


def _table(run, kind):
    import gzip

    path = shared_file("sitl", run, "autopilot", f"{kind}.csv.gz")
    with gzip.open(path, "rt") as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return {name: data[:, i] for i, name in enumerate(header)}


@pytest.mark.shared_data
def test_recorded_drag_is_the_model_drag_law():
    """Drag from the autopilot's own log over Mulhacén (2.5-3.4 km): what the lean and the climb give
    horizontally, (g + a_z) tan(lean), less the acceleration, binned by speed, against the model's drag
    law at the same speed, attitude and density (SITL's frame model: quadratic in the body frame plus
    the rotors' momentum drag). Within 10 % from 2 to 9 m/s (the model 3-8 % under); the old quadratic law was 25-60 % low
    below 7 m/s."""
    from terrafollow.vehicle import air_density_kgpm3, drag_force_n

    run = "mulhacen_paper_L4"
    n, e, d, att, pos = (_table(run, k) for k in ("PSCN", "PSCE", "PSCD", "ATT", "POS"))
    t = n["TimeUS"] * 1e-6
    vn, ve, vu = n["VN"], e["VE"], -d["VD"]
    smooth = np.ones(9) / 9
    an, ae, au = (np.convolve(np.gradient(x, t), smooth, "same") for x in (vn, ve, vu))
    ta = att["TimeUS"] * 1e-6
    roll, pitch, yaw = (np.radians(np.interp(t, ta, att[k])) for k in ("Roll", "Pitch", "Yaw"))
    # the body z axis (thrust) in north/east/down, and the specific thrust that holds the climb
    zn = np.cos(yaw) * np.sin(pitch) * np.cos(roll) + np.sin(yaw) * np.sin(roll)
    ze = np.sin(yaw) * np.sin(pitch) * np.cos(roll) - np.cos(yaw) * np.sin(roll)
    zd = np.cos(pitch) * np.cos(roll)
    f = (9.80665 + au) / zd
    speed = np.hypot(vn, ve)
    drag_h = -((an + f * zn) * vn + (ae + f * ze) * ve) / np.maximum(speed, 0.1)
    alt = np.interp(t, pos["TimeUS"] * 1e-6, pos["Alt"])
    rho = air_density_kgpm3(alt, SITL.air_temperature_c)
    # the model's attitude input: horizontal command g tan(lean) (AC_PosControl's lean law), vertical thrust less g
    thrust = np.column_stack([-9.80665 * ze / zd, -9.80665 * zn / zd, f * zd - 9.80665])
    model = drag_force_n(SITL, np.column_stack([ve, vn, vu]), rho, thrust)
    model_h = -(model[:, 0] * ve + model[:, 1] * vn) / np.maximum(speed, 0.1) / SITL.mass_kg
    steady = np.abs(au) < 20
    for lo in range(2, 9):
        sel = steady & (speed >= lo) & (speed < lo + 1)
        assert sel.sum() > 50
        assert np.median(drag_h[sel]) == pytest.approx(np.median(model_h[sel]), rel=0.1), lo


@pytest.mark.shared_data
@pytest.mark.parametrize("run, bound_rms_m", [("calicanto_paper_L8", 0.0165), ("mulhacen_paper_L4", 0.0077)])
def test_the_autopilots_altitude_estimate_wanders_centimetres_about_the_truth(run, bound_rms_m):
    """The EKF altitude ArduCopter holds (POS.Alt) against SIM's true altitude, on the autopilot's clock: it runs
    30-45 ms ahead of SIM's logged state and, that offset fitted out, still differs by centimetres, which no
    controller on board can see. That
    is a floor under any terrain follower's true AGL error, above 1.5x the optimal-control bound on the route
    (docs/controller.md, "The bound": 0.0165 m on Calicanto, 0.0077 m on Mulhacén at the preview's time)."""
    sim, pos = _table(run, "SIM"), _table(run, "POS")
    ts, tp = sim["TimeUS"] * 1e-6, pos["TimeUS"] * 1e-6
    keep = (tp > ts[0] + 5.0) & (tp < ts[-1] - 5.0)
    t = tp[keep]
    error = pos["Alt"][keep] - np.interp(t, ts, sim["Alt"])
    climb = np.interp(t, ts, np.gradient(sim["Alt"], ts))
    design = np.column_stack([np.ones_like(t), climb])
    coef, *_ = np.linalg.lstsq(design, error, rcond=None)
    residual = error - design @ coef
    assert 0.025 <= coef[1] <= 0.045                      # s: the estimate ahead of SIM's logged state
    assert np.std(residual) >= 1.5 * bound_rms_m, np.std(residual)
    assert 0.02 <= np.std(residual) <= 0.06, np.std(residual)


def test_replay_refuses_a_recorded_wind_or_vehicle_it_cannot_read_naming_the_file(tmp_path):
    from terrafollow.cli.replay import _recorded_vehicle_and_wind
    from terrafollow.errors import ConfigurationError
    from dataclasses import asdict

    from terrafollow.vehicle.wind import GustFront, Wind

    path = tmp_path / "fly.json"
    assert _recorded_vehicle_and_wind({"wind": {"speed_mps": 5.0, "from_deg": 90.0}}, path) == (None, Wind(5.0, 90.0))
    fronted = Wind(5.0, 90.0, 1.0, front=GustFront(60.0, 9.0, 180.0))
    assert _recorded_vehicle_and_wind({"wind": asdict(fronted)}, path) == (None, fronted)
    for settings in ({"wind": {"speed_mps": 5.0, "from_deg": 400.0}}, {"wind": {"gust": 1.0}},
                     {"wind": {"speed_mps": 5.0, "from_deg": 90.0, "front": {"at_s": -1.0, "speed_mps": 9.0,
                                                                             "from_deg": 0.0}}},
                     {"vehicle": {"propeller_colour": "red"}}):
        with pytest.raises(ConfigurationError, match="fly.json: its recorded vehicle or wind"):
            _recorded_vehicle_and_wind(settings, path)


@pytest.mark.shared_data
def test_a_dataflash_log_cut_mid_cycle_replays_on_the_samples_all_axes_have(tmp_path):
    """An autopilot stopped while writing leaves one position-controller axis a row short (a SITL log
    ended PSCN 7369 rows, PSCE 7368): the record is the samples every axis has."""
    import gzip
    import shutil

    folder = shared_file("sitl", "calicanto_slope_paper_L8", "autopilot")
    cut = tmp_path / "autopilot"
    shutil.copytree(folder, cut)
    with gzip.open(folder / "PSCE.csv.gz", "rt") as fh:
        lines = fh.readlines()
    with gzip.open(cut / "PSCE.csv.gz", "wt") as fh:
        fh.writelines(lines[:-1])
    whole, short = read_record(dataflash=folder), read_record(dataflash=cut)
    assert short.position_m.shape[0] == whole.position_m.shape[0] - 1
    np.testing.assert_array_equal(short.position_m, whole.position_m[:-1])


def test_the_logs_setpoints_are_matched_by_their_velocities_not_their_timing():
    """A 5 Hz stream is as steady against its telemetry at any offset; the DataFlash log's setpoint i is the
    tlog's k + i where their velocities agree (a SITL flight's logs were off by 2 setpoints: latencies of -0.35 s)."""
    from terrafollow.replay.records import _align

    rng = np.random.default_rng(3)
    sent = np.cumsum(rng.normal(0.0, 0.05, (600, 3)), axis=0)
    assert _align(sent[7:500], sent) == 7
    assert _align(sent[7:500] + 0.5, sent) is None   # no offset holds the same commands: unknown, not a guess
