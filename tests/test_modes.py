"""``experiment modes``: real-time following against pre-planned AUTO missions, on a shared mission."""

from __future__ import annotations

import csv

import numpy as np

from terrafollow.analysis.modes import PAPER, RealTimeController, modes_experiment
from terrafollow.cli.main import main
from terrafollow.mission import load_mission
from terrafollow.terrain import Terrain
from tests.conftest import shared_file


def test_modes_table_on_calicanto(tmp_path, capsys):
    dem = shared_file("dem", "N39W001.hgt")
    mission = shared_file("missions", "calicanto_rural.kml")
    out = tmp_path / "modes"
    assert main(["experiment", "modes", "--dem", str(dem), "--mission", str(mission), "--agl", "40",
                 "--tolerances", "2,10", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "modes.csv").open()))
    assert [r["mode"] for r in rows] == ["paper (GUIDED, real time)", "pre-planned +-2 m (AUTO)",
                                         "pre-planned +-10 m (AUTO)"]
    assert all(r["completed"] == "True" for r in rows)
    wp2, wp10 = int(rows[1]["waypoints"]), int(rows[2]["waypoints"])
    assert wp2 > wp10 >= 2
    # a planned mission stays near its band: the tolerance plus AUTO's corner blending and tracking
    for r, tol in ((rows[1], 2.0), (rows[2], 10.0)):
        assert float(r["agl_error_max_abs_m"]) < tol + 3.0
        assert float(r["min_agl_m"]) > 40.0 - tol - 3.0
    assert (out / "plan-2m.plan").exists() and "| mode |" in (out / "table.md").read_text()
    assert main(["experiment", "modes", "--dem", str(dem), "--mission", str(mission), "--controllers", "nope",
                 "--out", str(out)]) == 2


def test_controllers_are_a_parameter_and_refusals_are_rows():
    calls = []

    def fake(terrain, mission, agl_m, speed_mps, vehicle, seed):
        calls.append((agl_m, speed_mps))
        return PAPER.fly(terrain, mission, agl_m, speed_mps, vehicle, seed)

    with Terrain.open(shared_file("dem", "N39W001.hgt")) as terrain:
        mission = load_mission(shared_file("missions", "calicanto_rural.kml"))
        rows = modes_experiment(terrain, mission, 40.0, 8.0, controllers=[RealTimeController("other", fake)],
                                tolerances_m=[0.1])
    assert calls == [(40.0, 8.0)]
    assert rows[0].mode == "other" and rows[0].completed
    assert rows[1].note.startswith("refused:") and "uncertainty" in rows[1].note and np.isnan(rows[1].min_agl_m)
    assert not rows[1].completed
