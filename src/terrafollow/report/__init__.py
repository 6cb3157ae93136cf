"""Offline flight reports and 3-D track exports.

``write_report(runs, out_path)`` writes one self-contained HTML page (plotly, no network at view
time) for one or several runs; ``load_run(path)`` reads a run from what simulate / fly wrote;
``export_track(run, fmt, out_path)`` writes the 3-D track as KML, GPX or CZML.

A command that has just flown writes its report with what it knows, e.g. ``fly``::

    run = load_run(log_path, mission=mission, target_agl_m=agl, controller=params,
                   dem=DemSpec.of(terrain, dem_crs, vertical_datum))
    write_report([run], log_path.with_suffix(".html"), terrain=terrain)

and one holding a ``sim.simulate`` result (``plan``, ``experiment``) uses ``simulated_run``.
"""

from terrafollow.report.page import build_report, write_report
from terrafollow.report.run import DemSpec, Run, load_run, simulated_run

__all__ = ["DemSpec", "Run", "build_report", "load_run", "simulated_run", "write_report"]
