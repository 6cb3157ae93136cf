"""Terrain-adjusted missions for the autopilot's AUTO mode: planning over a DEM and the file writers.

``plan_mission(terrain, mission, PlanParams(...)) -> PlannedMission``; ``write_planned(planned, path)``
writes QGroundControl ``.plan``, ``QGC WPL 110``, KML or CSV by extension.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from terrafollow._lazy import lazy_attributes

if TYPE_CHECKING:
    from terrafollow.planning.params import DEFAULT_MAX_ITEMS, PlanError, PlanParams
    from terrafollow.planning.planner import Item, LegCheck, PlannedMission, check_legs, dem_uncertainty_m, plan_mission
    from terrafollow.planning.writers import write_planned

# Names are imported on first use (PEP 562): the command line reads PlanParams' defaults without
# loading the planner's numerics and the mission readers.
_MODULE_OF = {"DEFAULT_MAX_ITEMS": "params", "PlanError": "params", "PlanParams": "params", "Item": "planner",
              "LegCheck": "planner", "PlannedMission": "planner", "check_legs": "planner",
              "dem_uncertainty_m": "planner", "plan_mission": "planner", "write_planned": "writers"}
__all__ = sorted(_MODULE_OF)
__getattr__, __dir__ = lazy_attributes(__name__, globals(), _MODULE_OF)
