"""Mission files from ground stations -> :class:`Mission` of navigation :class:`Waypoint` s.

Formats: QGroundControl ``.plan``; ``QGC WPL 110`` text (Mission Planner / ArduPilot
``.waypoints``); KML / KMZ (the seed paper's mission files); GPX 1.0 / 1.1; plain CSV. Each reader's
module docstring states the rules it follows and how it resolves the formats' ambiguities.
"""

from terrafollow.mission.loader import load_mission
from terrafollow.mission.model import AltitudeFrame, EndAction, Mission, Waypoint

__all__ = ["AltitudeFrame", "EndAction", "Mission", "Waypoint", "load_mission"]
