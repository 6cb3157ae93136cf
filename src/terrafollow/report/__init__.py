"""Offline flight reports and 3-D track exports.

``write_report(runs, out_path)`` writes one self-contained HTML page (plotly, no network at view
time) for one or several runs; ``load_run(path)`` reads a run from what simulate / fly wrote;
``export_track(run, fmt, out_path)`` writes the 3-D track as KML, GPX or CZML.
"""

from terrafollow.report.page import build_report, write_report
from terrafollow.report.run import DemSpec, Run, load_run, simulated_run

__all__ = ["DemSpec", "Run", "build_report", "load_run", "simulated_run", "write_report"]
