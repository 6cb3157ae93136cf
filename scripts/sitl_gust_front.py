"""A gust front on real ArduCopter SITL, and the same flight in the simulator (issue 22, item 4).

`terrafollow fly` flies the Calicanto slope (944 m north, up to 35 %) in still air; at fly log row ``--at-row``
a second ground-station connection sets SIM_WIND_SPD (PARAM_SET, as tests/test_sitl_faults.py sets a fault),
SIM_WIND_DIR having been set before take-off. The truth is SITL's DataFlash ``SIM`` against the DEM at each
fly row (``replay.truth``) over the mission leg. Beside it ``simulate --gust-front T,SPEED,FROM`` at the log
time T of that row, with fly's controller options and ``--steering leg`` on ``--vehicle`` (default
``arducopter-sitl``, SITL's own drag: at the lean limit the crawl's ground speed is the difference of two near
numbers, and the assumed ``arducopter`` profile fly plans with flies it 0.95 m/s where SITL flies 1.25). Prints one JSON line per flight. The SITL flight holds ``/tmp/terrafollow-sitl.lock`` (flock), as every
SITL flight on the shared machine does; the simulation runs after it lets go.

    .venv/bin/python scripts/sitl_gust_front.py --speed 9 --from 0 --out out/gust_head9
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import io
import json
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
DEM = DATA / "dem" / "N39W001.hgt"
MISSION = DATA / "sitl" / "calicanto_slope_paper_L8" / "calicanto_slope.kml"
AGL_M = 40.0
SITL_LOCK = "/tmp/terrafollow-sitl.lock"


def fly(out: Path, speed_mps: float, from_deg: float, at_row: int, controller: list[str], speedup: float) -> dict:
    """The SITL flight with the front at ``at_row``: exit code, its last line, and the true figures."""
    import numpy as np

    from terrafollow.analysis.metrics import flight_metrics
    from terrafollow.replay.closedloop import mission_leg, read_flight_log
    from terrafollow.replay.truth import fly_truth
    from terrafollow.sim.log import FlightLog
    from terrafollow.sitl import ParamInFlight, fly_on_sitl
    from terrafollow.terrain import Terrain

    front = ParamInFlight(out / "fly.csv", at_row, "SIM_WIND_SPD", speed_mps)
    params = {"SIM_WIND_SPD": 0.0, "SIM_WIND_DIR": from_deg, "SIM_WIND_T": 1}
    flight = fly_on_sitl([DEM], MISSION, out, ["--agl", f"{AGL_M:g}", *controller, "--no-report"], speedup=speedup,
                         params=params, during=front, timeout_s=1200.0)
    with Terrain.open([str(DEM)]) as terrain:
        truth = fly_truth(flight.log, flight.dataflash, flight.tlog, terrain)
    leg = mission_leg(flight.log)
    row = front.set_row
    true = flight_metrics(truth.rows(leg).log(read_flight_log(flight.log)), AGL_M)
    lines = [ln for ln in flight.output.splitlines() if ln.startswith(("SAFETY STOP", "terrafollow fly: exit"))]
    return {"exit_code": flight.exit_code, "printed": lines, "front_row": row,
            "front_t_s": float(FlightLog.read_csv(flight.log).t_s[row]),
            "wall_s": round(flight.wall_s, 1), "clock_rate": flight.clock_rate,
            "min_true_agl_m": float(np.nanmin(truth.agl_m)),  # the stop's hold too
            "min_true_agl_after_front_m": float(np.nanmin(truth.agl_m[row:])), **_figures(true)}


def _figures(m) -> dict:
    """The fidelity figures of a flight's metrics."""
    return {k: getattr(m, k) for k in ("agl_error_std_m", "agl_error_abs_p99_m", "min_agl_m", "flight_time_s",
                                       "horizontal_distance_m")}


def simulate(out: Path, at_s: float, speed_mps: float, from_deg: float, controller: list[str], vehicle: str,
             max_time_s: float | None) -> dict:
    """``simulate --gust-front`` with the flight's options, for ``max_time_s`` if given: the model's figures."""
    from terrafollow.analysis.metrics import flight_metrics
    from terrafollow.cli.main import main
    from terrafollow.sim.log import FlightLog

    with contextlib.redirect_stdout(io.StringIO()):   # its metrics are in the JSON line
        code = main(["simulate", "--dem", str(DEM), "--mission", str(MISSION), "--agl", f"{AGL_M:g}", *controller,
                     "--steering", "leg", "--vehicle", vehicle, "--gust-front", f"{at_s:g},{speed_mps:g},{from_deg:g}",
                     *([] if max_time_s is None else ["--max-time", f"{max_time_s:.1f}"]),
                     "--no-figures", "--no-report", "--out", str(out)])
    return {"exit_code": code, **_figures(flight_metrics(FlightLog.read_csv(out / "log.csv"), AGL_M))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, required=True, help="SIM_WIND_SPD set at the front, m/s")
    ap.add_argument("--from", dest="from_deg", type=float, required=True, help="SIM_WIND_DIR, deg (the route runs north)")
    ap.add_argument("--at-row", type=int, default=250, help="fly log row of the front (0.2 s each; %(default)s)")
    ap.add_argument("--controller", choices=("preview", "pd"), default="preview")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--vehicle", default="arducopter-sitl", help="the model's vehicle profile (%(default)s)")
    ap.add_argument("--no-model", action="store_true", help="fly SITL only")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    controller = ["--controller", "preview"] if args.controller == "preview" else ["--controller", "paper",
                                                                                 "--look-ahead", "8"]
    with open(SITL_LOCK, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # one SITL flight at a time machine-wide
        flown = fly(args.out / "sitl", args.speed, args.from_deg, args.at_row, controller, args.speedup)
    result = {"speed_mps": args.speed, "from_deg": args.from_deg, "controller": args.controller, "sitl": flown}
    if not args.no_model:
        # the simulator has no supervision: a flight fly stopped is compared over the time it flew
        stopped = flown["exit_code"] != 0
        result["model"] = simulate(args.out / "model", flown["front_t_s"], args.speed, args.from_deg, controller,
                                   args.vehicle, flown["flight_time_s"] if stopped else None)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
