"""Terrain-frame missions (MAV_FRAME_GLOBAL_TERRAIN_ALT, 10): ArduPilot follows the terrain itself.

``plan --frame terrain`` writes the route's waypoints at the wanted AGL above the autopilot's own
terrain grid (AP_Terrain, TERRAIN_SPACING ``PlanParams.terrain_spacing_m``), which it fills from the
ground station (terrafollow's terrain service, from the same DEM). The autopilot flies each leg at
the terrain-frame altitude interpolated along it plus the grid's height under the vehicle
(:func:`terrafollow.terrain.ap_grid.flown_height_m`); the grid is the DEM sampled at its points and
interpolated bilinearly between them, so a ridge narrower than the spacing is cut:
:func:`~terrafollow.terrain.ap_grid.terrain_frame_route` adds a waypoint (raised by the shortfall)
only where the flown height would fall more than ``tolerance_m`` below the wanted AGL, and none on
ground the grid represents well (flat or evenly sloping).

The figures (``PlannedMission.check``) are those of the flown heights against the DEM, sampled every
2 m; ``waypoint_alt_m`` are the heights the autopilot targets at the waypoints (DEM datum). The
plan refuses (PlanError) a route off the DEM or whose grid points around it are off it (the
autopilot would report those blocks pending and not arm), and more items than the autopilot stores.
"""

from __future__ import annotations

import numpy as np

from terrafollow.analysis.profile import datum_name, sample_route
from terrafollow.errors import OutsideCoverageError
from terrafollow.mission import Mission
from terrafollow.planning.params import DEFAULT_SPEED_MPS, PlanError, PlanParams
from terrafollow.planning.planner import (
    MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_MISSION, Item, LegCheck,
    PlannedMission, _fmt, _ground, _leg_speeds, cell_size_m, dem_uncertainty_m, finish_items, flown_check,
    start_items, take_off_point,
)
from terrafollow.terrain.ap_grid import dem_sampler, flown_height_m, grid_heights_m, terrain_frame_route


def check_terrain_legs(terrain, lat_deg, lon_deg, alt_above_terrain_m, agl_m: float, spacing_m: int,
                       home: tuple[float, float, float], gnss_error_m: float = 3.0, step_m: float = 2.0) -> LegCheck:
    """Terrain-frame waypoints (altitudes above ArduPilot's grid) flown as AUTO does, sampled every
    ``step_m`` against the DEM: worst |AGL - ``agl_m``| and the smallest clearance above the
    conservative ground. PlanError naming the first point off the DEM or whose grid points are."""
    s = sample_route(np.asarray(lat_deg, float), np.asarray(lon_deg, float), step_m)
    g = _ground(terrain, s, "plan")
    alt = np.interp(s.distance_m, s.waypoint_distance_m, np.asarray(alt_above_terrain_m, float))
    z, ok = flown_height_m(dem_sampler(terrain), s.lat_deg, s.lon_deg, alt, spacing_m, home)
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        leg = int(s.leg_index[k])
        raise PlanError(f"plan: on leg {leg} (WP{leg}->WP{leg + 1}), {s.distance_m[k]:.0f} m along the route "
                        f"{_fmt(s.lat_deg[k], s.lon_deg[k])}, ArduPilot's terrain grid points (TERRAIN_SPACING "
                        f"{spacing_m} m) around it are off the DEM or on a void: the autopilot would never get them")
    return flown_check(terrain, s, g, z, agl_m, gnss_error_m)


def plan_terrain_frame(terrain, mission: Mission, p: PlanParams) -> PlannedMission:
    """The route as terrain-frame waypoints for ArduPilot's grid (see the module docstring)."""
    uncertainty = dem_uncertainty_m(terrain, mission, p.dem_accuracy_m)
    if p.tolerance_m < uncertainty:
        raise PlanError(f"{mission.path}: tolerance {p.tolerance_m:g} m is below the DEM's own uncertainty along the "
                        f"route, {uncertainty:.2f} m: the ridge test would be finer than what the DEM knows")
    spacing = p.terrain_spacing_m
    step = p.step_m if p.step_m is not None else min(2.0, cell_size_m(terrain) / 2.0)
    try:
        points = terrain_frame_route(dem_sampler(terrain), mission.lat_deg, mission.lon_deg, p.agl_m, spacing,
                                     threshold_m=p.tolerance_m, step_m=step)
    except OutsideCoverageError as exc:
        raise PlanError(f"{mission.path}: {exc}") from None
    lat = np.array([q.lat_deg for q in points])
    lon = np.array([q.lon_deg for q in points])
    alt = np.round([q.alt_terrain_m for q in points], 2)
    home = take_off_point(terrain, mission)
    check = check_terrain_legs(terrain, lat, lon, alt, p.agl_m, spacing, home, p.gnss_error_m)
    if check.min_clearance_m < p.min_clearance_m:
        raise PlanError(f"{mission.path}: flown on the {spacing} m grid the route comes {check.min_clearance_m:.1f} m above "
                        f"the conservative ground (within the {p.gnss_error_m:g} m GNSS error) at "
                        f"{check.min_clearance_distance_m:.0f} m along it, below the {p.min_clearance_m:g} m minimum: "
                        "fly higher or plan for a finer --terrain-spacing")
    z, _ = flown_height_m(dem_sampler(terrain), lat, lon, alt, spacing, home)
    ground = np.asarray(terrain.heights_m(lat, lon), float)
    distance = sample_route(lat, lon, 1e9).waypoint_distance_m

    speed = float(p.speed_mps or mission.waypoints[1].speed_mps or mission.default_speed_mps or DEFAULT_SPEED_MPS)
    source_speeds = _leg_speeds(mission, speed) if p.speed_mps is None else np.full(len(mission.waypoints) - 1, speed)
    source_d = sample_route(mission.lat_deg, mission.lon_deg, 1e9).waypoint_distance_m
    legs = np.clip(np.searchsorted(source_d, distance[1:] - 1e-6) - 1, 0, source_speeds.size - 1)
    leg_speed = source_speeds[legs]

    notes = [f"waypoints are in the terrain frame (MAV_FRAME_GLOBAL_TERRAIN_ALT, 10), {p.agl_m:g} m above ArduPilot's "
             f"own terrain grid: the autopilot needs TERRAIN_ENABLE=1, TERRAIN_SPACING={spacing} and a terrain source "
             "answering its TERRAIN_REQUESTs from this DEM (`terrafollow fly --auto --plan` serves it while it flies, "
             "`terrafollow serve-terrain` beside another ground station); without the data it will not arm"]
    added = sum(1 for q in points if q.source.startswith("ridge"))
    raised = sum(1 for q in points if q.source.startswith("route") and q.alt_terrain_m > p.agl_m)
    notes.append(f"{added} waypoints added and {raised} raised where the {spacing} m grid would cut a ridge (flying "
                 f"more than {p.tolerance_m:g} m low); elsewhere the source waypoints only"
                 if added or raised else f"the {spacing} m grid cuts no ridge by more than {p.tolerance_m:g} m: "
                                         "the source waypoints only")
    home_grid, _ = grid_heights_m(dem_sampler(terrain), [home[0]], [home[1]], spacing)
    offset = home[2] - float(home_grid[0])
    if abs(offset) >= 0.5:
        notes.append(f"at home the grid is {abs(offset):.1f} m {'below' if offset > 0 else 'above'} the DEM: "
                     "ArduPilot measures terrain from where it armed, so it flies that much "
                     f"{'higher' if offset > 0 else 'lower'} everywhere (in the figures above)")
    items = start_items(mission, float(z[0] - home[2]), speed, notes)
    current = speed
    for i in range(lat.size):
        if i > 0 and abs(leg_speed[i - 1] - current) > 1e-6:
            current = float(leg_speed[i - 1])
            items.append(Item(MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_MISSION, (1.0, current, -1.0, 0.0, 0.0, 0.0, 0.0),
                              "speed of the source mission's leg"))
        items.append(Item(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_TERRAIN_ALT,
                          (0.0, 0.0, 0.0, 0.0, float(lat[i]), float(lon[i]), float(alt[i])),
                          f"{points[i].source}, {distance[i]:.0f} m along the route"))
    finish_items(mission, items, lat.size, p.max_items)
    return PlannedMission(
        items=tuple(items), home=home, waypoint_lat_deg=lat, waypoint_lon_deg=lon, waypoint_alt_m=z,
        waypoint_ground_m=ground, waypoint_distance_m=distance, leg_speed_mps=leg_speed, params=p, speed_mps=speed,
        vertical_datum=datum_name(terrain), source=mission.path, name=mission.name or "terrafollow plan", check=check,
        dem_uncertainty_m=uncertainty, notes=tuple(notes))
