"""What every terrain-following controller is, so simulate, experiment, tune, check and fly take any of them.

A controller is built from its parameters for a known route and ground function, then stepped
once per control period on an :class:`~terrafollow.control.Observation` of N vehicles, returning
a :class:`~terrafollow.control.Command` of N. Its parameters (a frozen dataclass) carry the few
fields the callers need without knowing which controller it is (wanted AGL, speed and vertical
limits, period, steering) and a ``build`` method. :func:`controller_params` is the one factory
from a controller name (``"paper"``, ``"preview"``) and keyword parameters.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from numpy.typing import ArrayLike

from terrafollow.control.terrain_following import Command, GroundFunction, Observation, Route
from terrafollow.errors import ConfigurationError

CONTROLLERS = ("paper", "preview")
"""Names accepted by ``--controller``; the paper's is the default (the reproduction)."""


@runtime_checkable
class Controller(Protocol):
    """N vehicles' terrain follower: ``step`` maps an observation (arrays (N,)) to a command (arrays (N,))."""

    n: int

    def reset(self) -> None:
        """Start the mission again."""

    def step(self, obs: Observation) -> Command:
        """One control period."""


class ControllerSpec(Protocol):
    """Parameters of a controller (frozen dataclass), and how to build it.

    ``name`` is the ``--controller`` word; ``target_agl_m`` (m), ``max_v_hor_mps`` and ``max_v_ver_mps``
    (m/s) may be scalars or arrays (N,); ``period_s`` is the control period (s).
    """

    name: str
    target_agl_m: ArrayLike
    max_v_hor_mps: ArrayLike
    max_v_ver_mps: ArrayLike
    period_s: float
    steering: str
    acceptance_radius_m: float

    def build(self, route: Route, ground: GroundFunction, n: int = 1, *, vehicle: Any = None,
              cell_m: float | None = None) -> Controller:
        """The controller for ``n`` vehicles on ``route`` over ``ground``.

        ``vehicle`` (a ``VehicleParams``) gives the limits a planning controller respects; ``cell_m``
        is the DEM cell size (m), which sets how far the real ground may stray from the bilinear one.
        """

    def hold_altitude(self) -> ControllerSpec:
        """Parameters of the plain autopilot flown "without adjustment": same horizontal behaviour, no vertical law."""


def controller_params(name: str, **values: Any) -> ControllerSpec:
    """Parameters of the controller called ``name`` ("paper" or "preview") with ``values`` set."""
    if name == "paper":
        from terrafollow.control.terrain_following import ControllerParams

        return ControllerParams(**values)
    if name == "preview":
        from terrafollow.control.preview import PreviewParams

        return PreviewParams(**values)
    raise ConfigurationError(f"unknown controller {name!r}: choose among {', '.join(CONTROLLERS)}")
