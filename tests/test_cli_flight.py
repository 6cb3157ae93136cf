"""The flight commands end to end: simulate, experiment, demo, on the built-in Jacksboro scenario."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terrafollow.cli.main import main
from terrafollow.geodesy import LocalFrame
from terrafollow.scenario import builtin_mission
from terrafollow.sim.log import FlightLog


def test_simulate_writes_log_metrics_figures_and_the_unadjusted_comparison(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--compare", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "With terrain following" in text and "below the ground" in text
    report = json.loads((out / "metrics.json").read_text())
    assert report["completed"] and report["target_agl_m"] == 40.0
    assert report["metrics"]["min_agl_m"] > 20.0
    assert report["without_adjustment"]["ground_contacts"], "a plain autopilot flies into the ridge"
    log = FlightLog.read_csv(out / "log.csv")
    mission = builtin_mission()
    end = LocalFrame(mission.lat_deg[0], mission.lon_deg[0]).to_local(mission.lat_deg[-1], mission.lon_deg[-1])
    assert np.hypot(log.east_m[-1] - end[0], log.north_m[-1] - end[1]) < 5.0
    assert np.all(np.diff(log.t_s) == pytest.approx(0.2))
    for name in ("altitude", "error_hist", "agl_error_hist", "vertical_speed", "comparison"):
        assert (out / f"{name}.png").stat().st_size > 10_000


def test_simulate_takes_the_identified_vehicle_and_command_line_overrides(tmp_path):
    model = tmp_path / "vehicle.json"
    model.write_text(json.dumps({"angle_max_deg": 20.0, "wpnav_accel_z_mps2": 2.0}))
    out = tmp_path / "sim"
    assert main(["simulate", "--vehicle", str(model), "--gnss-noise", "0", "--no-figures", "--out", str(out)]) == 0
    vehicle = json.loads((out / "metrics.json").read_text())["vehicle"]
    assert (vehicle["angle_max_deg"], vehicle["wpnav_accel_z_mps2"], vehicle["gnss_noise_m"]) == (20.0, 2.0, 0.0)
    bad = tmp_path / "bad.json"
    bad.write_text('{"angle_max": 20}')
    assert main(["simulate", "--vehicle", str(bad), "--out", str(out)]) == 2


def test_simulate_refuses_a_route_leaving_the_dem(tmp_path, capsys):
    route = tmp_path / "long.csv"
    route.write_text("lat,lon\n36.60,-84.20\n36.60,-83.90\n")
    assert main(["simulate", "--mission", str(route), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "long.csv" in err and "leaves the DEM" in err and "lon -84.07" in err


def test_experiments_write_tables_in_the_papers_shape(tmp_path, capsys):
    assert main(["experiment", "look-ahead", "--distances", "0,8", "--out", str(tmp_path / "la")]) == 0
    rows = (tmp_path / "la" / "look_ahead.csv").read_text().splitlines()
    assert rows[0].startswith("look_ahead_m,error_mean_m,error_std_m") and len(rows) == 3
    assert main(["experiment", "adjustment", "--out", str(tmp_path / "adj")]) == 0
    table = (tmp_path / "adj" / "table.md").read_text()
    for quantity in ("Horizontal distance", "Vertical distance", "Flight time", "Energy consumed"):
        assert quantity in table
    assert main(["experiment", "look-ahead", "--distances=-2,4", "--out", str(tmp_path / "neg")]) == 2


def test_demo_runs_the_built_in_scenario(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} >= {"log.csv", "log_without.csv", "look_ahead.md", "altitude.png",
                                                "comparison.png", "vertical_speed.png"}
