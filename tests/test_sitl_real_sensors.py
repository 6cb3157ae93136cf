"""The default profile's sensor figures (``arducopter``) against ArduCopter SITL flown with real parts' sensors.

The profile's altitude error and lag were measured on SITL with an MS5611's barometer noise (SIM_BARO_RND 0.4:
uniform, 0.23 m 1-sigma at 100 Hz), a u-blox M8N's velocity noise (SIM_GPS1_VERR 0.087: 0.05 m/s 1-sigma) and its
horizontal position error (1.7 m over 60 s, set in flight as SIM_GPS1_GLTCH: this SITL build has no horizontal
GNSS noise of its own; ``sitl.GnssWander``): one such flight of the Calicanto slope (docs/vehicle-model.md,
"Real sensors, measured") must give them again, within the spread of the flights they come from, and show the
EKF passing the receiver's error on (why a profile's GNSS figure is its receiver's).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_file
from terrafollow.mission import load_mission
from terrafollow.replay.closedloop import mission_leg, read_flight_log
from terrafollow.replay.sensing import receiver_error_m, sensing_error
from terrafollow.replay.truth import flight_boot_s, fly_truth
from terrafollow.sitl import GnssWander, find_sitl, fly_on_sitl
from terrafollow.terrain import Terrain
from terrafollow.vehicle import vehicle_profile

pytestmark = [pytest.mark.sitl, pytest.mark.slow, pytest.mark.shared_data,
              pytest.mark.skipif(find_sitl() is None, reason="needs ArduCopter SITL in ../shared/sitl (absent here)")]

SPEEDUP = 10.0
AGL_M = 40.0
M8N = GnssWander(std_m=1.7, tc_s=60.0, seed=1)   # 2.0 m CEP with SBAS (NEO-M8N datasheet) is 1.7 m per axis
REAL_SENSORS = {"SIM_BARO_RND": 0.4, "SIM_BAR2_RND": 0.4,
                "SIM_GPS1_VERR_X": 0.087, "SIM_GPS1_VERR_Y": 0.087, "SIM_GPS1_VERR_Z": 0.087}


def test_the_default_profile_is_sitl_with_real_sensors(tmp_path):
    profile = vehicle_profile(None)
    dem = [shared_file("dem", "N39W001.hgt")]
    mission = shared_file("sitl", "calicanto_slope_paper_L8", "calicanto_slope.kml")
    params = {**REAL_SENSORS, **M8N.boot_params(float(load_mission(mission).lat_deg[0]))}
    flight = fly_on_sitl(dem, mission, tmp_path, ["--agl", f"{AGL_M:g}", "--controller", "preview", "--no-report"],
                         speedup=SPEEDUP, params=params, during=M8N.during, timeout_s=240)
    assert flight.exit_code == 0, flight.output[-2000:]
    leg = mission_leg(flight.log)
    with Terrain.open([str(d) for d in dem]) as terrain:
        truth = fly_truth(flight.log, flight.dataflash, flight.tlog, terrain).rows(leg)
    boot_s = flight_boot_s(flight.log, flight.tlog)[leg]
    e = sensing_error(read_flight_log(flight.log), truth, boot_s)
    east, north = receiver_error_m(flight.dataflash, boot_s)
    receiver_std_m = float(np.sqrt((east.var() + north.var()) / 2))
    print(f"{flight.wall_s:.0f} s wall; {e}; receiver std {receiver_std_m:.3f} m")
    # altitude: 0.030-0.053 m (profile 0.04) in six flights with this barometer, 0.028-0.032 m with none
    assert e.alt_std_m == pytest.approx(profile.baro_noise_m, abs=0.02)
    # lag: -0.052..-0.029 s in eleven flights: the estimate leads SITL's logged truth (the EKF takes the
    # barometer EK3_HGT_DELAY 60 ms late, SITL's has no delay), the profile 0; never the 0.1 s trail once assumed
    assert profile.sensing_delay_s + profile.sensing_lag_s == 0.0
    assert -0.1 <= e.alt_lag_s <= 0.05
    # position: the EKF passes the receiver's error on (92-98 % of its std in three flights, 0.98 in this one's
    # first run), adding 0.02 m of its own: a profile's GNSS figure is its receiver's
    assert e.horizontal_std_m == pytest.approx(receiver_std_m, rel=0.12)
    true_error = truth.error_m(AGL_M)
    print(f"true AGL error std {np.nanstd(true_error):.3f} m, min true AGL {np.nanmin(truth.agl_m):.2f} m")
