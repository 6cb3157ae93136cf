"""A gust front on ArduCopter SITL (issue 22): 50 s into the Calicanto slope (north, still air planned) a ground
station sets SIM_WIND_SPD from 0 to a headwind (SIM_WIND_DIR 0 set before take-off; SITL takes the new wind in
within ~16 ms, a 0.95-per-step low-pass at 1200 Hz). Into 9 m/s the lean (ANGLE_MAX 30) leaves ~1.2 m/s: the
flight goes on and completes; into 12 m/s, more than the 9.9 m/s top airspeed, it is blown back and stops saying
so. SITL's truth (DataFlash SIM against the DEM) never comes near the floor (ground + 0.8 x 40 m)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from conftest import shared_file
from terrafollow.link.watchdog import headway_bound_s
from terrafollow.replay.records import read_messages
from terrafollow.sitl import ParamInFlight, find_sitl, fly_on_sitl
from terrafollow.terrain import Terrain

pytestmark = [pytest.mark.sitl, pytest.mark.shared_data,
              pytest.mark.skipif(find_sitl() is None, reason="needs ArduCopter SITL in ../shared/sitl (absent here)"),
              pytest.mark.xdist_group("emulated")]   # beside the other fault flights (tests/test_sitl_faults.py)

SPEEDUP = 10.0
AGL_M = 40.0
FRONT_ROW = 250  # fly log rows (0.2 s): 50 s into the slope's climb, 440 m along it
LATE_FRONT_ROW = 450  # 90 s in, ~800 m along: the crawl that follows a front the vehicle can fly takes ~2 min
HELD_M = 2.0     # the height holds within this of the wanted AGL (the model's bound, tests/test_gust_front.py)


def _fly_into_front(tmp_path, speed_mps: float, row: int = FRONT_ROW):
    dem = [shared_file("dem", "N39W001.hgt")]
    mission = shared_file("sitl", "calicanto_slope_paper_L8", "calicanto_slope.kml")
    front = ParamInFlight(tmp_path / "fly.csv", row, "SIM_WIND_SPD", speed_mps)
    flight = fly_on_sitl(dem, mission, tmp_path, ["--agl", f"{AGL_M:g}", "--controller", "preview", "--no-report"],
                         speedup=SPEEDUP, params={"SIM_WIND_SPD": 0.0, "SIM_WIND_DIR": 0.0, "SIM_WIND_T": 1},
                         during=front, timeout_s=400)
    with open(flight.log, newline="") as fh:
        rows = list(csv.DictReader(fh))
    sim = read_messages(flight.dataflash, ("SIM",))["SIM"]
    t = sim["TimeUS"] * 1e-6
    with Terrain.open([str(d) for d in dem]) as terrain:
        true_agl = sim["Alt"] - terrain.heights_m(sim["Lat"], sim["Lng"])
    boot_s = np.array([float(r["boot_s"]) for r in rows])
    return flight, rows, front.set_row, true_agl[t >= boot_s[front.set_row]]


def test_into_a_headwind_front_it_can_fly_the_flight_goes_on_at_the_lean_limit(tmp_path):
    """9 m/s: the ground speed falls from 8.9 m/s to the ~1.2 m/s the lean leaves (the 8 s no-progress bound would
    have stopped it: measured, 121 s into the flight); at the lean limit the watchdog waits for MIN_HEADWAY_MPS
    (0.5 m/s), and the flight completes the remaining ~150 m; the height holds within 2 m of 40."""
    flight, rows, front, agl = _fly_into_front(tmp_path, 9.0, LATE_FRONT_ROW)
    assert flight.exit_code == 0, flight.output[-2000:]
    assert "mission complete" in flight.output and "SAFETY STOP" not in flight.output
    speed = np.array([np.hypot(float(r["v_east_mps"]), float(r["v_north_mps"])) for r in rows[front + 50:-25]])
    assert 0.5 < np.median(speed) < 2.0, np.median(speed)   # the front took: a crawl, not the 8.9 m/s command
    assert agl.min() >= AGL_M - HELD_M, agl.min()


def test_into_a_headwind_front_beyond_the_vehicles_reach_it_stops_naming_the_wind(tmp_path):
    """12 m/s: blown back at the lean limit; the watchdog stops once no 10 m were gained in the headway bound (21 s
    after the last progress, a few s after the front) with the reason, and the stop holds without descending:
    downwind is down the slope here, the height only grows."""
    flight, rows, front, agl = _fly_into_front(tmp_path, 12.0)
    assert flight.exit_code == 13, flight.output[-2000:]
    assert "no headway at the lean limit" in flight.output and "a wind beyond the vehicle's reach" in flight.output
    stop = next(i for i, r in enumerate(rows) if r["state"] == "stop")
    waited_s = (stop - front) * 0.2
    assert headway_bound_s(1.0) <= waited_s <= headway_bound_s(1.0) + 5.0, waited_s
    assert agl.min() >= AGL_M - HELD_M, agl.min()
