"""terrafollow: hold a constant height above ground from a DEM while flying a waypoint mission.

Data flows one way: DEM + mission -> controller <-> vehicle (simulated or real) -> log ->
metrics and figures. Subpackages follow that flow: ``terrain``, ``mission``, ``control``,
``vehicle``, ``sim``, ``link``, ``analysis``, ``tuning`` and ``cli``.
"""

import os

# MAVLink 2 framing (signing needs it) for every pymavlink use in the package: mavutil reads this once,
# when it is first imported, whichever module (link, replay, tuning) imports it first
os.environ["MAVLINK20"] = "1"

from terrafollow.errors import TerrafollowError  # noqa: E402

__all__ = ["TerrafollowError", "__version__"]
__version__ = "0.1.0"
