"""Terrain-adjusted missions for the autopilot's AUTO mode: planning over a DEM and the file writers.

``plan_mission(terrain, mission, PlanParams(...)) -> PlannedMission``; ``write_planned(planned, path)``
writes QGroundControl ``.plan``, ``QGC WPL 110``, KML or CSV by extension.
"""

from terrafollow.planning.planner import (
    DEFAULT_MAX_ITEMS,
    Item,
    LegCheck,
    PlanError,
    PlannedMission,
    PlanParams,
    check_legs,
    dem_uncertainty_m,
    plan_mission,
)
from terrafollow.planning.writers import write_planned

__all__ = ["DEFAULT_MAX_ITEMS", "Item", "LegCheck", "PlanError", "PlanParams", "PlannedMission", "check_legs",
           "dem_uncertainty_m", "plan_mission", "write_planned"]
