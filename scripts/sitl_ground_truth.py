"""Fly routes on real ArduCopter SITL with `terrafollow fly` and set the model beside each flight.

    .venv/bin/python scripts/sitl_ground_truth.py --out out/sitl [--routes mulhacen,calicanto,...]
        [--controller preview] [--repeats 1] [--speedup 5] [--fly-args "--look-ahead 8"]
        [--sitl-params SIM_WIND_SPD=10,SIM_WIND_DIR=0,SIM_WIND_T=1] [--fly-args "--wind 10,0"]
        [--sitl-params SIM_BARO_RND=0.4,SIM_BAR2_RND=0.4] [--gnss-wander 1.7,60,1]

For each flight: the mission leg's figures in the flight log (the controller's view), in SITL's truth
(DataFlash SIM against the DEM) and the autopilot's altitude-estimate error (POS - SIM); `check`'s
predicted flight time; and the model re-flying it (`replay --closed-loop`'s comparison, with the
settings fly.json recorded) with the fidelity bounds of docs/vehicle-model.md: AGL error std and
p99 within 20 %, minimum AGL within 2 m, flight time within 10 %. Writes one JSON per flight and a
markdown table (table.md) under --out; the SITL folders (DataFlash logs) are kept. ``--sitl-params``
sets SITL parameters (SIM_WIND_SPD, SIM_WIND_DIR, SIM_WIND_TURB, SIM_WIND_T: the wind SITL flies in);
``--fly-args "--wind SPEED,FROM"`` tells fly and check that wind (docs/wind.md). Each flight's ``sensing``
figures are the autopilot's estimate as fly read it against SIM (``replay.sensing``: altitude lag, noise and its
correlation time, horizontal error); ``--gnss-wander`` gives SITL's GNSS receiver a horizontal error, which this
build cannot (``terrafollow.sitl.GnssWander``; docs/vehicle-model.md, "Real sensors, measured").
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import asdict
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
ROUTES = {
    "mulhacen": (("N37W004.hgt", "N36W004.hgt"), "missions/mulhacen_mountain.kml"),
    "calicanto": (("N39W001.hgt",), "missions/calicanto_rural.kml"),
    "bigtujunga": (("srtm_bigtujunga30m_utm11.tif",), "missions/bigtujunga_steep.kml"),
    "slope": (("N39W001.hgt",), "sitl/calicanto_slope_paper_L8/calicanto_slope.kml"),
}
BELOW_START = {"bigtujunga"}
"""Routes that descend below their start: SITL's world is flat at home, so they fly over the DEM exported
as SITL's terrain (``export-terrain --spacing WORLD_SPACING_M``), which its simulated ground follows."""
WORLD_SPACING_M = 10
AGL_M = 40.0


def fly_route(name: str, out: Path, controller: str, speedup: float, fly_args: list[str],
              fly_only: list[str] = (), sitl_params: dict[str, float] | None = None, model: bool = True,
              gnss=None) -> dict:
    from terrafollow.analysis.metrics import flight_metrics
    from terrafollow.replay.closedloop import mission_leg, read_flight_log
    from terrafollow.mission import load_mission
    from terrafollow.replay.sensing import sensing_error
    from terrafollow.replay.truth import EstimateError, flight_boot_s, fly_truth
    from terrafollow.sitl import fly_on_sitl
    from terrafollow.terrain import Terrain

    dems, route = ROUTES[name]
    dem = [DATA / "dem" / d for d in dems]
    mission = DATA / route
    options = ["--agl", f"{AGL_M:g}", "--controller", controller, *fly_args]
    planned = _planned_time_s(dem, mission, options)
    terrain_dir, params = None, dict(sitl_params or {})
    if name in BELOW_START:
        terrain_dir, world = _world(dem, mission, out / "terrain")
        params.update(world)
    if gnss is not None:
        params.update(gnss.boot_params(float(load_mission(mission).lat_deg[0])))
    flight = fly_on_sitl(dem, mission, out, [*options, *fly_only, "--no-report"], speedup=speedup,
                         terrain_dir=terrain_dir, params=params, timeout_s=7200.0,
                         during=gnss.during if gnss is not None else None)
    result: dict = {"route": name, "controller": controller, "speedup": speedup, "fly_args": [*fly_args, *fly_only],
                    "sitl_params": sitl_params or {}, "gnss_wander": asdict(gnss) if gnss is not None else None,
                    "exit_code": flight.exit_code, "wall_s": flight.wall_s, "check_time_s": planned,
                    "dataflash": str(flight.dataflash)}
    if flight.exit_code != 0:
        result["output"] = flight.output[-2000:]
        return result
    settings = json.loads(flight.settings.read_text())
    flown = read_flight_log(flight.log)
    leg = mission_leg(flight.log)
    with Terrain.open([str(d) for d in dem]) as terrain:
        truth = fly_truth(flight.log, flight.dataflash, flight.tlog, terrain).rows(leg)
    result.update(logged=asdict(flight_metrics(flown, AGL_M)), true=asdict(flight_metrics(truth.log(flown), AGL_M)),
                  estimate=asdict(EstimateError.of(truth)),
                  sensing=asdict(sensing_error(flown, truth, flight_boot_s(flight.log, flight.tlog)[leg])), model=asdict(_model(flight, out)) if model else None,
                  vehicle_assumed=settings["vehicle_assumed"], speed_mps=settings["speed_mps"],
                  sensing_lag_s_measured=settings.get("sensing_lag_s_measured"))
    return result


def _world(dem, mission, folder: Path) -> tuple[Path, dict]:
    """The DEM as SITL's terrain along the route, and the parameters that make SITL's ground follow it."""
    from terrafollow.cli.main import main

    code = main(["export-terrain", "--dem", *map(str, dem), "--vertical-datum", "egm96",  # the routes' DEMs are SRTM's
                 "--spacing", str(WORLD_SPACING_M), "--mission", str(mission), "--out", str(folder)])
    if code != 0:
        raise SystemExit(f"export-terrain failed for {mission} (exit {code})")
    return folder, {"TERRAIN_ENABLE": 1, "TERRAIN_SPACING": WORLD_SPACING_M}


def _model(flight, out: Path):
    """`terrafollow replay LOG --closed-loop` (the settings fly.json recorded): the model's mission-leg metrics."""
    from terrafollow.analysis.metrics import flight_metrics
    from terrafollow.cli.main import main
    from terrafollow.sim.log import FlightLog

    main(["replay", str(flight.log), "--closed-loop", "--out", str(out / "replay")])
    return flight_metrics(FlightLog.read_csv(out / "replay" / "replay_simulated.csv"), AGL_M)


def _planned_time_s(dem, mission, options: list[str]) -> float | None:
    """`terrafollow check`'s planned flight time (the preview's plan), None for the paper controller."""
    import contextlib
    import io

    from terrafollow.cli.main import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(["check", "--dem", *map(str, dem), "--mission", str(mission), *options])
    text = buf.getvalue()
    return float(text.split("planned flight time ")[1].split(" s")[0]) if "planned flight time " in text else None


def table(rows: list[dict]) -> str:
    head = ("| route | controller | exit | check time | flown time | model time | logged std | true std | model std "
            "| logged p99 | true p99 | model p99 | true min AGL | model min AGL | estimate std | stop flown / model |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if r["exit_code"] != 0:
            lines.append(f"| {r['route']} | {r['controller']} | {r['exit_code']} |" + " |" * 13)
            continue
        lg, tr, es = r["logged"], r["true"], r["estimate"]
        md = r["model"] or {k: float("nan") for k in lg}
        check = f"{r['check_time_s']:.1f} s" if r["check_time_s"] else "-"
        lines.append(
            f"| {r['route']} | {r['controller']} | 0 | {check} | {lg['flight_time_s']:.1f} s | {md['flight_time_s']:.1f} s "
            f"| {lg['agl_error_std_m']:.3f} | {tr['agl_error_std_m']:.3f} | {md['agl_error_std_m']:.3f} "
            f"| {lg['agl_error_abs_p99_m']:.2f} | {tr['agl_error_abs_p99_m']:.2f} | {md['agl_error_abs_p99_m']:.2f} "
            f"| {tr['min_agl_m']:.1f} | {md['min_agl_m']:.1f} | {es['std_m']:.3f} "
            f"| {lg['horizontal_stop_time_s']:.1f} / {md['horizontal_stop_time_s']:.1f} s |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/sitl"))
    p.add_argument("--routes", default="slope", help=f"comma-separated among {', '.join(ROUTES)}")
    p.add_argument("--controller", default="preview", choices=("paper", "preview"))
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--speedup", type=float, default=5.0)
    p.add_argument("--fly-args", default="", help="more fly options, one string (check gets them too)")
    p.add_argument("--fly-only-args", default="", help="fly options check does not take (--telemetry-rate ...)")
    p.add_argument("--sitl-params", default="", metavar="NAME=VALUE,...",
                   help="SITL parameters, e.g. SIM_WIND_SPD=10,SIM_WIND_DIR=0,SIM_WIND_T=1")
    p.add_argument("--gnss-wander", metavar="STD_M,TC_S,SEED",
                   help="a GNSS receiver's horizontal error, set as SIM_GPS1_GLTCH_X/Y in flight (terrafollow.sitl.GnssWander; "
                        "the repeats take seeds SEED, SEED+1, ...)")
    p.add_argument("--tag", default="", help="appended to each flight's folder name (e.g. the wind)")
    p.add_argument("--no-model", action="store_true", help="skip the model's re-flight (replay --closed-loop)")
    args = p.parse_args(argv)
    from terrafollow.cli.emulate import parse_params
    from terrafollow.sitl import GnssWander

    sitl_params = parse_params([args.sitl_params]) if args.sitl_params else None
    wander = [float(x) for x in args.gnss_wander.split(",")] if args.gnss_wander else None
    rows = []
    for name in args.routes.split(","):
        for k in range(args.repeats):
            folder = args.out / f"{name}-{args.controller}{args.tag}-{k}"
            gnss = GnssWander(wander[0], wander[1], seed=int(wander[2]) + k) if wander else None
            row = fly_route(name, folder, args.controller, args.speedup, shlex.split(args.fly_args),
                            shlex.split(args.fly_only_args), sitl_params, model=not args.no_model, gnss=gnss)
            (folder / "figures.json").write_text(json.dumps(row, indent=1, default=float))
            rows.append(row)
            print(table([row]).splitlines()[-1], flush=True)
    (args.out / "table.md").write_text(table(rows) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
