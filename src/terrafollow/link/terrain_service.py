"""Ground-station terrain service: answers ArduPilot's TERRAIN_REQUEST with TERRAIN_DATA from the DEM.

ArduPilot with TERRAIN_ENABLE 1 asks the ground station for the 4x4 blocks of its 28 x 32 grids it
lacks (TERRAIN_REQUEST: grid corner, TERRAIN_SPACING, 56-bit mask; at most one request every 2 s,
``AP_Terrain::send_request``), stores each TERRAIN_DATA it gets, and reports its progress
(TERRAIN_REPORT: pending and loaded blocks, terrain height under the vehicle). This service is the
ground-station side, as MAVProxy's terrain module is, with the user's DEM instead of SRTM:

- heights at the grid points where the autopilot uses them (:mod:`terrafollow.terrain.ap_grid`),
  bilinear from the DEM, in EGM96 metres (:mod:`terrafollow.terrain.egm96`), rounded to whole metres;
- a block with any point the DEM does not cover (or a void) is never sent (never 0 m): it is logged
  once, counted, and the autopilot keeps reporting it pending;
- every block requested is sent, oldest request first, within a byte budget (token bucket, link
  seconds from ``clock``): the default 2880 B/s is half of a 57600 baud 8N1 link (5760 B/s), which
  leaves the rest for the flight commands; a block sent within ``resend_after_s`` is in flight and is
  not re-sent for a repeated request, a block asked for again later (a lost reply) is;
- TERRAIN_CHECK: :meth:`TerrainService.check` asks the autopilot for its terrain height at a point and
  the TERRAIN_REPORT that answers is compared with the DEM's grid height there.

The service is a component: the owner feeds it received messages (:meth:`handle`) and calls
:meth:`pump` in its loop; ``serve-terrain`` and ``fly`` both do.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from terrafollow.errors import ConfigurationError
from terrafollow.link.mav import Endpoint, command_long, mavlink
from terrafollow.terrain.ap_grid import (BLOCKS_PER_GRID, FULL_MASK, GRID_SIZE_X, GRID_SIZE_Y, MAVLINK_SIZE, GridBlock,
                                         HeightSampler, gridbit_origin, grid_heights_m, to_int16_m)

SERIAL_57600_BYTES_PER_S = 57600 / 10   # 8N1: 10 bits on the wire per byte
TERRAIN_DATA_FRAME_BYTES = 12 + 43      # MAVLink 2 header 10 + checksum 2 + payload 43 (42 for gridbit 0); + 13 signed
_GRID_CACHE = 64                        # grids of heights kept (a grid is 896 points)


@dataclass(frozen=True)
class TerrainServiceConfig:
    """Budget and behaviour of the terrain service.

    budget_bytes_per_s: link bytes per second the service may spend on TERRAIN_DATA.
    burst_bytes: how far the budget may be spent ahead (token-bucket depth), bytes.
    resend_after_s: a block sent less than this long ago is not re-sent for a repeated request.
    report_interval_s: TERRAIN_REPORT progress is logged at most this often (and when pending reaches 0).
    """

    budget_bytes_per_s: float = SERIAL_57600_BYTES_PER_S / 2
    burst_bytes: int = 4 * TERRAIN_DATA_FRAME_BYTES
    resend_after_s: float = 1.5
    report_interval_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.budget_bytes_per_s >= TERRAIN_DATA_FRAME_BYTES / 10:
            raise ConfigurationError(f"terrain budget must be >= {TERRAIN_DATA_FRAME_BYTES / 10:g} B/s (one block per 10 s), "
                                     f"got {self.budget_bytes_per_s!r}")
        if self.burst_bytes < TERRAIN_DATA_FRAME_BYTES + 13:
            raise ConfigurationError(f"terrain burst must hold one signed TERRAIN_DATA ({TERRAIN_DATA_FRAME_BYTES + 13} bytes)")
        if not (self.resend_after_s >= 0 and self.report_interval_s >= 0):
            raise ConfigurationError("terrain resend_after_s and report_interval_s must be >= 0 s")


@dataclass(frozen=True)
class TerrainReport:
    """One TERRAIN_REPORT: the autopilot's grid state (heights m; spacing 0 = no data at that point)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    spacing_m: int
    terrain_height_m: float
    current_height_m: float
    pending: int
    loaded: int


@dataclass
class TerrainStats:
    """What the service did; bytes are MAVLink frame bytes as sent."""

    requests: int = 0
    blocks_sent: int = 0
    blocks_resent: int = 0
    blocks_uncovered: int = 0
    bytes_sent: int = 0
    first_request_s: float | None = None
    last_send_s: float | None = None
    reports: list[TerrainReport] = field(default_factory=list)   # the vehicle's own, about the ground under it
    checks: list[TerrainReport] = field(default_factory=list)    # answers to TERRAIN_CHECK, about the point asked


@dataclass
class _Grid:
    block: GridBlock
    heights: np.ndarray          # int16 (28, 32)
    valid: np.ndarray            # bool (28, 32)
    uncovered_logged: int = 0    # mask of blocks already reported as not covered


class TerrainService:
    """Answer TERRAIN_REQUEST from ``sample`` (heights in EGM96 m); see the module docstring.

    ``log(text)`` receives one line per event; ``clock()`` gives link seconds (default: monotonic).
    """

    def __init__(self, sample: HeightSampler, note: str, config: TerrainServiceConfig = TerrainServiceConfig(),
                 log: Callable[[str], None] = print, clock: Callable[[], float] = time.monotonic) -> None:
        self.sample = sample
        self.note = note
        self.config = config
        self.log = log
        self.clock = clock
        self.stats = TerrainStats()
        self._grids: OrderedDict[tuple[int, int, int], _Grid] = OrderedDict()
        self._queue: OrderedDict[tuple[int, int, int], int] = OrderedDict()   # grid key -> mask still to send
        self._sent_at: dict[tuple[int, int, int, int], float] = {}
        self._tokens = float(config.burst_bytes)
        self._tokens_t: float | None = None
        self._checks: dict[tuple[int, int], float] = {}
        self._last_logged_report_s = -float("inf")
        self._last_pending: int | None = None
        self._warned_unaligned: set[int] = set()
        log(f"terrain: {note}")

    @classmethod
    def from_terrain(cls, terrain, config: TerrainServiceConfig = TerrainServiceConfig(),
                     log: Callable[[str], None] = print, clock: Callable[[], float] = time.monotonic) -> "TerrainService":
        """A service sampling a :class:`~terrafollow.terrain.Terrain`; refuses DEM datums it cannot convert to EGM96."""
        from terrafollow.terrain.egm96 import ardupilot_sampler

        sample, note = ardupilot_sampler(terrain)
        return cls(sample, note, config, log, clock)

    # ------------------------------------------------------------------ state
    @property
    def queued_blocks(self) -> int:
        """Blocks requested and not yet sent (or skipped as not covered)."""
        return sum(bin(m).count("1") for m in self._queue.values())

    @property
    def pending_checks(self) -> int:
        """TERRAIN_CHECKs sent and not yet answered."""
        return len(self._checks)

    @property
    def last_report(self) -> TerrainReport | None:
        return self.stats.reports[-1] if self.stats.reports else None

    def grid_height_m(self, lat_deg: float, lon_deg: float, spacing_m: int) -> float | None:
        """The height the autopilot should interpolate at a point once its grid holds this service's data."""
        h, ok = grid_heights_m(self.sample, np.array([lat_deg]), np.array([lon_deg]), spacing_m)
        return float(h[0]) if ok[0] else None

    def summary(self) -> str:
        """One line: what was served."""
        s = self.stats
        return (f"terrain: served {s.blocks_sent} blocks ({s.blocks_resent} again), {s.bytes_sent} bytes, for "
                f"{s.requests} requests; {s.blocks_uncovered} blocks outside the DEM not sent")

    # ------------------------------------------------------------------ messages in
    def handle(self, msg: mavlink.MAVLink_message) -> bool:
        """Take a received message; True if it was TERRAIN_REQUEST or TERRAIN_REPORT."""
        kind = msg.get_type()
        if kind == "TERRAIN_REQUEST":
            self._request(msg)
            return True
        if kind == "TERRAIN_REPORT":
            self._report(msg)
            return True
        return False

    def _grid(self, lat_e7: int, lon_e7: int, spacing_m: int) -> _Grid:
        key = (lat_e7, lon_e7, spacing_m)
        grid = self._grids.get(key)
        if grid is not None:
            self._grids.move_to_end(key)
            return grid
        block = GridBlock.from_corner(lat_e7, lon_e7, spacing_m)
        if not block.aligned and spacing_m not in self._warned_unaligned:
            self._warned_unaligned.add(spacing_m)
            self.log(f"terrain: grid corner {lat_e7 * 1e-7:.7f}, {lon_e7 * 1e-7:.7f} is not where ArduPilot 4.1+ puts it "
                     "(older firmware?): its points are offset from the corner as MAVProxy does")
        ix, iy = np.meshgrid(np.arange(GRID_SIZE_X), np.arange(GRID_SIZE_Y), indexing="ij")
        lat, lon = block.point_latlon(ix.ravel(), iy.ravel())
        h, ok = self.sample(lat, lon)
        ok = np.asarray(ok, bool) & np.isfinite(h)
        grid = _Grid(block, to_int16_m(np.where(ok, h, 0.0)).reshape(GRID_SIZE_X, GRID_SIZE_Y),
                     ok.reshape(GRID_SIZE_X, GRID_SIZE_Y))
        self._grids[key] = grid
        if len(self._grids) > _GRID_CACHE:
            self._grids.popitem(last=False)
        return grid

    def _request(self, msg: mavlink.MAVLink_message) -> None:
        now = self.clock()
        st = self.stats
        st.requests += 1
        if st.first_request_s is None:
            st.first_request_s = now
        spacing = int(msg.grid_spacing)
        if spacing <= 0:
            self.log(f"terrain: ignored a TERRAIN_REQUEST with grid spacing {spacing}")
            return
        key = (int(msg.lat), int(msg.lon), spacing)
        mask = int(msg.mask) & FULL_MASK
        for bit in range(BLOCKS_PER_GRID):
            t = self._sent_at.get(key + (bit,))
            if mask >> bit & 1 and t is not None and now - t < self.config.resend_after_s:
                mask &= ~(1 << bit)
        if mask:
            self._queue[key] = self._queue.get(key, 0) | mask

    def _report(self, msg: mavlink.MAVLink_message) -> None:
        now = self.clock()
        rep = TerrainReport(now, msg.lat * 1e-7, msg.lon * 1e-7, int(msg.spacing), float(msg.terrain_height),
                            float(msg.current_height), int(msg.pending), int(msg.loaded))
        if self._checks.pop((int(msg.lat), int(msg.lon)), None) is not None:
            self.stats.checks.append(rep)
            self._log_check(rep)
            return
        self.stats.reports.append(rep)
        changed = (rep.pending == 0) != (self._last_pending == 0)
        if changed or now - self._last_logged_report_s >= self.config.report_interval_s:
            self._last_logged_report_s = now
            where = (f"terrain {rep.terrain_height_m:.1f} m, {rep.current_height_m:.1f} m above it"
                     if rep.spacing_m else "no terrain data under the vehicle yet")
            self.log(f"terrain: autopilot grid: {rep.pending} blocks pending, {rep.loaded} loaded; {where}")
        self._last_pending = rep.pending

    def _log_check(self, rep: TerrainReport) -> None:
        at = f"{rep.lat_deg:.7f}, {rep.lon_deg:.7f}"
        if rep.spacing_m == 0:
            self.log(f"terrain: check {at}: the autopilot has no terrain data there yet")
            return
        ours = self.grid_height_m(rep.lat_deg, rep.lon_deg, rep.spacing_m)
        if ours is None:
            self.log(f"terrain: check {at}: autopilot {rep.terrain_height_m:.1f} m; the DEM does not cover it")
        else:
            diff = round(rep.terrain_height_m - ours, 1) + 0.0   # no "-0.0"
            self.log(f"terrain: check {at}: autopilot {rep.terrain_height_m:.1f} m, DEM on its grid {ours:.1f} m "
                     f"(difference {diff:+.1f} m)")

    # ------------------------------------------------------------------ messages out
    def ask_for_requests(self, ep: Endpoint, interval_s: float = 1.0) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for TERRAIN_REQUEST and TERRAIN_REPORT: ArduPilot maps them to its
        MSG_TERRAIN_REQUEST / MSG_TERRAIN_REPORT slots (older firmware: one MSG_TERRAIN slot sending both,
        in the SRn_EXTRA3 stream), so the autopilot asks even when no other GCS set its stream rates."""
        for msg_id in (mavlink.MAVLINK_MSG_ID_TERRAIN_REQUEST, mavlink.MAVLINK_MSG_ID_TERRAIN_REPORT):
            command_long(ep, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_s * 1e6)

    def check(self, ep: Endpoint, lat_deg: float, lon_deg: float) -> None:
        """Send TERRAIN_CHECK: the autopilot answers with a TERRAIN_REPORT for that point, compared and logged."""
        lat_e7, lon_e7 = int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7))
        self._checks[(lat_e7, lon_e7)] = self.clock()
        ep.send(ep.conn.mav.terrain_check_encode(lat_e7, lon_e7))

    def _refill(self, now: float) -> None:
        if self._tokens_t is not None:
            self._tokens = min(float(self.config.burst_bytes),
                               self._tokens + (now - self._tokens_t) * self.config.budget_bytes_per_s)
        self._tokens_t = now

    def pump(self, ep: Endpoint) -> int:
        """Send queued TERRAIN_DATA blocks the budget allows now; returns how many were sent."""
        now = self.clock()
        self._refill(now)
        frame = TERRAIN_DATA_FRAME_BYTES + (13 if ep.conn.mav.signing.sign_outgoing else 0)
        sent = 0
        while self._queue and self._tokens >= frame:
            key, mask = next(iter(self._queue.items()))
            bit = (mask & -mask).bit_length() - 1
            mask &= ~(1 << bit)
            if mask:
                self._queue[key] = mask
            else:
                del self._queue[key]
            msg = self._block_message(ep, key, bit)
            if msg is None:
                continue
            ep.send(msg)
            nbytes = len(msg.get_msgbuf())
            self._tokens -= nbytes
            st = self.stats
            st.bytes_sent += nbytes
            st.blocks_sent += 1
            if key + (bit,) in self._sent_at:
                st.blocks_resent += 1
            self._sent_at[key + (bit,)] = now
            st.last_send_s = now
            sent += 1
        return sent

    def _block_message(self, ep: Endpoint, key: tuple[int, int, int], bit: int) -> mavlink.MAVLink_message | None:
        grid = self._grid(*key)
        x0, y0 = gridbit_origin(bit)
        sl = (slice(x0, x0 + MAVLINK_SIZE), slice(y0, y0 + MAVLINK_SIZE))
        valid = grid.valid[sl]
        if not valid.all():
            self.stats.blocks_uncovered += 1
            if not grid.uncovered_logged >> bit & 1:
                grid.uncovered_logged |= 1 << bit
                k = int(np.flatnonzero(~valid.ravel())[0])
                lat, lon = grid.block.point_latlon(x0 + k // MAVLINK_SIZE, y0 + k % MAVLINK_SIZE)
                self.log(f"terrain: block {bit} of grid {key[0] * 1e-7:.7f}, {key[1] * 1e-7:.7f} (spacing {key[2]} m) not "
                         f"sent: {int((~valid).sum())} of 16 points are outside the DEM or on voids (first at "
                         f"{float(lat):.6f}, {float(lon):.6f}); the autopilot will report it pending")
            return None
        data = [int(v) for v in grid.heights[sl].ravel()]
        return ep.conn.mav.terrain_data_encode(key[0], key[1], key[2], bit, data)


def attach_to_session(session, terrain, budget_bytes_per_s: float, log: Callable[[str], None]) -> TerrainService:
    """A terrain service riding on ``fly``'s MAVLink session (GUIDED or AUTO): registered as a session
    component, budget in the session's (vehicle) seconds, and the autopilot asked for its requests."""
    service = TerrainService.from_terrain(terrain, TerrainServiceConfig(budget_bytes_per_s), log=log, clock=session.now)
    session.components.append(service)
    service.ask_for_requests(session.ep)
    return service
