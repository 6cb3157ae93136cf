"""``terrafollow experiment``: the paper's evaluation on any terrain and mission.

``look-ahead``: Tables 1 and 3, the controller error's mean and standard deviation (and the
true AGL error) for each look-ahead distance, one batched simulation.
``adjustment``: Tables 2 and 4, horizontal and vertical distance, flight time and energy
without adjustment (altitude held from take-off, as a plain autopilot) and with it.
Both write ``report.html`` (unless ``--no-report``): for ``adjustment`` the two flights side by
side, for ``look-ahead`` the flight at the best distance beside the one at ``--look-ahead``.
``modes``: real-time following (each of ``--controllers``) against the mission pre-planned by
``terrafollow plan`` at each of ``--tolerances`` and flown in AUTO (``terrafollow.analysis.modes``):
AGL error, minimum AGL, flight time, energy, waypoints; ``--speed`` is the speed of every mode.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from terrafollow.analysis.experiments import (
    adjustment_experiment,
    adjustment_markdown,
    look_ahead_experiment,
    look_ahead_markdown,
    write_rows_csv,
)
from terrafollow.analysis.figures import comparison_figure
from terrafollow.analysis.metrics import ground_contacts
from terrafollow.cli._options import add_flight_arguments, open_flight
from terrafollow.errors import ConfigurationError
from terrafollow.sim.simulator import simulate


def _distances(text: str) -> np.ndarray:
    """'2:20:2' (start:stop:step, stop included) or '0,2,4' -> distances in m."""
    try:
        if ":" in text:
            start, stop, step = (float(x) for x in text.split(":"))
            if step <= 0:
                raise ValueError
            return np.round(np.arange(start, stop + step / 2, step), 9)
        return np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP:STEP or a comma list of metres, got {text!r}") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="reproduce the paper's tables (look-ahead sweep, with/without adjustment)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    for name, helptext in (("look-ahead", "Tables 1/3: error for each look-ahead distance"),
                           ("adjustment", "Tables 2/4: distance, time, energy with and without adjustment")):
        q = kinds.add_parser(name, help=helptext)
        add_flight_arguments(q)
        q.add_argument("--out", type=Path, default=Path(f"out/experiment-{name}"), help="output folder (%(default)s)")
        q.add_argument("--no-report", action="store_true", help="skip the HTML report")
        if name == "look-ahead":
            q.add_argument("--distances", type=_distances, default=_distances("0:20:2"), metavar="SPEC",
                           help="look-ahead distances, m: START:STOP:STEP or a comma list (0:20:2)")
        q.set_defaults(func=run)
    from terrafollow.analysis.modes import CONTROLLERS

    q = kinds.add_parser("modes", help="real-time following vs pre-planned AUTO missions at several tolerances")
    add_flight_arguments(q)
    q.set_defaults(speed=10.0)
    q.add_argument("--out", type=Path, default=Path("out/experiment-modes"), help="output folder (%(default)s)")
    q.add_argument("--tolerances", type=_distances, default=_distances("2,5,10"), metavar="SPEC",
                   help="plan tolerances, m: a comma list or START:STOP:STEP (2,5,10)")
    q.add_argument("--controllers", default="paper", metavar="NAMES",
                   help=f"real-time controllers, comma-separated, of: {', '.join(CONTROLLERS)} (%(default)s)")
    q.set_defaults(func=run_modes)


def run(args: argparse.Namespace) -> int:
    terrain, setup = open_flight(args)
    mission, agl, params, vehicle = setup.mission, setup.agl_m, setup.params, setup.vehicle
    with terrain:
        progress = sys.stderr.isatty()
        args.out.mkdir(parents=True, exist_ok=True)
        print(f"mission {mission.path}: {mission.length_m:.0f} m, wanted AGL {agl:g} m")
        if args.experiment == "look-ahead":
            if np.any(args.distances < 0):
                raise ConfigurationError("look-ahead distances must be >= 0 m")
            rows = look_ahead_experiment(terrain, mission, args.distances, params, vehicle, seed=args.seed,
                                         progress=progress)
            table = look_ahead_markdown(rows)
            best = min((r for r in rows if r.completed), key=lambda r: r.error_std_m, default=None)
            csv_path = write_rows_csv(rows, args.out / "look_ahead.csv")
            tail = (f"lowest error std: look-ahead {best.look_ahead_m:g} m ({best.error_std_m:.3f} m)"
                    if best else "no run completed")
            if best is not None and not args.no_report:
                looks = {best.look_ahead_m: "lowest error std", float(params.look_ahead_m): "--look-ahead"}
                flights = []
                for look, why in looks.items():
                    p = replace(params, look_ahead_m=look)
                    flights.append((f"look-ahead {look:g} m ({why})", p,
                                    simulate(terrain, mission, p, vehicle, seed=args.seed, progress=progress)))
                _report(args, terrain, setup, flights)
        else:
            exp = adjustment_experiment(terrain, mission, params, vehicle, seed=args.seed, progress=progress)
            table = adjustment_markdown(exp.rows)
            csv_path = write_rows_csv(exp.rows, args.out / "adjustment.csv")
            contacts = ground_contacts(exp.without.log)
            fig = comparison_figure(exp.with_.log, exp.without.log, agl)
            fig.savefig(args.out / "comparison.png")
            if not args.no_report:
                _report(args, terrain, setup, [("with adjustment", params, exp.with_),
                                               ("without adjustment", params, exp.without)])
            tail = (f"without adjustment the vehicle would hit the ground {len(contacts)} time(s), first at "
                    f"{contacts[0].distance_m:.0f} m along the route ({contacts[0].lat_deg:.6f}, {contacts[0].lon_deg:.6f})"
                    if contacts else "without adjustment the vehicle never goes below the ground")
    (args.out / "table.md").write_text(table + "\n")
    print(table)
    print(tail)
    print(f"written: {csv_path}, {args.out / 'table.md'}")
    return 0


def _report(args: argparse.Namespace, terrain, setup, flights: list) -> None:
    """Write report.html of ``flights``: (label, ControllerParams, SimulationResult) each."""
    from terrafollow.report import simulated_run, write_report

    runs = [simulated_run(label, result, terrain, setup.mission, params, setup.vehicle, crs=args.dem_crs,
                          vertical_datum=args.vertical_datum) for label, params, result in flights]
    print(f"report: {write_report(runs, args.out / 'report.html', terrain=terrain)}")


def run_modes(args: argparse.Namespace) -> int:
    from terrafollow.analysis.modes import CONTROLLERS, modes_experiment, modes_markdown

    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise ConfigurationError(f"--controllers: unknown {unknown}; known: {', '.join(CONTROLLERS)}")
    if np.any(args.tolerances <= 0):
        raise ConfigurationError("--tolerances must be > 0 m")
    terrain, setup = open_flight(args)
    with terrain:
        args.out.mkdir(parents=True, exist_ok=True)
        mission, agl = setup.mission, setup.agl_m
        print(f"mission {mission.path}: {mission.length_m:.0f} m, wanted AGL {agl:g} m, {args.speed:g} m/s")
        rows = modes_experiment(terrain, mission, agl, args.speed, setup.vehicle,
                                controllers=[CONTROLLERS[n] for n in names], tolerances_m=args.tolerances,
                                workdir=args.out, seed=args.seed)
    table = modes_markdown(rows)
    (args.out / "table.md").write_text(table + "\n")
    csv_path = write_rows_csv(rows, args.out / "modes.csv")
    print(table)
    print(f"written: {csv_path}, {args.out / 'table.md'}, planned missions plan-<tolerance>m.plan")
    return 0
