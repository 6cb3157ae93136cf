"""Controllers: pure functions of observations, shared by simulation and real flight."""

from terrafollow.control.pd import PAPER_KD, PAPER_KP, PAPER_MAX_V_VER_MPS, PAPER_PERIOD_S, VerticalPD
from terrafollow.control.terrain_following import (
    Command,
    ControllerParams,
    GroundFunction,
    Observation,
    Route,
    TerrainFollowingController,
)
from terrafollow.control.interface import CONTROLLERS, Controller, ControllerSpec, controller_params

__all__ = [
    "PAPER_KD", "PAPER_KP", "PAPER_MAX_V_VER_MPS", "PAPER_PERIOD_S", "VerticalPD",
    "Command", "ControllerParams", "GroundFunction", "Observation", "Route", "TerrainFollowingController",
    "CONTROLLERS", "Controller", "ControllerSpec", "controller_params",
]
