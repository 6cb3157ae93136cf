"""Mission-level tuning: generated routes, the batched mission evaluator, sweeps, auto-tuning with resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SHARED_DATA, shared_file

from terrafollow.cli.main import main
from terrafollow.errors import ConfigurationError
from terrafollow.tuning.autotune import PAPER_CONFIG, auto_tune, best_of, compare, comparison_table, mission_sweep
from terrafollow.tuning.missions import (
    BUILTIN_DEM,
    MissionCase,
    MissionSetup,
    evaluate_mission_chunk,
    open_terrain,
    random_routes,
    standard_split,
)
from terrafollow.tuning.sweep import Grid


@pytest.fixture(scope="module")
def short_cases():
    return tuple(random_routes((BUILTIN_DEM,), 2, seed=7, legs=2, leg_m=250.0, prefix="t"))


def test_random_routes_are_seeded_and_inside_the_dem(short_cases):
    again = random_routes((BUILTIN_DEM,), 2, seed=7, legs=2, leg_m=250.0, prefix="t")
    assert again == list(short_cases)
    other = random_routes((BUILTIN_DEM,), 2, seed=8, legs=2, leg_m=250.0, prefix="t")
    assert other != list(short_cases)
    terrain = open_terrain((BUILTIN_DEM,))
    for case in short_cases:
        mission = case.load()
        assert len(mission.waypoints) == 3
        assert mission.length_m == pytest.approx(500.0, rel=0.01)
        _, valid = terrain.heights_m(mission.lat_deg, mission.lon_deg, with_mask=True)
        assert np.all(valid)


def test_routes_that_cannot_fit_are_refused():
    with pytest.raises(ConfigurationError, match="could not place"):
        random_routes((BUILTIN_DEM,), 1, seed=0, legs=1, leg_m=500_000.0)


def test_mission_evaluator_scores_agl_error_and_time(short_cases):
    setup = MissionSetup(cases=short_cases, replicates=2)
    rows = evaluate_mission_chunk([dict(PAPER_CONFIG), {"kp": 0.3, "kd": 0.0, "look_ahead_m": 0.0}], setup)
    for r in rows:
        for case in short_cases:
            assert r[f"{case.name}:flight_time_s"] > 250.0 * 2 / 15.0  # no faster than the commanded speed
            assert r[f"{case.name}:min_agl_m"] > 0
        assert r["agl_rms_m"] == pytest.approx(np.mean([r[f"{c.name}:agl_rms_m"] for c in short_cases]))
        assert np.isfinite(r["score"])
    # a very soft P-only controller lags the terrain: larger AGL error than the paper's gains
    assert rows[1]["agl_rms_m"] > rows[0]["agl_rms_m"]


def test_replicates_fly_independent_noise(short_cases):
    """Replicate r flies the noise of seed + r: four replicates average four different flights."""
    case = short_cases[:1]
    key = f"{case[0].name}:agl_std_m"
    singles = [evaluate_mission_chunk([dict(PAPER_CONFIG)], MissionSetup(cases=case, replicates=1, seed=k))[0][key]
               for k in range(4)]
    four = evaluate_mission_chunk([dict(PAPER_CONFIG)], MissionSetup(cases=case, replicates=4))[0][key]
    assert max(singles) - min(singles) > 1e-3  # the noise moves the figure
    assert four == pytest.approx(np.mean(singles), rel=1e-6)


def test_lookahead_sweep_and_best(short_cases):
    grid = Grid.of(kp=[1.5], kd=[1.9], look_ahead_m=[0.0, 10.0, 40.0])
    result = mission_sweep(grid, MissionSetup(cases=short_cases[:1], replicates=1), workers=1, progress=False)
    assert [r["look_ahead_m"] for r in result.rows] == [0.0, 10.0, 40.0]
    assert best_of(result)["score"] == min(result.column("score"))


def test_auto_tune_resumes_from_its_checkpoint_without_new_evaluations(tmp_path, short_cases):
    setup = MissionSetup(cases=short_cases[:1], replicates=1)
    bounds = {"kp": (0.3, 2.5), "kd": (0.0, 2.5), "look_ahead_m": (0.0, 20.0)}
    ckpt = tmp_path / "auto.jsonl"
    first = auto_tune(setup, bounds=bounds, maxiter=1, popsize=2, seed=3, workers=1, checkpoint=ckpt, progress=False)
    for name, (lo, hi) in bounds.items():
        assert lo <= first.best[name] <= hi
    assert first.evaluations >= 6 and len(ckpt.read_text().splitlines()) == first.evaluations + 1  # + header
    size = ckpt.stat().st_size
    again = auto_tune(setup, bounds=bounds, maxiter=1, popsize=2, seed=3, workers=1, checkpoint=ckpt, progress=False)
    assert again.best == first.best and again.train_score == first.train_score
    assert ckpt.stat().st_size == size  # everything came from the checkpoint
    rows = compare({"paper": PAPER_CONFIG, "tuned": first.best}, setup, workers=1, progress=False)
    table = comparison_table(rows, setup)
    assert short_cases[0].name in table and "paper" in table and "tuned" in table


def test_mission_case_needs_one_route():
    with pytest.raises(ConfigurationError):
        MissionCase(name="x", dem=(BUILTIN_DEM,))
    with pytest.raises(ConfigurationError):
        MissionSetup(cases=())


@pytest.mark.shared_data
def test_standard_split_uses_the_real_dems_and_holds_out_the_real_missions():
    shared_file("dem", "N39W001.hgt")
    train, held = standard_split(SHARED_DATA, per_dem=1, leg_m=400.0)
    assert {c.name for c in held} >= {"calicanto", "mulhacen", "bigtujunga"}
    assert {c.dem[0].split("/")[-1] for c in train} >= {"N39W001.hgt", "N37W004.hgt", "srtm_bigtujunga30m_utm11.tif"}
    assert not {c.name for c in train} & {c.name for c in held}
    for case in train:
        terrain = open_terrain(case.dem)
        lat, lon = np.array(case.waypoints).T
        assert np.all(terrain.heights_m(lat, lon, with_mask=True)[1])


def test_cli_lookahead_and_vehicle_file(tmp_path, capsys):
    vehicle = tmp_path / "v.json"
    vehicle.write_text(json.dumps({"wpnav_accel_z_mps2": 1.5}))
    assert main(["tune", "lookahead", "--generated", "1", "--values", "0", "10", "10", "--replicates", "1",
                 "--workers", "1", "--no-progress", "--vehicle", str(vehicle), "--out", str(tmp_path / "la.csv")]) == 0
    out = capsys.readouterr().out
    assert "best: look_ahead_m" in out and (tmp_path / "la.csv").exists()
    vehicle.write_text(json.dumps({"no_such_param": 1}))
    assert main(["tune", "lookahead", "--vehicle", str(vehicle)]) == 2
    assert "no_such_param" in capsys.readouterr().err


def test_cli_auto_tunes_on_the_users_own_dem_and_missions(tmp_path):
    """`tune auto --dem ... --train/--held-out ...`: not tied to the shared data layout."""
    from terrafollow.cli.main import main

    route = tmp_path / "held.csv"
    route.write_text("lat,lon,agl_m\n36.50792,-84.20958,40\n36.50900,-84.21300,40\n")
    out = tmp_path / "auto"
    code = main(["tune", "auto", "--dem", "builtin", "--held-out", str(route), "--per-dem", "1", "--maxiter", "1",
                 "--popsize", "2", "--replicates", "1", "--leg", "200", "--workers", "1", "--no-progress",
                 "--out", str(out)])
    assert code == 0
    table = (out / "autotune.md").read_text()
    assert "| held |" in table and "heldout-0" in table and "train-0" in table
    assert main(["tune", "auto", "--train", str(route)]) == 2  # missions without the DEM they fly over
