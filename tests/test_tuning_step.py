"""Step-response gain search: the paper's 441-pair grid in one batch, its cost, figures and CLI."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from terrafollow.cli.main import main
from terrafollow.errors import ConfigurationError
from terrafollow.tuning.step import PAPER_GAIN_VALUES, StepCost, StepSetup, single_step, step_search, write_figures


@pytest.fixture(scope="module")
def search():
    return step_search(progress=False, workers=1)


def test_the_papers_grid_is_441_pairs_and_the_best_minimises_the_stated_cost(search):
    assert len(search.grid) == 441 and search.table("cost").shape == (21, 21)
    assert search.result.evaluated == 441
    costs = search.result.column("cost")
    assert search.best["cost"] == pytest.approx(np.min(costs[np.isfinite(costs)]))
    b = search.best
    assert b["cost"] == pytest.approx(b["rise_time_s"] + 0.1 * b["overshoot_pct"])
    # the chosen gains reach the setpoint: settled within the 2 % band, no residual error beyond it
    assert np.isfinite(b["settling_time_s"]) and abs(b["steady_state_error_m"]) < 0.02 * 10.0


def test_kp_zero_never_moves_and_is_infeasible(search):
    assert all(search.row(0.0, d)["cost"] == np.inf for d in (0.0, 1.0, 2.0))
    r = search.row(0.0, 0.0)
    assert r["steady_state_error_m"] == pytest.approx(10.0, abs=1e-6)  # still at 10 m, setpoint 20 m


def test_figure_5_trends_of_the_paper(search):
    # Fig. 5a: Kp = 0.5 (Kd = 0) reaches the new altitude without overshoot; higher Kp rises faster
    assert search.row(0.5, 0.0)["overshoot_pct"] < 2.0  # within the 2 % settling band
    rise = [search.row(k, 0.0)["rise_time_s"] for k in (0.5, 1.0, 1.5, 2.0)]
    assert all(a >= b for a, b in zip(rise, rise[1:]))
    # Fig. 5b: at Kp = 1.5 a larger Kd reduces the overshoot
    over = [search.row(1.5, d)["overshoot_pct"] for d in (0.0, 0.5, 1.0, 1.5, 1.9)]
    assert all(a > b for a, b in zip(over, over[1:]))


def test_chunked_run_gives_the_same_rows(search):
    chunked = step_search(PAPER_GAIN_VALUES[::4], PAPER_GAIN_VALUES[::4], chunk_size=7, workers=1, progress=False)
    for r in chunked.result.rows:
        full = search.row(r["kp"], r["kd"])
        for name in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_m"):
            assert r[name] == pytest.approx(full[name], rel=1e-9, abs=1e-9) or (np.isnan(r[name]) and np.isnan(full[name]))


def test_figures_and_csv(tmp_path, search):
    paths = write_figures(search, tmp_path)
    assert {p.name for p in paths} == {"step_search.csv", "step_search_heatmaps.png", "step_fig5a_kp.png",
                                       "step_fig5b_kd.png", "step_fig6_best.png"}
    for p in paths:
        assert p.stat().st_size > 1000
    with (tmp_path / "step_search.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 441 and {"kp", "kd", "rise_time_s", "overshoot_pct", "cost"} <= set(rows[0])


def test_bad_setups_are_rejected():
    with pytest.raises(ConfigurationError):
        StepSetup(start_m=10.0, end_m=10.0)
    with pytest.raises(ConfigurationError):
        StepCost(-1.0)


def test_single_step_matches_the_search(search):
    r = single_step(1.5, 1.9, StepSetup())
    assert r["overshoot_pct"] == pytest.approx(search.row(1.5, 1.9)["overshoot_pct"], rel=1e-9)


def test_cli_step_and_step_search(tmp_path, capsys):
    assert main(["tune", "step", "--kp", "1.5", "--kd", "1.9"]) == 0
    out = capsys.readouterr().out
    assert "rise time" in out and "overshoot" in out and "settling" in out and "steady-state" in out
    assert main(["tune", "step-search", "--kp-range", "0.5", "1.5", "0.5", "--kd-range", "0", "1", "0.5",
                 "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "9 gain pairs" in out and "best:" in out
    assert (tmp_path / "step_search_heatmaps.png").exists()
    assert main(["tune", "step", "--from", "10", "--to", "10"]) == 2
