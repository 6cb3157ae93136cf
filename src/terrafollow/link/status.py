"""``fly``'s live status: one line rewritten in place on a terminal, plain log lines otherwise.

Each control tick ``fly`` hands :meth:`StatusDisplay.tick` a :class:`Status`; on a TTY the line is
redrawn (at most ``tty_every_s`` wall seconds apart), elsewhere (a log file, systemd's journal) a
line is printed every ``log_every_s`` vehicle seconds and whenever the controller state changes.
Messages (:meth:`StatusDisplay.message`) end the live line first so they are never overwritten.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import TextIO


@dataclass(frozen=True)
class Status:
    """One tick as the operator sees it: mission time s, waypoint targeted / count, route flown and
    total m, height above the DEM m, tracking error m, ground and commanded speed m/s, vertical
    speed m/s, telemetry age s, controller state ("follow", "hold", "stop", "complete") and a detail
    shown with it (e.g. the horizontal stop to climb) that changes too often to log each change."""

    t_s: float
    waypoint: int
    waypoints: int
    along_m: float
    route_m: float
    agl_m: float
    error_m: float
    speed_mps: float
    speed_cmd_mps: float
    v_up_mps: float
    link_age_s: float
    state: str
    detail: str = ""

    def line(self) -> str:
        done = 100.0 * max(self.along_m, 0.0) / self.route_m if self.route_m > 0 else 100.0
        return (f"t {self.t_s:7.1f} s  WP {self.waypoint}/{self.waypoints - 1}  {done:5.1f} % "
                f"({max(self.along_m, 0.0) / 1000:.2f}/{self.route_m / 1000:.2f} km)  AGL {self.agl_m:6.1f} m  "
                f"err {self.error_m:+5.1f} m  v {self.speed_mps:4.1f}/{self.speed_cmd_mps:4.1f} m/s  "
                f"up {self.v_up_mps:+4.1f} m/s  link {self.link_age_s:4.1f} s  {self.state}"
                + (f" ({self.detail})" if self.detail else ""))


class StatusDisplay:
    """Writes the status to ``stream`` (a TTY: live line; else log lines)."""

    def __init__(self, stream: TextIO | None = None, log_every_s: float = 10.0, tty_every_s: float = 0.2) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every_s = log_every_s
        self.tty_every_s = tty_every_s
        self._live = False
        self._last_wall = -float("inf")
        self._last_t = -float("inf")
        self._last_state = ""

    def message(self, text: str) -> None:
        """A normal output line (``fly``'s ``out``)."""
        if self._live:
            self.stream.write("\r\x1b[K")
            self._live = False
        self.stream.write(text + "\n")
        self.stream.flush()

    def tick(self, status: Status) -> None:
        if self.tty:
            now = time.monotonic()
            if now - self._last_wall >= self.tty_every_s or status.state != self._last_state:
                self._last_wall = now
                self.stream.write("\r\x1b[K" + status.line())
                self.stream.flush()
                self._live = True
        elif status.t_s - self._last_t >= self.log_every_s or status.state != self._last_state:
            self._last_t = status.t_s
            self.stream.write("status: " + status.line() + "\n")
            self.stream.flush()
        self._last_state = status.state

    def close(self) -> None:
        if self._live:
            self.stream.write("\n")
            self.stream.flush()
            self._live = False
