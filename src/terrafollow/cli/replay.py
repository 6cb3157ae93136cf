"""``terrafollow replay LOG``: how well the vehicle model predicts a real flight, open and closed loop; for a
SITL flight also its figures in the truth (SIM) beside the controller's view and the estimate's error."""

from __future__ import annotations

import argparse
from pathlib import Path

from terrafollow.cli._options import add_controller_arguments, add_mission_arguments, add_vehicle_arguments, open_flight
from terrafollow.cli.common import add_dem_arguments
from terrafollow.errors import ConfigurationError


def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a real flight's setpoints on the vehicle model; --closed-loop re-flies it",
                       description="Open loop: the setpoints the autopilot received, at their times, from the logged "
                                   "state, over sliding windows; RMS drift of position and velocity per axis. "
                                   "Closed loop (--closed-loop --dem --mission ...): the mission re-flown in "
                                   "simulation with the flight's start state and command latency, both flights' "
                                   "figures side by side. A SITL flight (DataFlash SIM) also gets its mission leg's "
                                   "AGL figures three ways: the controller's view, the truth, the autopilot's "
                                   "altitude estimate error (needs the DEM: --dem or LOG.json).")
    p.add_argument("log", type=Path, metavar="LOG",
                   help="a terrafollow fly CSV (its .tlog and DataFlash log, autopilot/ or sitl/logs/*.BIN, are found beside it), "
                        "a .tlog, or a DataFlash .bin")
    p.add_argument("--tlog", type=Path, help="the flight's MAVLink .tlog (default: beside LOG)")
    p.add_argument("--dataflash", type=Path, metavar="BIN|DIR",
                   help="the autopilot's DataFlash log: .bin, or a folder of per-message CSVs (default: autopilot/ beside LOG)")
    p.add_argument("--window", type=float, default=20.0, metavar="S", help="drift window, s (%(default)s)")
    p.add_argument("--closed-loop", action="store_true",
                   help="also re-fly the mission in simulation, with the settings `fly` wrote beside LOG (LOG.json), "
                        "or with --dem, --mission and the controller options given")
    p.add_argument("--restart-at", type=float, metavar="M", dest="restart_m",
                   help="--closed-loop: the recorded flight up to M m along its track, the model from its state "
                        "there (how often a threshold system takes the recorded course: try several M)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write the drift figure (and closed-loop logs) here")
    add_dem_arguments(p)
    add_mission_arguments(p)
    add_controller_arguments(p)
    add_vehicle_arguments(p)
    p.set_defaults(func=run, vehicle="arducopter-sitl")


def record_sources(log: Path, tlog: Path | None, dataflash: Path | None) -> tuple[Path | None, Path | None, Path | None]:
    """(fly CSV, .tlog, DataFlash) for LOG: a fly CSV finds its .tlog and DataFlash log beside it."""
    from terrafollow.replay.records import logs_beside

    if not log.exists():
        raise ConfigurationError(f"{log}: no such file")
    suffix = log.suffix.lower()
    csv_log = log if suffix == ".csv" else None
    tlog = tlog or (log if suffix == ".tlog" else None)
    dataflash = dataflash or (log if suffix == ".bin" else None)
    if csv_log is not None:
        beside = logs_beside(log)
        tlog, dataflash = tlog or beside[0], dataflash or beside[1]
    return csv_log, tlog, dataflash


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from terrafollow.cli._options import vehicle_params
    from terrafollow.replay import closed_loop, open_loop_drift, read_flight_log, read_record

    if args.restart_m is not None and not args.closed_loop:
        raise ConfigurationError("--restart-at needs --closed-loop")
    csv_log, tlog, dataflash = record_sources(args.log, args.tlog, args.dataflash)
    record = read_record(tlog, dataflash)
    vehicle = vehicle_params(args)
    drift = open_loop_drift(record, vehicle, args.window)
    print(f"replay of {record.source}: {record.cmd_t_s.size} setpoints over {record.cmd_t_s[-1] - record.cmd_t_s[0]:.0f} s")
    if record.up_datum != "AMSL":
        print(f"note: altitudes are above {record.up_datum}")
    print(f"open loop, worst {args.window:g} s window: horizontal position RMS {drift.worst_horizontal_m:.2f} m, "
          f"altitude RMS {drift.worst_altitude_m:.2f} m; median window {np.median(drift.horizontal_rms_m):.2f} m / "
          f"{np.median(drift.altitude_rms_m):.2f} m")
    worst_v = drift.velocity_rms_mps.max(axis=0)
    print(f"  velocity RMS, worst window: east {worst_v[0]:.2f}, north {worst_v[1]:.2f}, up {worst_v[2]:.2f} m/s")
    if args.out is not None:
        from terrafollow.replay.figure import drift_figure

        print(f"figure: {drift_figure(drift, args.out / 'replay_drift.png')}")
    if csv_log is not None and dataflash is not None:
        _print_truth(args, csv_log, tlog, dataflash)
    if args.closed_loop:
        if csv_log is None:
            raise ConfigurationError("--closed-loop needs LOG to be the terrafollow fly CSV")
        flown_vehicle, start, wind = None, None, None
        model = vehicle
        if args.mission is None:
            settings = _flight_settings(args, csv_log)
            model = _as_flown(vehicle, settings)
            flown_vehicle, wind = _recorded_vehicle_and_wind(settings, csv_log.with_suffix(".json"))
            start = settings.get("start_alt_amsl_m")
        terrain, setup = open_flight(args, flown_vehicle or model, start)
        with terrain:
            result = closed_loop(terrain, setup.mission, setup.params, model, read_flight_log(csv_log), record,
                                 restart_m=args.restart_m, controller_vehicle=setup.vehicle, wind=wind)
        print("closed loop (mission leg" + ("" if args.restart_m is None else f", model from {args.restart_m:g} m") + "):")
        print(result.table())
        if args.out is not None:
            result.simulated.write_csv(args.out / "replay_simulated.csv")
    return 0


def _print_truth(args: argparse.Namespace, csv_log: Path, tlog: Path | None, dataflash: Path) -> None:
    """The mission leg's AGL figures in the controller's view, in the truth, and the estimate's error; one
    line where the DataFlash log has no truth (a real vehicle) or the DEM or wanted AGL is not known."""
    from terrafollow.analysis.metrics import flight_metrics
    from terrafollow.cli.common import open_from_args
    from terrafollow.replay.closedloop import mission_leg, read_flight_log
    from terrafollow.replay.truth import EstimateError, NoTruthError, fly_truth

    settings = _read_settings(csv_log)
    dem = args.dem or (settings or {}).get("dem")
    agl = args.agl if args.agl is not None else (settings or {}).get("target_agl_m")
    if dem is None or agl is None:
        print(f"truth: give --dem and --agl (no {csv_log.with_suffix('.json').name} beside {csv_log.name}) "
              "to judge the flight against SIM")
        return
    with open_from_args(dem, args.dem_crs or (settings or {}).get("dem_crs"),
                        args.vertical_datum or (settings or {}).get("vertical_datum")) as terrain:
        try:
            truth = fly_truth(csv_log, dataflash, tlog, terrain)
        except NoTruthError as exc:
            print(f"truth: none ({exc})")
            return
    flown = read_flight_log(csv_log)
    truth = truth.rows(mission_leg(csv_log))
    views = (("controller's view (estimate over DEM)", flight_metrics(flown, agl)),
             ("truth (SIM over DEM)", flight_metrics(truth.log(flown), agl)))
    print(f"mission leg, AGL error against {agl:g} m:{'mean':>9s} {'std':>6s} {'p99|e|':>7s} {'max|e|':>7s} "
          f"{'min AGL':>8s}  m")
    for name, m in views:
        print(f"  {name:38s} {m.agl_error_mean_m:+6.3f} {m.agl_error_std_m:6.3f} {m.agl_error_abs_p99_m:7.3f} "
              f"{m.agl_error_abs_max_m:7.3f} {m.min_agl_m:8.2f}")
    est = EstimateError.of(truth)
    print(f"  autopilot's altitude estimate - truth (POS - SIM): mean {est.mean_m:+.3f} m, std {est.std_m:.3f} m, "
          f"max |e| {est.max_abs_m:.3f} m")


def _read_settings(csv_log: Path) -> dict | None:
    """The settings `fly` wrote beside its log (LOG.json), or None for an older log without them."""
    import json

    path = csv_log.with_suffix(".json")
    if not path.exists():
        return None
    try:
        settings = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigurationError(f"{path}: not the flight settings `fly` writes ({exc})") from None
    if not isinstance(settings, dict):
        raise ConfigurationError(f"{path}: not the flight settings `fly` writes (not a JSON object)")
    return settings


def _as_flown(vehicle, settings: dict):
    """The model ``vehicle`` with the autopilot limits the flight had (fly.json's ``vehicle``, read from the
    autopilot's parameters); its sensors stay the model's (``--vehicle``: SITL's ideal ones by default)."""
    from dataclasses import replace

    from terrafollow.link.autopilot import AUTOPILOT_FIELDS

    flown = settings.get("vehicle") or {}
    return replace(vehicle, **{name: flown[name] for name in AUTOPILOT_FIELDS if name in flown})


def _recorded_vehicle_and_wind(settings: dict, path: Path):
    """The vehicle the flight's controller was built with and the wind it was told (None where not recorded)."""
    from terrafollow.vehicle import VehicleParams
    from terrafollow.vehicle.wind import Wind

    try:
        vehicle = VehicleParams(**settings["vehicle"]) if settings.get("vehicle") else None
        wind = Wind.from_dict(settings["wind"]) if settings.get("wind") else None
    except (TypeError, ConfigurationError) as exc:
        raise ConfigurationError(f"{path}: its recorded vehicle or wind is not one this version reads ({exc})") from None
    return vehicle, wind


def _flight_settings(args: argparse.Namespace, csv_log: Path) -> dict:
    """Take mission, DEM, wanted AGL and the controller as built from the settings `fly` wrote beside its
    log; returns them."""
    settings = _read_settings(csv_log)
    path = csv_log.with_suffix(".json")
    if settings is None:
        raise ConfigurationError(f"--closed-loop: no {path.name} beside {csv_log} (older fly logs): give --mission, "
                                 "--dem and the controller options the flight used")
    try:
        args.mission, args.dem, args.agl = settings["mission"], args.dem or settings["dem"], settings["target_agl_m"]
        args.dem_crs = args.dem_crs or settings.get("dem_crs")
        args.vertical_datum = args.vertical_datum or settings.get("vertical_datum")
        best = settings["best"]
        args.controller, args.controller_params = settings["controller"], path
        args.speed, args.max_v_ver = best["max_v_hor_mps"], best["max_v_ver_mps"]
        args.acceptance_radius, args.steering = best["acceptance_radius_m"], best.get("steering", args.steering)
    except (KeyError, TypeError) as exc:
        raise ConfigurationError(f"{path}: not the flight settings `fly` writes ({exc})") from None
    return settings
