"""MAVLink 2 plumbing shared by ``fly`` and the emulator: connection, signing, tlog, commands.

Everything here follows behaviour ArduCopter documents (ardupilot.org "Copter Commands in Guided
Mode", mavlink.io common message set); mode numbers are ArduCopter's ``Mode::Number``
(ArduCopter/mode.h).
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import threading
import time
from dataclasses import dataclass, field

from pymavlink import mavutil  # MAVLink 2 framing: terrafollow/__init__ sets MAVLINK20 before any import of it

from terrafollow.errors import ConfigurationError, LinkError

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

# ArduCopter custom_mode numbers (ArduCopter/mode.h, enum class Mode::Number).
COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
}
MODE_NAMES: dict[int, str] = {v: k for k, v in COPTER_MODES.items()}
GUIDED = COPTER_MODES["GUIDED"]

# POSITION_TARGET_TYPEMASK bits set = field ignored: x, y, z (bits 0-2), ax, ay, az (6-8),
# yaw (10), yaw rate (11); velocity bits 3-5 clear, force bit 9 clear. = 3527, the value
# ArduCopter 4.7 SITL accepts as "velocity only".
VELOCITY_ONLY_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
assert VELOCITY_ONLY_TYPE_MASK == 3527

MAV_RESULT_NAMES: dict[int, str] = {
    mavlink.MAV_RESULT_ACCEPTED: "ACCEPTED", mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
    mavlink.MAV_RESULT_DENIED: "DENIED", mavlink.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED",
    mavlink.MAV_RESULT_FAILED: "FAILED", mavlink.MAV_RESULT_IN_PROGRESS: "IN_PROGRESS",
}

_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


def signing_key(text: str) -> bytes:
    """32-byte MAVLink 2 signing secret from 64 hex digits, or sha256 of a passphrase (as MAVProxy's
    ``signing setup`` and Mission Planner derive it)."""
    if not text:
        raise ConfigurationError("signing key: empty; give 64 hex digits or a passphrase")
    if _HEX_KEY.match(text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


SYNC_INTERVAL_S = 1.0
"""Flight logs are fsync'ed this often (wall s) while written: a power cut loses at most this much."""


class DurableWriter:
    """A log file written one whole record at a time, flushed to the kernel at once (``kill -9`` of
    ``fly`` loses nothing already written: each record reaches the kernel in one ``write``), and
    fsync'ed every ``SYNC_INTERVAL_S`` by a background thread and at close (a power cut or kernel
    crash loses at most that much). fsync stays off the control loop: on a busy disk or an SD card
    it can block for hundreds of milliseconds."""

    def __init__(self, fh) -> None:
        self.fh = fh
        self._dirty = threading.Event()
        self._closing = threading.Event()
        self._syncer = threading.Thread(target=self._sync_loop, name="terrafollow-log-sync", daemon=True)
        self._syncer.start()

    def record(self, data) -> None:
        """Write one whole record and push it to the kernel."""
        self.fh.write(data)
        self.fh.flush()
        self._dirty.set()

    def _sync_loop(self) -> None:
        while not self._closing.wait(SYNC_INTERVAL_S):
            if self._dirty.is_set():
                self._dirty.clear()
                try:
                    os.fsync(self.fh.fileno())
                except (OSError, ValueError):  # the disk went away: the writes themselves will say so
                    return

    def close(self) -> None:
        self._closing.set()
        self._syncer.join()
        if not self.fh.closed:
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()


class TLog:
    """A MAVProxy-style telemetry log: each message as an 8-byte big-endian µs timestamp + raw frame,
    both directions, so ``mavutil.mavlink_connection(path)`` (MAVExplorer, mavlogdump) reads it.
    Each record is one ``write`` (timestamp and frame together), so a killed ``fly`` never leaves half."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._out = DurableWriter(open(path, "wb"))

    def write(self, msgbuf: bytes) -> None:
        self._out.record(struct.pack(">Q", int(time.time() * 1e6) & ~3) + bytes(msgbuf))

    def close(self) -> None:
        self._out.close()


@dataclass
class Endpoint:
    """A pymavlink connection plus optional tlog; ``send`` logs what it sends."""

    conn: mavutil.mavfile
    tlog: TLog | None = None
    target_system: int = 1
    target_component: int = 1
    sent: int = field(default=0)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.conn.mav.send(msg)
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    def recv_all(self) -> list[mavlink.MAVLink_message]:
        """Every complete message waiting on the socket, without blocking; logged to the tlog."""
        out = []
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return out
            if msg.get_type() == "BAD_DATA":
                continue
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            out.append(msg)

    def close(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.tlog is not None:
                self.tlog.close()


def open_endpoint(url: str, *, source_system: int, source_component: int, key: bytes | None = None,
                  tlog_path: str | os.PathLike[str] | None = None, baud: int = 57600) -> Endpoint:
    """Open any pymavlink connection string (``/dev/ttyAMA0,57600``, ``udpin:0.0.0.0:14550``,
    ``tcp:127.0.0.1:5760``, ``tcpin:...``, ``udpout:...``) speaking MAVLink 2, optionally signed.

    With a key, outgoing messages are signed and unsigned or wrongly signed incoming ones are
    dropped (pymavlink ``setup_signing`` without an unsigned callback)."""
    device, _, rate = url.partition(",")
    if rate:
        try:
            baud = int(rate)
        except ValueError:
            raise ConfigurationError(f"connection {url!r}: baud rate {rate!r} is not an integer") from None
    try:
        conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                          source_component=source_component, autoreconnect=False,
                                          robust_parsing=True)
    except (OSError, ValueError) as exc:
        raise LinkError(f"cannot open MAVLink connection {url!r}: {exc}") from None
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    tlog = TLog(tlog_path) if tlog_path is not None else None
    return Endpoint(conn=conn, tlog=tlog)


def command_long(ep: Endpoint, command: int, *params: float) -> None:
    """Send COMMAND_LONG to the target with up to 7 parameters (missing ones 0)."""
    p = list(params) + [0.0] * (7 - len(params))
    ep.send(ep.conn.mav.command_long_encode(ep.target_system, ep.target_component, command, 0, *p))


def encode_velocity(ep: Endpoint, time_boot_ms: int, v_north_mps: float, v_east_mps: float,
                    v_down_mps: float) -> mavlink.MAVLink_message:
    """SET_POSITION_TARGET_GLOBAL_INT, velocity only (type_mask 3527), frame GLOBAL_RELATIVE_ALT_INT,
    NED velocities in m/s (down positive)."""
    return ep.conn.mav.set_position_target_global_int_encode(
        time_boot_ms & 0xFFFFFFFF, ep.target_system, ep.target_component,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, VELOCITY_ONLY_TYPE_MASK,
        0, 0, 0.0, float(v_north_mps), float(v_east_mps), float(v_down_mps), 0.0, 0.0, 0.0, 0.0, 0.0)


def param_name(msg: mavlink.MAVLink_message) -> str:
    """PARAM_VALUE/PARAM_SET param_id as a str (pymavlink gives str or bytes, NUL-padded)."""
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")
