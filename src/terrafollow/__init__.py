"""terrafollow: hold a constant height above ground from a DEM while flying a waypoint mission.

Data flows one way: DEM + mission -> controller <-> vehicle (simulated or real) -> log ->
metrics and figures. Subpackages follow that flow: ``terrain``, ``mission``, ``control``,
``vehicle``, ``sim``, ``link``, ``analysis``, ``tuning`` and ``cli``.
"""

from terrafollow.errors import TerrafollowError

__all__ = ["TerrafollowError", "__version__"]
__version__ = "0.1.0"
