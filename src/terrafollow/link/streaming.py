"""Command streaming: one velocity-only SET_POSITION_TARGET_GLOBAL_INT per control period, on a
fixed schedule, through the hard limits; and the loop timing it achieved.

A tick that starts late by whole periods (an overrun) skips the missed ticks instead of sending a
burst to catch up. Every command passes :func:`~terrafollow.link.limits.limit_command` first.
"""

from __future__ import annotations

import time

import numpy as np

from terrafollow.geodesy import ardupilot_metre_scale
from terrafollow.link.limits import CommandLimits, LimitedCommand, limit_command
from terrafollow.link.mav import encode_velocity
from terrafollow.link.outcome import LoopTiming
from terrafollow.link.session import Session


class CommandStream:
    """The setpoint stream to the autopilot; ``start`` the schedule, ``wait_tick`` before each
    command, ``finish_tick`` after it; ``timing`` sums up the flight."""

    def __init__(self, session: Session, period_s: float) -> None:
        self.session = session
        self.period_s = period_s
        self.overruns = 0
        self._ticks: list[tuple[float, float]] = []  # (late, work) per control tick, wall s
        self._late_s = 0.0
        self._t0 = 0.0
        self._tick = 0

    def start(self) -> float:
        """Begin a schedule now; returns its start, vehicle s."""
        self._t0 = self.session.now()
        self._tick = 0
        return self._t0

    def wait_tick(self, skip_missed: bool = True) -> float:
        """Sleep until the next scheduled tick; returns the wall time the tick's work starts.

        skip_missed: after an overrun, drop the missed ticks (the control loop) instead of running
            them back to back (the short safety-stop hold)."""
        s = self.session
        scheduled = self._t0 + self._tick * self.period_s
        s.sleep_until(scheduled)
        w_start = time.monotonic()
        self._late_s = max(0.0, (s.now() - scheduled) / s.config.speedup)
        missed = int((s.now() - scheduled) // self.period_s)
        if skip_missed and missed > 0:
            self.overruns += 1
            self._tick += missed
        self._tick += 1
        return w_start

    def finish_tick(self, w_start: float) -> tuple[float, float]:
        """Record this tick's timing; (late, work), wall s."""
        work = time.monotonic() - w_start
        self._ticks.append((self._late_s, work))
        return self._late_s, work

    def send(self, v_east_mps: float, v_north_mps: float, v_up_mps: float) -> None:
        """One setpoint of true (WGS84) m/s, sent in ArduPilot's NED metres (``geodesy.ardupilot_metre_scale``)."""
        s = self.session
        k_east, k_north = ardupilot_metre_scale(s.tel.lat_deg) if s.tel.has_estimate else (1.0, 1.0)
        s.ep.send(encode_velocity(s.ep, int(s.now() * 1000.0), v_north_mps * k_north, v_east_mps * k_east,
                                  -v_up_mps))

    def send_limited(self, v_east_mps: float, v_north_mps: float, v_up_mps: float, agl_m: float | None,
                     limits: CommandLimits) -> LimitedCommand:
        """Apply the hard limits (``agl_m`` None: ground unknown), send, and return what was sent."""
        lim = limit_command(v_east_mps, v_north_mps, v_up_mps, agl_m, limits)
        self.send(lim.v_east_mps, lim.v_north_mps, lim.v_up_mps)
        return lim

    def timing(self) -> LoopTiming:
        late = np.asarray([lw[0] for lw in self._ticks] or [0.0])
        work = np.asarray([lw[1] for lw in self._ticks] or [0.0])
        period_wall = self.period_s / self.session.config.speedup
        return LoopTiming(len(self._ticks), float(late.mean()), float(late.max()), float(work.max()),
                          self.overruns + int(np.sum(work > period_wall)), self.session.clock_rate())
