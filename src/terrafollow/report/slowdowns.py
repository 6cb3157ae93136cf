"""Where a flight slowed down or stopped, and why: the stretches of a log below cruise speed.

Each row flown slower than ``fraction`` of the cruise speed (the 90th percentile of the actual
horizontal speed) gets one cause, the first that holds:

* ``stop rule``: the controller held horizontal speed at 0 (``horizontal_stop``), the paper's
  switch while the vertical command is near its limit (steep ground);
* ``final approach``: the command itself was slowed toward the last waypoint (the controller's
  approach cap, so it stops there instead of overshooting);
* ``turn``: the command was slowed approaching an intermediate waypoint (corner speed);
* ``flown log: <limit>``: a flown log's ``limit`` column says a hard limit cut the command;
* ``accelerating``: the command was at cruise speed but the vehicle was not yet, i.e. the
  vehicle's own acceleration limit. Within a stretch such rows count toward the cause before
  them (catching up after a stop is part of the stop); at the start of the flight, ``start``.

Consecutive slow rows form a stretch; stretches closer than ``merge_s`` are joined and shorter
than ``min_duration_s`` dropped. A stretch lists its causes by share of its duration.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from terrafollow.analysis.metrics import along_track_m
from terrafollow.sim.log import FlightLog

STOP_RULE = "stop rule"
FINAL_APPROACH = "final approach"
TURN = "turn"
ACCELERATING = "accelerating"
START = "start"
LIMIT_PREFIX = "flown log: "

CAUSE_TEXT = {
    STOP_RULE: "stop rule: vertical command near its limit, horizontal speed held at 0",
    FINAL_APPROACH: "final approach: command slowed to stop at the last waypoint",
    TURN: "turn: command slowed to the corner speed of the waypoint",
    ACCELERATING: "vehicle below the commanded cruise speed (its acceleration or lean limit)",
    START: "start: accelerating from the hover to cruise speed",
}


@dataclass(frozen=True)
class Slowdown:
    """One stretch below cruise speed: rows ``start_row`` to ``end_row`` (inclusive) of the log.

    ``causes``: (cause, share of the stretch's duration 0..1), largest first. ``waypoint``: the
    target waypoint index at the slowest row. Distances along the flown track, m; times s; speeds m/s.
    """

    start_row: int
    end_row: int
    start_t_s: float
    end_t_s: float
    start_m: float
    end_m: float
    min_speed_mps: float
    slowest_row: int
    waypoint: int
    causes: tuple[tuple[str, float], ...]

    @property
    def duration_s(self) -> float:
        return self.end_t_s - self.start_t_s

    @property
    def cause(self) -> str:
        """The cause holding longest in the stretch."""
        return self.causes[0][0]


def horizontal_speed_mps(log: FlightLog) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(actual, commanded) horizontal speed, m/s, shape (T,) each."""
    return np.hypot(log.v_east_mps, log.v_north_mps), np.hypot(log.v_cmd_east_mps, log.v_cmd_north_mps)


def row_causes(log: FlightLog, cruise_mps: float, fraction: float = 0.7,
               extra: Mapping[str, NDArray[np.str_]] | None = None) -> NDArray[np.object_]:
    """Cause of each row flown below ``fraction * cruise_mps`` (see the module docstring), '' elsewhere; (T,)."""
    speed, cmd = horizontal_speed_mps(log)
    slow_at = fraction * cruise_mps
    last_wp = float(np.max(log.waypoint_index)) if len(log) else 0.0
    causes = np.full(len(log), "", dtype=object)
    limit = np.asarray((extra or {}).get("limit", np.full(len(log), "")), dtype=str)
    slow = speed < slow_at
    cmd_slow = cmd < slow_at
    causes[slow] = ACCELERATING
    has_limit = slow & (np.char.str_len(limit) > 0)
    causes[has_limit] = np.char.add(LIMIT_PREFIX, limit[has_limit]).astype(object)
    causes[slow & cmd_slow & (log.waypoint_index < last_wp)] = TURN
    causes[slow & cmd_slow & (log.waypoint_index >= last_wp)] = FINAL_APPROACH
    causes[slow & (log.horizontal_stop > 0.5)] = STOP_RULE
    return causes


def cruise_speed_mps(log: FlightLog) -> float:
    """The speed the flight cruised at: 90th percentile of the actual horizontal speed, m/s."""
    speed, _ = horizontal_speed_mps(log)
    return float(np.percentile(speed, 90.0)) if len(log) else 0.0


def slowdowns(log: FlightLog, fraction: float = 0.7, merge_s: float = 3.0, min_duration_s: float = 1.0,
              extra: Mapping[str, NDArray[np.str_]] | None = None) -> tuple[Slowdown, ...]:
    """Stretches of ``log`` flown below ``fraction`` of the cruise speed, in time order."""
    if len(log) < 2:
        return ()
    cruise = cruise_speed_mps(log)
    if cruise <= 0:
        return ()
    causes = row_causes(log, cruise, fraction, extra)
    slow = causes != ""
    edges = np.diff(np.concatenate(([0], slow.astype(np.int8), [0])))
    spans = list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))
    t = log.t_s
    merged: list[list[int]] = []
    for a, b in spans:
        if merged and t[a] - t[merged[-1][1]] <= merge_s:
            merged[-1][1] = int(b)
        else:
            merged.append([int(a), int(b)])
    dist = along_track_m(log.east_m, log.north_m)
    speed, _ = horizontal_speed_mps(log)
    dt = np.diff(t, append=t[-1])
    out = []
    for a, b in merged:
        if t[b] - t[a] < min_duration_s:
            continue
        rows = np.arange(a, b + 1)
        rows_slow = rows[slow[rows]]
        weights: dict[str, float] = {}
        before = START if a == 0 else ACCELERATING
        for c, w in zip(causes[rows_slow], dt[rows_slow]):
            c = before if c == ACCELERATING else c
            before = c
            weights[c] = weights.get(c, 0.0) + float(w)
        total = sum(weights.values()) or 1.0
        ranked = tuple(sorted(((c, w / total) for c, w in weights.items()), key=lambda cw: -cw[1]))
        k = a + int(np.argmin(speed[a:b + 1]))
        out.append(Slowdown(start_row=a, end_row=b, start_t_s=float(t[a]), end_t_s=float(t[b]),
                            start_m=float(dist[a]), end_m=float(dist[b]), min_speed_mps=float(speed[k]),
                            slowest_row=k, waypoint=int(log.waypoint_index[k]), causes=ranked))
    return tuple(out)
