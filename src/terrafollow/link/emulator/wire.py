"""The emulator's end of the MAVLink link: the socket, the outbox, and the link faults on both ways.

Everything the emulator sends goes through :meth:`Wire.queue` (delayed by ``Faults.delay_s``, then
dropped during a link drop or at random with ``Faults.loss_fraction``); everything it receives
comes from :meth:`Wire.receive`, with the same drops.
"""

from __future__ import annotations

import select
import socket
from collections import deque
from collections.abc import Iterator

import numpy as np

from terrafollow.link.emulator.config import EmulatorConfig
from terrafollow.link.emulator.copter import EmulatedCopter
from terrafollow.link.emulator.faults import in_window
from terrafollow.link.mav import Endpoint, mavlink, mavutil, open_endpoint


class Wire:
    """System 1, component 1 on ``config.listen``; ``open()`` before use, ``close()`` after."""

    def __init__(self, config: EmulatorConfig, copter: EmulatedCopter, rng: np.random.Generator) -> None:
        self.config = config
        self.copter = copter
        self._rng = rng
        self._outbox: deque[tuple[float, mavlink.MAVLink_message]] = deque()
        self.ep: Endpoint | None = None

    def open(self) -> None:
        self.ep = open_endpoint(self.config.listen, source_system=1, source_component=1,
                                key=self.config.signing_key)

    def close(self) -> None:
        if self.ep is not None:
            self.ep.close()

    @property
    def mav(self) -> mavlink.MAVLink:
        """The pymavlink encoder, for ``*_encode`` calls."""
        return self.ep.conn.mav

    def _dropped(self) -> bool:
        f = self.config.faults
        if in_window(f.link_drop_at_s, f.link_drop_for_s, self.copter.mission_time_s, f.link_drop_every_s):
            return True
        return bool(f.loss_fraction) and self._rng.random() < f.loss_fraction

    def receive(self) -> Iterator[mavlink.MAVLink_message]:
        """Every message waiting on the socket that the link faults let through, one at a time (each
        drop is decided when the previous message has been handled)."""
        for msg in self.ep.recv_all():
            if not self._dropped():
                yield msg

    def queue(self, msg: mavlink.MAVLink_message) -> None:
        self._outbox.append((self.copter.t_s + self.config.faults.delay_s, msg))

    def flush(self) -> None:
        """Send every queued message whose delay has passed (unless the link faults drop it)."""
        while self._outbox and self._outbox[0][0] <= self.copter.t_s:
            _, msg = self._outbox.popleft()
            if not self._dropped():
                self.ep.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self.queue(self.mav.statustext_encode(severity, text.encode()[:50]))

    def ack(self, command: int, result: int) -> None:
        self.queue(self.mav.command_ack_encode(command, result, 0, 0, 0, 0))

    def reap_closed_tcp(self) -> None:
        """In ``tcpin:`` server mode, forget a client that hung up so the next one is accepted (as SITL)."""
        conn = self.ep.conn
        port = getattr(conn, "port", None)
        if not isinstance(conn, mavutil.mavtcpin) or port is None:
            return
        try:
            readable, _, _ = select.select([port], [], [], 0)
            closed = bool(readable) and port.recv(1, socket.MSG_PEEK) == b""
        except OSError:
            closed = True
        if closed:
            port.close()
            conn.port = None
            conn.fd = conn.listen.fileno()
            self.copter.event("ground station disconnected")
