"""Flight figures and the terminal summary, on logs with known content."""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.analysis.figures import (
    altitude_figure,
    comparison_figure,
    error_histogram_figure,
    save_flight_figures,
    vertical_speed_figure,
)
from terrafollow.analysis.metrics import flight_metrics, ground_contacts
from terrafollow.analysis.summary import format_comparison, format_metrics
from test_metrics import synthetic_log


def test_histogram_legend_carries_the_normal_fit():
    rng = np.random.default_rng(7)
    e = rng.normal(-0.05, 1.626, 20_000)  # the paper's scenario A fit
    fig = error_histogram_figure(e)
    text = fig.axes[0].get_legend().get_texts()[1].get_text()
    mu = float(text.split("μ = ")[1].split(" m")[0])
    sigma = float(text.split("σ = ")[1].split(" m")[0])
    # sampling error of the mean and sigma over 20000 samples: ~sigma/sqrt(n) = 0.012
    assert mu == pytest.approx(-0.05, abs=0.04) and sigma == pytest.approx(1.626, abs=0.04)


def test_altitude_and_vertical_speed_figures_have_units_and_limits():
    log = synthetic_log(100.0)
    ax, ax_agl = altitude_figure(log, 40.0, datum="egm96").axes
    assert ax_agl.get_xlabel() == "time (s)" and ax.get_ylabel() == "altitude (m, egm96)"
    assert ax_agl.get_ylabel() == "AGL (m)"
    assert "UAV altitude" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("wanted 40 ± 5 m" in t.get_text() for t in ax_agl.get_legend().get_texts())
    ax = vertical_speed_figure(log, 5.0).axes[0]
    levels = sorted(line.get_ydata()[0] for line in ax.get_lines() if len(set(line.get_ydata())) == 1)
    assert levels[0] == -5.0 and levels[-1] == 5.0


def test_save_flight_figures_writes_pngs(tmp_path):
    with_log = synthetic_log(100.0)
    without = synthetic_log(100.0, agl_m=190.0 - with_log.ground_m)  # constant 190 m altitude
    paths = save_flight_figures(with_log, tmp_path / "figs", 40.0, 5.0, without_log=without, prefix="a_")
    assert [p.name for p in paths] == ["a_altitude.png", "a_error_hist.png", "a_agl_error_hist.png",
                                       "a_vertical_speed.png", "a_comparison.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ax = comparison_figure(with_log, without, 40.0).axes[0]
    assert any("ground contact" in t.get_text() for t in ax.get_legend().get_texts())


def test_summary_lists_every_metric_aligned():
    log = synthetic_log(100.0, agl_m=40.0 + np.sin(np.arange(501) / 5.0))
    text = format_metrics(flight_metrics(log, 40.0))
    lines = text.splitlines()[3:]
    assert len(lines) == 16
    assert len({line.rindex(" ") for line in lines if line.endswith(" m")}) == 1  # values right-aligned
    assert "energy" in text and "Wh" in text and "controller error mean (e = ref - alt)" in text


def test_comparison_summary_reports_the_crash():
    with_log = synthetic_log(100.0)
    without = synthetic_log(100.0, agl_m=190.0 - with_log.ground_m)
    contacts = ground_contacts(without)
    assert contacts
    text = format_comparison(flight_metrics(without, 40.0), flight_metrics(with_log, 40.0), contacts)
    assert "below the ground" in text and f"{contacts[0].distance_m:.0f} m along the route" in text
    row = next(line for line in text.splitlines() if line.startswith("horizontal distance"))
    assert row.split()[-2] == "+0.00%"


def test_comparison_gives_no_percentage_of_a_near_zero_baseline():
    # the altitude-holding flight over Mulhacen still climbs and sinks by a few centimetres in all
    from terrafollow.analysis.summary import _diff

    assert _diff("vertical_distance_m", 0.046, 2137.4) == "n/a"
    assert _diff("flight_time_s", 561.8, 812.0) == "+44.54%"
