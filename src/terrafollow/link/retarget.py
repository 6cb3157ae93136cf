"""Re-targeting a GUIDED flight: new routes handed to a running ``fly``, and where they come from.

Two sources, both polled every control tick without blocking the setpoint stream:

* :class:`GcsMissionWatcher`: a ground station on the same link (behind a router) uploads a
  mission to the autopilot. The autopilot's MISSION_ACK ACCEPTED, or a change of the mission size
  in MISSION_CURRENT, shows a new mission was stored; the watcher then reads it back from the
  autopilot (MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item, re-requested after 1.5 s, up to 5
  times; our MISSION_ACK at the end), one request per tick, and turns the items into a route with
  the mission readers' rules (:func:`terrafollow.mission.mavlink_items.convert_items`).
* :class:`ControlSocket`: a local UNIX datagram socket; a client (``terrafollow retarget``) sends
  ``route <path of a mission file>`` and gets back ``accepted: ...`` or ``refused: <why>``.

``fly`` checks each new route from the vehicle's position (the same pre-flight check as at the
start, on the remaining route) and swaps the controller's route only if it passes; a refused route
keeps the current one, and the reason is printed and answered.
"""

from __future__ import annotations

import math
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from terrafollow.errors import TerrafollowError
from terrafollow.link.mav import Endpoint, mavlink
from terrafollow.link.session import Printer
from terrafollow.mission import AltitudeFrame, Mission, Waypoint, load_mission
from terrafollow.mission.mavlink_items import MissionItem, convert_items

TIMEOUT_S = 1.5
RETRIES = 5


@dataclass(frozen=True)
class RouteRequest:
    """A new route: the mission, where it came from, and how to answer (``reply(text)``)."""

    mission: Mission
    source: str
    reply: Callable[[str], None]


def from_current_position(mission: Mission, lat_deg: float, lon_deg: float) -> Mission:
    """The remaining route: the vehicle's position, then ``mission``'s waypoints."""
    here = Waypoint(float(lat_deg), float(lon_deg), None, AltitudeFrame.UNSPECIFIED, None, "current position")
    return Mission(path=mission.path, waypoints=(here, *mission.waypoints), name=mission.name, format=mission.format,
                   default_speed_mps=mission.default_speed_mps)


class GcsMissionWatcher:
    """A session component: notices a mission stored by a ground station and downloads it, non-blocking."""

    def __init__(self, now: Callable[[], float], out: Printer) -> None:
        self.now = now
        self.out = out
        self._total: int | None = None
        self._pending = False
        self._count: int | None = None
        self._items: list[MissionItem] = []
        self._asked_t = -math.inf
        self._tries = 0
        self._downloading = False
        self._done: Mission | None = None
        self.downloads = 0

    # SessionComponent
    def handle(self, msg) -> bool:
        kind = msg.get_type()
        if kind == "MISSION_ACK" and not self._downloading:
            if msg.type == mavlink.MAV_MISSION_ACCEPTED and getattr(msg, "mission_type", 0) == 0:
                self._pending = True
            return True
        if kind == "MISSION_CURRENT":
            total = int(msg.total)
            if self._total is not None and total != self._total and not self._downloading:
                self._pending = True
            self._total = total
            return True
        if not self._downloading:
            return False
        if kind == "MISSION_COUNT" and self._count is None and getattr(msg, "mission_type", 0) == 0:
            self._count = int(msg.count)
            self._tries = 0
            self._asked_t = -math.inf
            return True
        if kind == "MISSION_ITEM_INT" and self._count is not None and int(msg.seq) == len(self._items):
            self._items.append(MissionItem(int(msg.seq), int(msg.command), int(msg.frame),
                                           (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                                            msg.x * 1e-7, msg.y * 1e-7, float(msg.z)), f"item {int(msg.seq)}"))
            self._tries = 0
            self._asked_t = -math.inf
            return True
        return False

    def pump(self, ep: Endpoint) -> int:
        if self._pending and not self._downloading:
            self._pending, self._downloading = False, True
            self._count, self._items, self._tries, self._asked_t = None, [], 0, -math.inf
        if not self._downloading:
            return 0
        mav = ep.conn.mav
        if self._count is not None and len(self._items) == self._count:
            ep.send(mav.mission_ack_encode(ep.target_system, ep.target_component, mavlink.MAV_MISSION_ACCEPTED, 0))
            self._downloading = False
            self._total = self._count
            self._finish()
            return 1
        if self.now() - self._asked_t < TIMEOUT_S:
            return 0
        self._tries += 1
        if self._tries > RETRIES + 1:
            self._downloading = False
            self.out("new mission on the autopilot could not be read back (no answer); keeping the current route")
            return 0
        self._asked_t = self.now()
        if self._count is None:
            ep.send(mav.mission_request_list_encode(ep.target_system, ep.target_component, 0))
        else:
            ep.send(mav.mission_request_int_encode(ep.target_system, ep.target_component, len(self._items), 0))
        return 1

    def _finish(self) -> None:
        self.downloads += 1
        items = self._items[1:]  # seq 0 is home
        path = "mission uploaded to the autopilot"
        try:
            self._done = convert_items(items, path, None).mission(path, "mavlink", None)
        except TerrafollowError as exc:
            self.out(f"new mission on the autopilot is not a route terrafollow can follow ({exc}); keeping the current one")

    def take(self) -> Mission | None:
        done, self._done = self._done, None
        return done


class ControlSocket:
    """A UNIX datagram socket at ``path`` taking ``route <mission file>`` requests; answers each."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            self.path.unlink()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(os.fspath(self.path))
        self.sock.setblocking(False)

    def poll(self) -> list[RouteRequest | tuple[str, Callable[[str], None]]]:
        """Requests waiting: RouteRequests, or (error text, reply) for those that are not valid."""
        out: list = []
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return out

            def reply(text: str, addr=addr) -> None:
                if addr:
                    try:
                        self.sock.sendto(text.encode()[:4000], addr)
                    except OSError:
                        pass

            text = data.decode("utf-8", "replace").strip()
            verb, _, arg = text.partition(" ")
            if verb != "route" or not arg:
                out.append((f"refused: unknown request {text[:60]!r} (expected 'route <mission file>')", reply))
                continue
            try:
                out.append(RouteRequest(load_mission(arg.strip()), f"control socket: {arg.strip()}", reply))
            except TerrafollowError as exc:
                out.append((f"refused: {exc}", reply))

    def close(self) -> None:
        self.sock.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


class Retargeter:
    """The route sources of one flight; ``poll()`` each tick gives the new routes waiting."""

    def __init__(self, watcher: GcsMissionWatcher | None, control: ControlSocket | None) -> None:
        self.watcher = watcher
        self.control = control

    def poll(self) -> list[RouteRequest]:
        out: list[RouteRequest] = []
        if self.watcher is not None:
            mission = self.watcher.take()
            if mission is not None:
                out.append(RouteRequest(mission, "mission uploaded to the autopilot by the ground station",
                                        lambda text: None))
        if self.control is not None:
            for request in self.control.poll():
                if isinstance(request, RouteRequest):
                    out.append(request)
                else:
                    text, reply = request
                    reply(text)
        return out

    def close(self) -> None:
        if self.control is not None:
            self.control.close()


def send_route(socket_path: Path, mission_path: Path, timeout_s: float = 10.0) -> str:
    """Hand ``mission_path`` to the ``fly`` listening on ``socket_path``; its answer."""
    client_path = Path(f"{socket_path}.client-{os.getpid()}")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        if client_path.exists():
            client_path.unlink()
        sock.bind(os.fspath(client_path))
        sock.settimeout(timeout_s)
        try:
            sock.sendto(f"route {Path(mission_path).resolve()}".encode(), os.fspath(socket_path))
            return sock.recv(4096).decode()
        except (FileNotFoundError, ConnectionRefusedError):
            raise TerrafollowError(f"{socket_path}: no terrafollow fly listening there") from None
        except socket.timeout:
            raise TerrafollowError(f"{socket_path}: no answer within {timeout_s:g} s") from None
    finally:
        sock.close()
        if client_path.exists():
            client_path.unlink()
