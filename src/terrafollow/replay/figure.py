"""Figure of the open-loop drift: model minus record per axis over the flight, and per window."""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from terrafollow.replay.openloop import Drift


def drift_figure(drift: Drift, path: str | Path) -> Path:
    """PNG at ``path``: position error (m) per axis flown once from the start, and each window's RMS."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(9.0, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for i, name in enumerate(("east", "north", "up")):
        ax1.plot(drift.t_s, drift.error_m[:, i], lw=0.8, label=name)
    ax1.set_ylabel("model − recorded position, m")
    ax1.set_title("open loop from the first setpoint (drift accumulates)")
    ax1.legend(loc="upper left", ncol=3)
    mid = drift.window_start_s + drift.window_s / 2
    ax2.plot(mid, drift.horizontal_rms_m, "o-", ms=3, label="horizontal")
    ax2.plot(mid, drift.altitude_rms_m, "s-", ms=3, label="altitude")
    ax2.set_ylabel(f"RMS over {drift.window_s:g} s windows, m")
    ax2.set_xlabel("time since the first setpoint, s")
    ax2.set_title("each window restarted from the recorded state")
    ax2.legend(loc="upper left")
    fig.savefig(path, dpi=110)
    return path
