"""Command-line options shared by the commands that fly a mission (simulate, experiment, demo, tune, fly)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from terrafollow.cli.common import add_dem_arguments, open_dem, uses_builtin_dem
from terrafollow.control import ControllerParams
from terrafollow.errors import ConfigurationError
from terrafollow.mission import AltitudeFrame, Mission, load_mission
from terrafollow.scenario import builtin_mission
from terrafollow.terrain import Terrain
from terrafollow.vehicle import DEFAULT_PROFILE, PROFILES, VehicleParams, vehicle_profile

DEFAULT_AGL_M = 40.0


def add_mission_arguments(parser: argparse.ArgumentParser, required: bool = False) -> None:
    parser.add_argument("--mission", metavar="PATH", required=required,
                        help="mission file: .plan, .waypoints/.txt (QGC WPL 110), .kml/.kmz, .gpx or .csv"
                             + ("" if required else " (default: the built-in Jacksboro route, with the built-in DEM)"))


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    d = ControllerParams()
    g = parser.add_argument_group("controller (defaults: the paper's)")
    g.add_argument("--agl", type=float, metavar="M",
                   help=f"wanted height above ground, m (default: the mission's terrain-relative altitude, else {DEFAULT_AGL_M:g})")
    g.add_argument("--look-ahead", type=float, default=d.look_ahead_m, metavar="M", help="look-ahead distance, m (%(default)s)")
    g.add_argument("--kp", type=float, default=d.kp, help="proportional gain, (m/s)/m (%(default)s)")
    g.add_argument("--kd", type=float, default=d.kd, help="derivative gain, (m/s)/(m/s) (%(default)s)")
    g.add_argument("--max-v-ver", type=float, default=d.max_v_ver_mps, metavar="MPS", help="vertical speed limit, m/s (%(default)s)")
    g.add_argument("--speed", type=float, default=d.max_v_hor_mps, metavar="MPS", help="horizontal speed, m/s (%(default)s)")
    g.add_argument("--acceptance-radius", type=float, default=d.acceptance_radius_m, metavar="M",
                   help="waypoint acceptance radius, m (%(default)s)")
    g.add_argument("--steering", choices=("waypoint", "leg"), default=d.steering,
                   help="'waypoint': toward the waypoint (paper eq. 5); 'leg': along the leg with cross-track correction (%(default)s)")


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


def mission_from_args(args: argparse.Namespace, builtin_dem: bool) -> Mission:
    """The mission named by ``--mission``, or the built-in route when flying the built-in DEM."""
    if args.mission:
        return load_mission(args.mission)
    if not builtin_dem:
        raise ConfigurationError("--mission is required with a --dem other than the built-in one")
    return builtin_mission()


def target_agl_m(args: argparse.Namespace, mission: Mission) -> float:
    """``--agl`` if given, else the mission's own terrain-relative altitude when all its waypoints agree."""
    if args.agl is not None:
        if not (np.isfinite(args.agl) and args.agl > 0):
            raise ConfigurationError(f"--agl must be a height > 0 m, got {args.agl!r}")
        return float(args.agl)
    terrain_alts = {w.alt_m for w in mission.waypoints if w.alt_frame is AltitudeFrame.TERRAIN and w.alt_m}
    if len(terrain_alts) == 1:
        return float(terrain_alts.pop())
    return DEFAULT_AGL_M


def controller_params(args: argparse.Namespace, agl_m: float) -> ControllerParams:
    return ControllerParams(target_agl_m=agl_m, kp=args.kp, kd=args.kd, look_ahead_m=args.look_ahead,
                            max_v_ver_mps=args.max_v_ver, max_v_hor_mps=args.speed,
                            acceptance_radius_m=args.acceptance_radius, steering=args.steering)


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
    """What :func:`add_flight_arguments` describes, resolved: mission, wanted AGL (m), parameters."""

    mission: Mission
    agl_m: float
    params: ControllerParams
    vehicle: VehicleParams


def open_flight(args: argparse.Namespace) -> tuple[Terrain, FlightSetup]:
    """Open the terrain (a context manager: close it) and resolve the rest of the flight options."""
    terrain = open_dem(args)
    try:
        mission = mission_from_args(args, uses_builtin_dem(args))
        agl = target_agl_m(args, mission)
        return terrain, FlightSetup(mission, agl, controller_params(args, agl), vehicle_params(args))
    except BaseException:
        terrain.close()
        raise
