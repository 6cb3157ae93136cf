"""Flight figures after the paper's Figures 8 and 10, drawn off-screen (matplotlib Agg).

(a) ``altitude_figure``: UAV altitude and terrain profile vs time, with the wanted AGL band;
(b) ``error_histogram_figure``: error distribution with a fitted normal (mu, sigma in the legend);
(c) ``vertical_speed_figure``: vertical speed vs time with the +-max_v_ver limits;
plus ``comparison_figure`` (with / without altitude adjustment over the same terrain) and
``save_flight_figures`` writing the PNGs. Every function returns a ``matplotlib.figure.Figure``
built without pyplot, so nothing depends on a display or on global figure state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from terrafollow.analysis.metrics import along_track_m, ground_contacts
from terrafollow.sim.log import FlightLog

PAPER_BAND_M = 5.0  # paper, scenario A: 99.7 % of the errors were below 5 m
DPI = 130

_TERRAIN = "#8c6d46"
_UAV = "#1f5fbf"
_TARGET = "#2a9d4b"
_NO_ADJ = "#c0392b"


def _new_figure(width_in: float = 9.0, height_in: float = 4.8) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _stop_strip(ax, t_s: np.ndarray, stop: np.ndarray, y0: float, y1: float) -> None:
    """A strip between y0 and y1 filled where the stop rule held horizontal speed at 0."""
    on = np.asarray(stop) > 0.5
    if np.any(on):
        ax.fill_between(t_s, y0, y1, where=on, step="post", color="#e39b2d", alpha=0.8, lw=0,
                        label=f"horizontal stop ({100 * np.mean(on):.0f} % of samples)")


def altitude_figure(log: FlightLog, target_agl_m: float, band_m: float = PAPER_BAND_M,
                    datum: str = "DEM datum", title: str | None = None) -> Figure:
    """(a) Altitude of the UAV and the terrain below it vs time (m in ``datum``), and below it the
    height above ground (m) against the wanted AGL +- ``band_m``, readable even over 1000 m of relief.
    """
    fig = _new_figure(9.0, 6.0)
    ax, ax_agl = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.3))
    t = log.t_s
    floor = float(np.min(log.ground_m)) - 0.05 * float(np.ptp(log.alt_m) + 1.0)
    ax.fill_between(t, floor, log.ground_m, color=_TERRAIN, alpha=0.35, lw=0)
    ax.plot(t, log.ground_m, color=_TERRAIN, lw=1.4, label="terrain (DEM)")
    ax.plot(t, log.ground_m + target_agl_m, color=_TARGET, lw=0.9, ls="--", label=f"terrain + {target_agl_m:g} m")
    ax.plot(t, log.alt_m, color=_UAV, lw=1.6, label="UAV altitude")
    ax.set_ylim(bottom=floor)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylabel(f"altitude (m, {datum})")
    ax.set_title(title or "UAV altitude and terrain profile")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    ax_agl.axhspan(target_agl_m - band_m, target_agl_m + band_m, color=_TARGET, alpha=0.18, lw=0,
                   label=f"wanted {target_agl_m:g} ± {band_m:g} m")
    ax_agl.axhline(target_agl_m, color=_TARGET, lw=0.9, ls="--")
    ax_agl.plot(t, log.agl_m, color=_UAV, lw=1.0, label="UAV height above ground")
    ax_agl.set_xlabel("time (s)")
    ax_agl.set_ylabel("AGL (m)")
    ax_agl.grid(True, alpha=0.3)
    ax_agl.legend(loc="upper right", fontsize=8, ncols=2)
    return fig


def error_histogram_figure(error_m: ArrayLike, label: str = "controller error e = reference − altitude",
                           title: str | None = None, bins: int = 60) -> Figure:
    """(b) Histogram (density) of an error signal (m) with its maximum-likelihood normal fit."""
    e = np.asarray(error_m, float)
    e = e[np.isfinite(e)]
    from scipy import stats  # here, not at import: scipy.stats costs 0.6 s of every CLI start

    mu, sigma = stats.norm.fit(e)
    fig = _new_figure(7.5, 4.8)
    ax = fig.add_subplot()
    ax.hist(e, bins=bins, density=True, color=_UAV, alpha=0.55, edgecolor="white", lw=0.4, label="measured")
    span = max(4.0 * sigma, float(np.max(np.abs(e - mu))) if e.size else 1.0, 1e-3)
    x = np.linspace(mu - span, mu + span, 400)
    ax.plot(x, stats.norm.pdf(x, mu, max(sigma, 1e-9)), color="k", lw=1.6,
            label=f"normal fit: μ = {mu:.4f} m, σ = {sigma:.4f} m")
    ax.set_xlabel(f"{label} (m)")
    ax.set_ylabel("probability density (1/m)")
    ax.set_title(title or f"Error distribution ({e.size} samples)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=9)
    return fig


def vertical_speed_figure(log: FlightLog, max_v_ver_mps: float, title: str | None = None) -> Figure:
    """(c) Actual and commanded vertical speed (m/s, up positive) vs time with the +-limit lines."""
    fig = _new_figure(9.0, 4.2)
    ax = fig.add_subplot()
    _stop_strip(ax, log.t_s, log.horizontal_stop, 1.1 * max_v_ver_mps, 1.25 * max_v_ver_mps)
    ax.plot(log.t_s, log.v_cmd_up_mps, color="0.55", lw=0.5, alpha=0.6, label="commanded")
    ax.plot(log.t_s, log.v_up_mps, color=_UAV, lw=1.1, label="actual")
    for sign in (1, -1):
        ax.axhline(sign * max_v_ver_mps, color=_NO_ADJ, lw=1.0, ls="--",
                   label=f"±max_v_ver = {max_v_ver_mps:g} m/s" if sign > 0 else None)
    ax.set_xlim(log.t_s[0], log.t_s[-1])
    ax.set_ylim(-1.25 * max_v_ver_mps, 1.3 * max_v_ver_mps)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("vertical speed (m/s, up +)")
    ax.set_title(title or "Vertical speed of the UAV")
    ax.grid(True, alpha=0.3)
    fig.legend(loc="outside lower center", fontsize=9, ncols=4)
    return fig


def comparison_figure(with_log: FlightLog, without_log: FlightLog, target_agl_m: float,
                      datum: str = "DEM datum", title: str | None = None) -> Figure:
    """Altitude with and without the adjustment over the terrain, vs horizontal distance flown (m).

    Ground contacts of the run without adjustment are marked with the depth below ground.
    """
    fig = _new_figure()
    ax = fig.add_subplot()
    d_with = along_track_m(with_log.east_m, with_log.north_m)
    d_without = along_track_m(without_log.east_m, without_log.north_m)
    lows = [float(np.min(with_log.ground_m)), float(np.min(without_log.ground_m))]
    highs = [float(np.max(with_log.alt_m)), float(np.max(without_log.alt_m)), float(np.max(with_log.ground_m))]
    floor = min(lows) - 0.05 * (max(highs) - min(lows) + 1.0)
    ax.fill_between(d_with, floor, with_log.ground_m, color=_TERRAIN, alpha=0.35, lw=0)
    ax.plot(d_with, with_log.ground_m, color=_TERRAIN, lw=1.4, label="terrain (DEM)")
    ax.plot(d_with, with_log.ground_m + target_agl_m, color=_TARGET, lw=0.9, ls="--",
            label=f"terrain + {target_agl_m:g} m")
    ax.plot(d_without, without_log.alt_m, color=_NO_ADJ, lw=1.5, label="without adjustment")
    ax.plot(d_with, with_log.alt_m, color=_UAV, lw=1.6, label="with adjustment")
    contacts = ground_contacts(without_log)
    if contacts:
        dist = np.array([c.distance_m for c in contacts])
        ground = np.array([c.ground_m for c in contacts])
        ax.plot(dist, ground, "kx", ms=9, mew=2, label=f"ground contact ({len(contacts)})")
        first = contacts[0]
        ax.annotate(f"first contact at {first.distance_m:.0f} m,\n{first.depth_m:.0f} m deep at worst",
                    (first.distance_m, first.ground_m), xytext=(12, -30), textcoords="offset points",
                    fontsize=9, arrowprops={"arrowstyle": "->", "lw": 0.8})
    ax.set_ylim(bottom=floor)
    ax.set_xlim(0.0, max(d_with[-1], d_without[-1]))
    ax.set_xlabel("horizontal distance flown (m)")
    ax.set_ylabel(f"altitude (m, {datum})")
    ax.set_title(title or "Altitude with and without terrain adjustment")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    return fig


def save_flight_figures(log: FlightLog, out_dir: str | Path, target_agl_m: float, max_v_ver_mps: float,
                        without_log: FlightLog | None = None, prefix: str = "", datum: str = "DEM datum",
                        band_m: float = PAPER_BAND_M) -> list[Path]:
    """Write the flight's PNGs into ``out_dir`` (created) and return their paths.

    Files: ``{prefix}altitude.png``, ``{prefix}error_hist.png`` (controller error, as in the
    paper), ``{prefix}agl_error_hist.png`` (true AGL error), ``{prefix}vertical_speed.png`` and,
    when ``without_log`` is given, ``{prefix}comparison.png``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = {
        "altitude": altitude_figure(log, target_agl_m, band_m=band_m, datum=datum),
        "error_hist": error_histogram_figure(log.error_m),
        "agl_error_hist": error_histogram_figure(
            log.agl_m - target_agl_m, label="AGL error = AGL − wanted AGL",
            title=f"AGL error distribution ({len(log)} samples)"),
        "vertical_speed": vertical_speed_figure(log, max_v_ver_mps),
    }
    if without_log is not None:
        figures["comparison"] = comparison_figure(log, without_log, target_agl_m, datum=datum)
    paths = []
    for name, fig in figures.items():
        path = out / f"{prefix}{name}.png"
        fig.savefig(path)
        paths.append(path)
    return paths
