"""Progress watchdog: notice a vehicle that has stopped flying the mission while ``fly`` still commands it.

Against ArduCopter SITL a vehicle that touched the simulated ground ("SIM Hit ground") was
commanded for 15 minutes by a ``fly`` that saw nothing wrong (issue 13). Three signs, each a
safety stop with its own reason:

- **no progress**: the distance flown along the route (:func:`along_route_m`) has not grown by
  ``PROGRESS_STEP_M`` for longer than :func:`progress_bound_s` (derived from the commanded speed, or
  ``FlyConfig.progress_timeout_s``). While the controller stops horizontally to climb or descend
  (its vertical stop rule), a change of altitude by ``PROGRESS_STEP_ALT_M`` is progress too; within
  ``PROGRESS_STEP_M`` of the route's end there is nothing left to progress along (AUTO brakes onto
  its last waypoint, holds there or turns for the plan's RTL). A vehicle leaning at ANGLE_MAX (ATTITUDE)
  is not stuck but flying into a wind stronger than planned (a gust front: on SITL a 9 m/s headwind left
  1.2 m/s of the 4.1 commanded, at 30.0 deg): it goes on while it makes ``MIN_HEADWAY_MPS``, the headway
  ``check`` asks of a forecast wind (:func:`headway_bound_s`), and then stops saying so;
- **on the ground**: EXTENDED_SYS_STATE reports MAV_LANDED_STATE_ON_GROUND (ArduCopter's land
  detector) after following began; then LAND, which disarms a vehicle on the ground;
- **ground contact**: a STATUSTEXT announcing a crash or ground contact (SITL's "SIM Hit ground",
  ArduCopter's "Crash: Disarming", "Potential Thrust Loss") after following began; then LAND.

The watchdog knows nothing of GUIDED: :meth:`ProgressWatchdog.update` takes the along-route
distance, so AUTO can feed it from the mission item it flies.
"""

from __future__ import annotations

import math
import re

import numpy as np

from terrafollow.control import Command, Route
from terrafollow.control.wind_speed import MIN_HEADWAY_MPS
from terrafollow.link.mav import mavlink
from terrafollow.link.supervision import Sample, SafetyStop

PROGRESS_STEP_M = 10.0
"""Advance along the route that counts as progress, m (well above GNSS noise, ~1 m)."""
PROGRESS_STEP_ALT_M = 2.0
"""Altitude change that counts as progress while the controller stops horizontally, m."""
STALL_FACTOR = 3.0
"""How many times slower than commanded the vehicle may cover ``PROGRESS_STEP_M`` (corners, wind)."""

LEAN_LIMIT_MARGIN_DEG = 1.5
"""A tilt within this of ANGLE_MAX is the lean limit (SITL holds 30.0 deg at ANGLE_MAX 30 into a wind beyond it)."""
ATTITUDE_MATCH_S = 1.0
"""An ATTITUDE older than this at the position's time says nothing of the lean."""

GROUND_CONTACT_TEXT = re.compile(r"hit ground|crash|thrust loss|parachute", re.IGNORECASE)


def progress_bound_s(speed_mps: float, accel_mps2: float, telemetry_hold_s: float) -> float:
    """How long ``fly`` waits for progress, s: the time to cover ``PROGRESS_STEP_M`` at a third of the
    commanded speed, plus accelerating to it from a standstill (``speed / WPNAV_ACCEL``) and one
    telemetry hold (after which the vehicle starts again from rest). 8 s at 10 m/s and 2.5 m/s/s."""
    return STALL_FACTOR * PROGRESS_STEP_M / speed_mps + speed_mps / accel_mps2 + telemetry_hold_s


def headway_bound_s(telemetry_hold_s: float) -> float:
    """How long a vehicle at its lean limit may take for ``PROGRESS_STEP_M``, s: at ``MIN_HEADWAY_MPS`` (the
    slowest ground speed ``check`` lets a forecast wind leave), plus one telemetry hold. 21 s with a 1 s hold."""
    return PROGRESS_STEP_M / MIN_HEADWAY_MPS + telemetry_hold_s


def along_route_m(route: Route, target: int, east_m: float, north_m: float) -> float:
    """Distance flown along ``route``, m: toward waypoint 0, minus the distance to it; on leg
    ``target - 1``, the legs before it plus the projection on it (clipped to the leg)."""
    wp = route.waypoints_m
    if target <= 0:
        return -math.hypot(east_m - wp[0, 0], north_m - wp[0, 1])
    leg = min(int(target), len(route.leg_length_m)) - 1
    rel = np.array([east_m, north_m]) - wp[leg]
    on_leg = float(np.clip(rel @ route.leg_unit[leg], 0.0, route.leg_length_m[leg]))
    return float(route.leg_length_m[:leg].sum()) + on_leg


class ProgressWatchdog:
    """The three checks above; ``no_progress`` is a ``Supervisor.command_checks`` entry, ``on_ground``
    and ``ground_contact`` are ``Supervisor.checks`` entries. ``bound_s``: the no-progress bound, s;
    ``angle_max_deg`` (ANGLE_MAX) and ``lean_bound_s`` (:func:`headway_bound_s`), if given: the bound while the
    vehicle leaned at the limit for most of the time without progress."""

    def __init__(self, route: Route, bound_s: float, angle_max_deg: float | None = None,
                 lean_bound_s: float | None = None) -> None:
        self.route = route
        self.bound_s = float(bound_s)
        self.angle_max_deg = angle_max_deg
        self.lean_bound_s = None if lean_bound_s is None else max(float(lean_bound_s), self.bound_s)
        self._ticks = self._lean_ticks = 0  # ticks since the last progress, and those at the lean limit
        self._tilt_deg = math.nan
        self._start: float | None = None  # session clock (``Session.now``) when following began
        self._texts_seen: int | None = None
        self._best_m = -math.inf
        self._alt_m = math.nan
        self._since_s = 0.0
        self._grace_s = 0.0
        self._last_s = -math.inf

    def restart(self, route: Route, grace_s: float = 0.0) -> None:
        """Measure progress along a new route (re-targeting) from now on, allowing ``grace_s`` more
        for the turn onto it (braking and accelerating again)."""
        self.route = route
        self._best_m = -math.inf
        self._grace_s = float(grace_s)

    def update(self, t_s: float, along_m: float, alt_m: float, vertical_phase: bool) -> float:
        """Take one tick; returns how long the vehicle has made no progress, s. A gap between ticks
        longer than half the bound (the loop itself stalled) is not counted against the vehicle."""
        if t_s - self._last_s > 0.5 * self.bound_s and math.isfinite(self._last_s):
            self._since_s = max(self._since_s, t_s)
        self._last_s = t_s
        since = self._since_s
        if not math.isfinite(self._best_m):
            self._best_m, self._alt_m, self._since_s = along_m, alt_m, t_s + self._grace_s
            self._grace_s = 0.0
        elif along_m >= self._best_m + PROGRESS_STEP_M:
            self._best_m, self._alt_m, self._since_s = along_m, alt_m, max(t_s, self._since_s)
        elif vertical_phase and abs(alt_m - self._alt_m) >= PROGRESS_STEP_ALT_M:
            self._alt_m, self._since_s = alt_m, t_s
        if self._since_s != since:
            self._ticks = self._lean_ticks = 0
        return t_s - self._since_s

    def lean(self, tilt_deg: float) -> None:
        """Take this tick's tilt (deg, NaN unknown): counted at the lean limit within ``LEAN_LIMIT_MARGIN_DEG``
        of ``angle_max_deg``."""
        self._ticks += 1
        self._tilt_deg = tilt_deg
        if self.angle_max_deg is not None and tilt_deg >= self.angle_max_deg - LEAN_LIMIT_MARGIN_DEG:
            self._lean_ticks += 1

    def no_progress(self, s: Sample, command: Command) -> SafetyStop | None:
        """GUIDED: the controller's target waypoint and horizontal stop."""
        return self.stalled(s, int(command.waypoint_index[0]), bool(command.horizontal_stop[0]))

    def stalled(self, s: Sample, target: int, vertical_phase: bool) -> SafetyStop | None:
        """Safety stop if no progress for ``bound_s`` with waypoint ``target`` being flown to (index
        into the route); ``vertical_phase``: the horizontal motion is stopped on purpose."""
        along = along_route_m(self.route, target, s.east_m, s.north_m)
        if along >= self.route.length_m - PROGRESS_STEP_M:
            # the whole route flown: braking onto the last waypoint, holding there or turning for the
            # plan's RTL is not a stall (the ground checks still watch it)
            self._since_s = s.t_s
        stalled_s = self.update(s.t_s, along, s.alt_m, vertical_phase)
        tel = s.tel
        self.lean(tel.tilt_deg if abs(tel.attitude_t - tel.position_t) <= ATTITUDE_MATCH_S else math.nan)
        leaning = self.lean_bound_s is not None and 2 * self._lean_ticks > self._ticks
        if leaning and stalled_s > self.lean_bound_s:
            speed = (along - self._best_m) / stalled_s
            return SafetyStop(f"no headway at the lean limit: {speed:+.1f} m/s along the route over {stalled_s:.0f} s, "
                              f"leaning {self._tilt_deg:.0f} deg (ANGLE_MAX {self.angle_max_deg:g}): a wind beyond the "
                              f"vehicle's reach ({max(along, 0.0):.0f} m of {self.route.length_m:.0f} m flown)", s.ground_m)
        if stalled_s > self.bound_s and not leaning:
            return SafetyStop(f"no progress along the route for {stalled_s:.0f} s (bound {self.bound_s:.0f} s; "
                              f"{max(along, 0.0):.0f} m of {self.route.length_m:.0f} m flown)", s.ground_m)
        return None

    def _started(self, s: Sample) -> float:
        """Session-clock time following began (the first tick seen); what came before is ignored."""
        if self._start is None:
            self._start = s.tel.position_t + s.age_s
            self._texts_seen = len(s.tel.texts)
        return self._start

    def on_ground(self, s: Sample) -> SafetyStop | None:
        start = self._started(s)
        tel = s.tel
        if tel.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and tel.landed_state_t >= start:
            return SafetyStop("the autopilot reports the vehicle on the ground (EXTENDED_SYS_STATE ON_GROUND) "
                              "while following", None, land=True)
        return None

    def ground_contact(self, s: Sample) -> SafetyStop | None:
        self._started(s)
        texts = s.tel.texts
        for text in texts[self._texts_seen:]:
            if GROUND_CONTACT_TEXT.search(text):
                return SafetyStop(f"ground contact reported by the autopilot: {text!r}", None, land=True)
        self._texts_seen = len(texts)
        return None
