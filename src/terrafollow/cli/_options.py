"""Command-line options shared by the commands that fly a mission (simulate, experiment, demo, tune, fly)."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

from terrafollow.cli.common import add_dem_arguments, open_dem, uses_builtin_dem
from terrafollow.control import CONTROLLERS, ControllerParams, ControllerSpec, controller_params as make_params
from terrafollow.errors import ConfigurationError
from terrafollow.vehicle import DEFAULT_PROFILE, PROFILES, VehicleParams, vehicle_profile

if TYPE_CHECKING:
    from terrafollow.control.configuration import FlightConfiguration
    from terrafollow.mission import Mission
    from terrafollow.terrain import Terrain
    from terrafollow.vehicle.wind import Wind

DEFAULT_AGL_M = 40.0


def add_mission_arguments(parser: argparse.ArgumentParser, required: bool = False) -> None:
    parser.add_argument("--mission", metavar="PATH", required=required,
                        help="mission file: .plan, .waypoints/.txt (QGC WPL 110), .kml/.kmz, .gpx or .csv"
                             + ("" if required else " (default: the built-in Jacksboro route, with the built-in DEM)"))


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    from terrafollow.control.preview import PreviewParams

    d, q = ControllerParams(), PreviewParams()
    g = parser.add_argument_group("controller (defaults: the paper's)")
    g.add_argument("--controller", choices=CONTROLLERS, default="paper",
                   help="'paper': PD on the ground at one look-ahead point with the horizontal stop rule (Wubben et al. "
                        "2022); 'preview': plans height and speed over the DEM ahead (docs/controller.md) (%(default)s)")
    g.add_argument("--controller-params", type=Path, metavar="C.json",
                   help="the controller's parameters as a JSON object of its fields (e.g. the \"best\" of "
                        "`tune auto --out`'s autotune.json); the options below override it")
    g.add_argument("--agl", type=float, metavar="M",
                   help=f"wanted height above ground, m (default: the mission's terrain-relative altitude, else {DEFAULT_AGL_M:g})")
    g.add_argument("--max-v-ver", type=float, default=d.max_v_ver_mps, metavar="MPS", help="vertical speed limit, m/s (%(default)s)")
    g.add_argument("--speed", type=float, default=d.max_v_hor_mps, metavar="MPS", help="horizontal speed, m/s (%(default)s)")
    g.add_argument("--acceptance-radius", type=float, default=d.acceptance_radius_m, metavar="M",
                   help="waypoint acceptance radius, m (%(default)s)")
    g.add_argument("--steering", choices=("waypoint", "leg"),
                   help="'waypoint': toward the waypoint (paper eq. 5); 'leg': along the leg with cross-track correction "
                        f"(default: {d.steering!r} for the paper's controller, {q.steering!r} for the preview)")
    g.add_argument("--look-ahead", type=float, metavar="M", help=f"paper: look-ahead distance, m ({d.look_ahead_m:g})")
    g.add_argument("--kp", type=float, help=f"paper: proportional gain, (m/s)/m ({d.kp:g})")
    g.add_argument("--kd", type=float, help=f"paper: derivative gain, (m/s)/(m/s) ({d.kd:g})")
    g.add_argument("--smoothing", type=float, metavar="M",
                   help=f"preview: length over which the wanted height is averaged, m ({q.smoothing_m:g})")
    g.add_argument("--floor-fraction", type=float, metavar="F",
                   help=f"preview: never plan below the ground plus this share of the wanted AGL ({q.floor_fraction:g})")
    g.add_argument("--climb-fraction", type=float, metavar="F",
                   help=f"preview: share of --max-v-ver the plan may demand ({q.climb_fraction:g})")
    g.add_argument("--feedback-gain", type=float, metavar="PER_S",
                   help=f"preview: feedback on the height error, (m/s)/m ({q.kp:g})")
    g.add_argument("--surface", choices=("canopy", "ground"),
                   help="preview: correct the plan online with a downward rangefinder (control.fusion) and hold the AGL "
                        "above this surface: 'canopy' the first return (tree tops, roofs), 'ground' the map, with the "
                        "first return as an obstacle (default: no fusion)")


_PAPER_ONLY = {"look_ahead": "look_ahead_m", "kp": "kp", "kd": "kd"}
_PREVIEW_ONLY = {"smoothing": "smoothing_m", "floor_fraction": "floor_fraction", "climb_fraction": "climb_fraction",
                 "feedback_gain": "kp", "surface": "fusion"}


def load_controller_values(path: Path | None, controller: str) -> dict:
    """Fields of ``controller``'s parameters from a JSON object (``--controller-params``); None: none."""
    if path is None:
        return {}
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigurationError(f"{path}: cannot read controller parameters: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigurationError(f"{path}: line {exc.lineno}: not JSON: {exc.msg}") from None
    if isinstance(data, dict) and isinstance(data.get("best"), dict):
        if data.get("controller", "paper") != controller:
            raise ConfigurationError(f"{path}: parameters of the {data.get('controller', 'paper')} controller, "
                                     f"not of the {controller} controller")
        data = data["best"]
    known = {f.name for f in fields(type(make_params(controller)))}
    if not isinstance(data, dict) or set(data) - known:
        extra = sorted(set(data) - known) if isinstance(data, dict) else data
        raise ConfigurationError(f"{path}: not parameters of the {controller} controller: {extra!r}")
    if isinstance(data.get("fusion"), dict):  # fly.json's controller as flown, with its fusion
        from terrafollow.control.fusion import FusionParams

        try:
            data = {**data, "fusion": FusionParams.from_dict(data["fusion"])}
        except TypeError as exc:
            raise ConfigurationError(f"{path}: fusion: {exc}") from None
    if isinstance(data.get("wind"), dict):  # fly.json's preview as flown, with the wind it planned for
        from terrafollow.vehicle.wind import Wind

        try:
            data = {**data, "wind": Wind.from_dict(data["wind"])}
        except TypeError as exc:
            raise ConfigurationError(f"{path}: wind: {exc}") from None
    return data


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    d = VehicleParams()
    g = parser.add_argument_group("vehicle model (defaults: ArduCopter 4.7 quad, 3 kg, calibrated on SITL recordings)")
    g.add_argument("--vehicle", metavar="NAME|V.json",
                   help=f"vehicle profile: {', '.join(sorted(PROFILES))} (default {DEFAULT_PROFILE}: real sensors; "
                        "arducopter-sitl: SITL's ideal sensors), or a JSON from `terrafollow tune identify --out`; "
                        "the options below override it")
    g.add_argument("--angle-max", type=float, metavar="DEG", help=f"ANGLE_MAX lean limit, deg ({d.angle_max_deg:g})")
    g.add_argument("--accel-z", type=float, metavar="MPS2",
                   help=f"WPNAV_ACCEL_Z vertical acceleration, m/s^2 ({d.wpnav_accel_z_mps2:g})")
    g.add_argument("--gnss-noise", type=float, metavar="M", help=f"GNSS horizontal noise 1-sigma, m ({d.gnss_noise_m:g})")
    g.add_argument("--baro-noise", type=float, metavar="M", help=f"altitude noise 1-sigma, m ({d.baro_noise_m:g})")
    g.add_argument("--seed", type=int, default=0, help="sensor-noise seed (%(default)s)")


def add_wind_argument(parser: argparse.ArgumentParser, what: str = "flies in",
                      planned: str = "; the controller plans its speed for it, the gusts' mean drag included (docs/wind.md)") -> None:
    """``--wind SPEED,FROM_DEG[,TURB]``: the same option for every command that takes a wind."""
    parser.add_argument("--wind", metavar="SPEED,FROM_DEG[,TURB]", default=None,
                        help=f"{what} a wind of SPEED m/s blowing from FROM_DEG (0 north, 90 east), with TURB m/s "
                             f"1-sigma of turbulence (SITL's SIM_WIND_SPD/DIR/TURB){planned}; default still air")


def add_gust_front_argument(parser: argparse.ArgumentParser) -> None:
    """``--gust-front AT_S,SPEED,FROM_DEG``: the steady wind changing in flight (beside :func:`add_wind_argument`)."""
    parser.add_argument("--gust-front", metavar="AT_S,SPEED,FROM_DEG", default=None,
                        help="at AT_S s of the flight the steady wind becomes SPEED m/s blowing from FROM_DEG (a gust "
                             "front, as SIM_WIND_SPD/DIR set on SITL in flight; the turbulence goes on); the controller "
                             "plans for the wind before it (--wind, default still air): docs/wind.md")


def wind_from_args(args: argparse.Namespace) -> Wind | None:
    """The ``--wind`` given (:func:`add_wind_argument`) with the ``--gust-front``, if any
    (:func:`add_gust_front_argument`), None for still air or where the command has no such option."""
    from terrafollow.vehicle.wind import Wind, front_from_text, wind_from_text

    text, front = getattr(args, "wind", None), getattr(args, "gust_front", None)
    wind = None if text is None else wind_from_text(text)
    if front is None:
        return wind
    return replace(wind if wind is not None else Wind(0.0, 0.0), front=front_from_text(front))


def mission_from_args(args: argparse.Namespace, builtin_dem: bool) -> Mission:
    """The mission named by ``--mission``, or the built-in route when flying the built-in DEM."""
    from terrafollow.mission import load_mission
    from terrafollow.scenario import builtin_mission

    if args.mission:
        return load_mission(args.mission)
    if not builtin_dem:
        raise ConfigurationError("--mission is required with a --dem other than the built-in one")
    return builtin_mission()


def target_agl_m(args: argparse.Namespace, mission: Mission) -> float:
    """``--agl`` if given, else the mission's own terrain-relative altitude when all its waypoints agree."""
    from terrafollow.mission import AltitudeFrame

    if args.agl is not None:
        if not (math.isfinite(args.agl) and args.agl > 0):
            raise ConfigurationError(f"--agl must be a height > 0 m, got {args.agl!r}")
        return float(args.agl)
    terrain_alts = {w.alt_m for w in mission.waypoints if w.alt_frame is AltitudeFrame.TERRAIN and w.alt_m}
    if len(terrain_alts) == 1:
        return float(terrain_alts.pop())
    return DEFAULT_AGL_M


def controller_params(args: argparse.Namespace, agl_m: float) -> ControllerSpec:
    """The ``--controller``'s parameters from the command line (``--controller-params`` file, then options)."""
    name = getattr(args, "controller", "paper")
    own, other = (_PAPER_ONLY, _PREVIEW_ONLY) if name == "paper" else (_PREVIEW_ONLY, _PAPER_ONLY)
    given = [opt for opt in other if getattr(args, opt, None) is not None]
    if given:
        raise ConfigurationError(f"--{given[0].replace('_', '-')} is not an option of the {name} controller")
    values = load_controller_values(getattr(args, "controller_params", None), name)
    values.update(target_agl_m=agl_m, max_v_ver_mps=args.max_v_ver, max_v_hor_mps=args.speed,
                  acceptance_radius_m=args.acceptance_radius)
    if args.steering is not None:
        values["steering"] = args.steering
    values.update({field: getattr(args, opt) for opt, field in own.items() if getattr(args, opt, None) is not None})
    if isinstance(values.get("fusion"), str):  # --surface
        from terrafollow.control.fusion import FusionParams

        values["fusion"] = FusionParams(surface=values["fusion"])
    return make_params(name, **values)


def vehicle_params(args: argparse.Namespace) -> VehicleParams:
    """``--vehicle`` (or the defaults) with the vehicle options given on the command line applied."""
    given = {name: value for name, value in (("angle_max_deg", args.angle_max), ("wpnav_accel_z_mps2", args.accel_z),
                                             ("gnss_noise_m", args.gnss_noise), ("baro_noise_m", args.baro_noise))
             if value is not None}
    return replace(vehicle_profile(args.vehicle), **given)


def add_flight_arguments(parser: argparse.ArgumentParser) -> None:
    """DEM, mission, controller and vehicle options: everything a simulated flight needs."""
    add_dem_arguments(parser)
    add_mission_arguments(parser)
    add_controller_arguments(parser)
    add_vehicle_arguments(parser)


@dataclass(frozen=True)
class FlightSetup:
    """What :func:`add_flight_arguments` describes, resolved: mission, wanted AGL (m), the controller's
    parameters as built (:func:`~terrafollow.control.configuration.configure_flight`: the speed and
    limits ``fly`` would command) and the vehicle."""

    mission: Mission
    agl_m: float
    params: ControllerSpec
    vehicle: VehicleParams
    configuration: FlightConfiguration


def configure(terrain: Terrain, mission: Mission, params: ControllerSpec, vehicle: VehicleParams,
              start_alt_amsl_m: float | None = None, wind: Wind | None = None, **limits) -> FlightConfiguration:
    """The flight ``fly`` would command with these options, from ``start_alt_amsl_m`` (default: the DEM's
    ground at the route's start, the take-off altitude that sets the lean-limited speed), in ``wind``;
    ``limits``: the hard limits of :func:`~terrafollow.control.configuration.configure_flight`."""
    from terrafollow.control.configuration import configure_flight, legs_for_wind

    if start_alt_amsl_m is None:
        start_alt_amsl_m = float(terrain.height_m(float(mission.lat_deg[0]), float(mission.lon_deg[0])))
    courses, alts = legs_for_wind(terrain, mission, params.target_agl_m, wind)
    return configure_flight(params, vehicle, start_alt_amsl_m, wind=wind, leg_courses_deg=courses,
                            leg_alts_amsl_m=alts, **limits)


def open_flight(args: argparse.Namespace, vehicle: VehicleParams | None = None,
                start_alt_amsl_m: float | None = None) -> tuple[Terrain, FlightSetup]:
    """Open the terrain (a context manager: close it) and resolve the rest of the flight options
    (``vehicle``: instead of the vehicle options'; ``start_alt_amsl_m``: see :func:`configure`)."""
    terrain = open_dem(args)
    try:
        mission = mission_from_args(args, uses_builtin_dem(args))
        agl = target_agl_m(args, mission)
        conf = configure(terrain, mission, controller_params(args, agl), vehicle or vehicle_params(args),
                         start_alt_amsl_m, wind_from_args(args))
        return terrain, FlightSetup(mission, agl, conf.params, conf.vehicle, conf)
    except BaseException:
        terrain.close()
        raise
