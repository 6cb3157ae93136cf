"""Fly a mission over a DEM in simulation: controller + vehicle model + terrain, composed.

One loop serves one vehicle or a whole batch (arrays of shape (N,)): every control period
Ts the vehicle's sensors are read, the controller computes a command from them, the command
is handed to the vehicle as a GUIDED velocity setpoint, and the vehicle model integrates to
the next period. The true state (not the sensed one) is what the log and the metrics show.

Heights are in the DEM's vertical datum throughout. The vehicle starts hovering at the
wanted AGL above the first waypoint. ``world``: the terrain the vehicle flies over when it is not
the map the controller reads (``sim.world``); both loops (compiled and Python) fly it, as the world
enters only the start height and the log. ``rangefinder``: a downward rangefinder measuring the world
each period (``sim.ranging``) into ``Observation.range_m``; such a flight takes the Python loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from terrafollow.control import ControllerParams, ControllerSpec, Observation, Route
from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.geodesy import LocalFrame
from terrafollow.sim import compiled
from terrafollow.sim.log import COLUMN_NAMES, WIND_COLUMNS, WORLD_COLUMNS, FlightLog
from terrafollow.sim.ranging import WorldRangefinder
from terrafollow.sim.world import WorldUnder, check_world, take_off_ground_m
from terrafollow.vehicle import Multicopter, VehicleParams
from terrafollow.vehicle.rangefinder import RangefinderParams
from terrafollow.vehicle.wind import Wind

if TYPE_CHECKING:
    from terrafollow.mission import Mission
    from terrafollow.terrain import Terrain

_RECORDED = tuple(n for n in COLUMN_NAMES if n not in ("lat_deg", "lon_deg"))
_PER_STEP = (*(n for n in _RECORDED if n not in ("ground_m", "agl_m", *WORLD_COLUMNS, *WIND_COLUMNS)), "active")
_CHUNK_PERIODS = 64  # periods collected before one vectorized terrain query and summary update,
_CHUNK_VALUES = 1 << 16  # fewer for large batches: a chunk holds at most this many rows x vehicles


class SimulationError(TerrafollowError):
    """The simulated vehicle left the DEM, or the scenario cannot be flown."""


@dataclass(frozen=True)
class BatchSummary:
    """Per-vehicle figures accumulated during a run; arrays of shape (N,).

    AGL error is true AGL minus wanted AGL (m), above the map; ``world_*`` the same above the world
    (equal without one); ``error_*`` is the controller's error (reference - sensed altitude, m), as the
    paper's Tables 1 and 3 report. Distances in m, times in s, energy in J.
    """

    agl_error_mean_m: NDArray[np.float64]
    agl_error_std_m: NDArray[np.float64]
    agl_error_rms_m: NDArray[np.float64]
    agl_error_max_abs_m: NDArray[np.float64]
    error_mean_m: NDArray[np.float64]
    error_std_m: NDArray[np.float64]
    min_agl_m: NDArray[np.float64]
    time_below_half_agl_s: NDArray[np.float64]
    horizontal_distance_m: NDArray[np.float64]
    vertical_distance_m: NDArray[np.float64]
    flight_time_s: NDArray[np.float64]
    energy_j: NDArray[np.float64]
    completed: NDArray[np.bool_]
    world_agl_error_mean_m: NDArray[np.float64]
    world_agl_error_std_m: NDArray[np.float64]
    world_min_agl_m: NDArray[np.float64]


@dataclass(frozen=True)
class BatchResult:
    """Outcome of :func:`simulate_batch`.

    ``columns`` maps each :data:`~terrafollow.sim.log.COLUMNS` name (except lat/lon, derived on
    demand) to an array (T, N); ``active`` (T, N) is false once a vehicle has completed.
    Empty when the run was made with ``record=False``.
    """

    frame: LocalFrame
    summary: BatchSummary
    columns: dict[str, NDArray[np.float64]] = field(repr=False)
    active: NDArray[np.bool_] = field(repr=False)

    @property
    def n(self) -> int:
        return int(self.summary.completed.shape[0])

    def log(self, i: int = 0) -> FlightLog:
        """Vehicle ``i``'s log up to and including the period it completed, as a :class:`FlightLog`."""
        if not self.columns:
            raise SimulationError("this run was made with record=False: no log was kept")
        rows = np.flatnonzero(self.active[:, i])
        end = int(rows[-1]) + 1 if rows.size else 1
        data = {k: v[:end, i].astype(float) for k, v in self.columns.items()}
        lat, lon = self.frame.to_geodetic(data["east_m"], data["north_m"])
        return FlightLog(lat_deg=np.atleast_1d(lat), lon_deg=np.atleast_1d(lon), **data)


def noise_streams(seed: int | Sequence[int] | None, n: int) -> np.random.Generator | list[np.random.Generator]:
    """One generator for a seed (or None); one per vehicle for N seeds."""
    if seed is None or np.ndim(seed) == 0:
        return np.random.default_rng(seed)
    seeds = list(seed)
    if len(seeds) != n:
        raise SimulationError(f"{len(seeds)} noise seeds for {n} vehicles")
    return [np.random.default_rng(int(s)) for s in seeds]


def constant_ground(height_m: float):
    """Ground function of a plain autopilot: the take-off ground height everywhere (no adjustment)."""
    def ground(east_m: NDArray[np.float64], north_m: NDArray[np.float64]):
        shape = np.shape(east_m)
        return np.full(shape, height_m), np.ones(shape, bool)
    return ground


def _check_route_coverage(terrain: Terrain, mission: Mission, route: Route, frame: LocalFrame,
                          spacing_m: float = 10.0, what: str = "DEM") -> None:
    """Fail before flying when the route itself leaves the DEM (``what``) or crosses a void, naming the first point."""
    points = [route.waypoints_m[:1]]
    for start, unit, length in zip(route.waypoints_m[:-1], route.leg_unit, route.leg_length_m):
        along = np.arange(1, int(np.ceil(length / spacing_m)) + 1) * (length / max(np.ceil(length / spacing_m), 1))
        points.append(start + unit * along[:, None])
    xy = np.concatenate(points)
    _, valid = terrain.heights_local_m(frame, xy[:, 0], xy[:, 1], with_mask=True)
    if not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        dist = float(np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))[i])
        lat, lon = frame.to_geodetic(xy[i, 0], xy[i, 1])
        raise SimulationError(
            f"{mission.path}: the route leaves the {what} or crosses a void {dist:.0f} m along it "
            f"(lat {float(lat):.6f}, lon {float(lon):.6f}); run `terrafollow check` for the whole verdict")


def default_max_time_s(route: Route, params: ControllerSpec) -> float:
    """A generous time limit: the route at a tenth of the commanded speed, plus 5 minutes."""
    speed = float(np.min(np.asarray(params.max_v_hor_mps, float)))
    return 300.0 + 10.0 * route.length_m / max(speed, 0.5)


def simulate_batch(
    terrain: Terrain,
    mission: Mission,
    params: ControllerSpec,
    vehicle: VehicleParams | None = None,
    *,
    n: int = 1,
    adjust: bool = True,
    max_time_s: float | None = None,
    seed: int | Sequence[int] | None = 0,
    record: bool = True,
    progress: bool = False,
    latency_s: Callable[[float], float] | None = None,
    start_agl_m: float | None = None,
    start_velocity_mps: tuple[float, float, float] | None = None,
    controller_vehicle: VehicleParams | None = None,
    world: Terrain | None = None,
    rangefinder: RangefinderParams | None = None,
    wind: Wind | None = None,
) -> BatchResult:
    """Fly ``mission`` over ``terrain`` with N vehicles at once.

    Parameters
    ----------
    terrain, mission : the DEM and the route (navigation waypoints in order).
    params : controller parameters (the paper's ``ControllerParams``, the preview's ``PreviewParams``, any
        :class:`~terrafollow.control.ControllerSpec`); array-valued fields give each vehicle its own value (N,).
    vehicle : vehicle model parameters (default: the calibrated ArduCopter quad).
    n : number of vehicles, N.
    adjust : False flies a plain autopilot holding the take-off altitude (the paper's
        "without adjustment" run): no vertical command (gains 0), so the autopilot's own
        position controller holds the altitude; the error is logged against the take-off
        reference, and the vehicle flies through terrain, which the log shows.
    max_time_s : stop after this simulated time even if not complete (default from route length).
    seed : sensor noise: one seed, one stream shared by every vehicle (common random numbers: a
        vehicle's noise does not depend on its batch); N seeds, one stream each; None: fresh entropy.
    record : keep every row (needed for logs and figures); False keeps only the summary.
    progress : show a progress bar of the route flown (by vehicle 0) on stderr.
    latency_s : command latency (s) as a function of the time (s) the command is sent; default the
        vehicle's constant ``command_latency_s`` (a replay passes the latency a real flight logged).
    start_agl_m, start_velocity_mps : the state at the first waypoint (default: hovering at the
        wanted AGL); east/north/up m/s.
    controller_vehicle : the vehicle the controller plans with (default ``vehicle``): a replay builds the
        controller with the one the real flight's controller had, and flies the model ``vehicle``.
    world : the terrain the vehicle flies over (default: the map, ``terrain``); the controller reads
        ``terrain``. The start AGL is above the world's ground (a take-off is from the real ground);
        the log's ``world_*`` columns and the summary's ``world_*`` figures are above it.
    rangefinder : a downward rangefinder on every vehicle, read against the world (``terrain`` without
        one) each period into ``Observation.range_m`` and the log's ``range_m`` (NaN without one). The
        compiled loop serves the paper's controller without a rangefinder; with one, every controller
        flies the Python loop (the same arithmetic, slower for one vehicle).
    wind : the air every vehicle flies in (default still air): the drag acts on the airspeed.
    """
    vehicle = vehicle or VehicleParams()
    frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
    route = Route.from_mission(mission, frame)
    take_off_ground_m(terrain, mission, "DEM", SimulationError)
    _check_route_coverage(terrain, mission, route, frame)
    if world is not None:
        check_world(terrain, world)
        _check_route_coverage(world, mission, route, frame, what="world")
    home_ground_m = take_off_ground_m(terrain if world is None else world, mission, "world", SimulationError)
    if adjust:
        ctrl = params.build(route, terrain.local_ground(frame), n, vehicle=controller_vehicle or vehicle,
                            cell_m=terrain.cell_size_m)
    else:  # a plain autopilot holds its take-off altitude: above the real ground, no map in it
        ctrl = params.hold_altitude().build(route, constant_ground(home_ground_m), n)
    target_agl = np.broadcast_to(np.asarray(params.target_agl_m, float), (n,))
    start = np.zeros((n, 3))
    start[:, 2] = home_ground_m + (target_agl if start_agl_m is None else start_agl_m)
    velocity = None if start_velocity_mps is None else np.broadcast_to(np.asarray(start_velocity_mps, float), (n, 3))
    veh = Multicopter(vehicle, start, velocity, wind=wind)
    rng = noise_streams(seed, n)
    period = params.period_s
    limit_s = default_max_time_s(route, params) if max_time_s is None else float(max_time_s)
    steps = int(np.ceil(limit_s / period))

    acc = _Accumulator(n, target_agl, period)
    acc_world = _Accumulator(n, target_agl, period)
    kept: dict[str, list[NDArray[np.float64]]] = {k: [] for k in (*_RECORDED, "active")}
    bar = _progress(progress, route.length_m)

    fast = compiled.supports(ctrl, veh) and rangefinder is None
    ranger = None if rangefinder is None else WorldRangefinder(rangefinder, world or terrain, frame, seed)
    # the compiled loop samples the terrain in compiled calls too: the reference's heights to the last bit
    local_ground = terrain.compiled_ground(frame) if fast else terrain.local_ground(frame)
    world_under = WorldUnder(world, frame, fast, mission.path, SimulationError)

    def flush(rows: dict[str, NDArray[np.float64]]) -> None:
        """Terrain under the vehicles and the summary for the periods (K, N) collected since the last flush."""
        if not rows["t_s"].shape[0]:
            return
        under, valid = local_ground(rows["east_m"], rows["north_m"])
        bad = rows["active"] & ~valid
        if bad.any():
            r, i = (int(x[0]) for x in np.nonzero(bad))
            lat, lon = frame.to_geodetic(rows["east_m"][r, i], rows["north_m"][r, i])
            raise SimulationError(
                f"{mission.path}: vehicle {i} at t={rows['t_s'][r, i]:.1f} s flew over ground the DEM does not cover "
                f"or a void (lat {float(lat):.6f}, lon {float(lon):.6f}); run `terrafollow check` first")
        rows["ground_m"] = under
        rows["agl_m"] = rows["alt_m"] - under
        if wind is None:
            rows["wind_speed_mps"], rows["wind_from_deg"] = np.zeros(under.shape), np.zeros(under.shape)
        else:  # the steady wind in force at each row (a gust front changes it)
            rows["wind_speed_mps"], rows["wind_from_deg"] = wind.steady_at(rows["t_s"])
        world_under.add(rows)
        acc.add(rows)
        acc_world.add({**rows, "agl_m": rows["world_agl_m"]})
        if record:
            for key, value in rows.items():
                kept[key].append(value)
        if bar is not None:
            bar.update(min(float(acc.hdist[0]), bar.total) - bar.n)

    chunk = max(1, min(_CHUNK_PERIODS, _CHUNK_VALUES // n))
    try:
        if fast:
            active = _fly_compiled(veh, ctrl, local_ground if adjust else ctrl.ground, rng, steps, period, latency_s,
                                   acc, flush, chunk)
        else:
            active = _fly_python(veh, ctrl, rng, steps, period, latency_s, acc, flush, chunk, ranger)
    finally:
        if bar is not None:
            bar.close()
    acc.finish(active, steps * period, timed_out=True)
    columns = {k: np.concatenate(v).astype(float) for k, v in kept.items() if k != "active"} if record else {}
    active_arr = np.concatenate(kept["active"]).astype(bool) if record else np.zeros((0, n), bool)
    return BatchResult(frame=frame, summary=acc.summary(acc_world), columns=columns, active=active_arr)


def _fly_python(veh, ctrl, rng, steps: int, period: float, latency_s, acc: _Accumulator, flush,
                chunk_periods: int, ranger: WorldRangefinder | None = None) -> NDArray[np.bool_]:
    """The control loop on any controller and vehicle, ``flush`` every ``chunk_periods`` periods;
    returns which vehicles are still active. ``ranger``: the rangefinder read into each Observation."""
    n = veh.n
    chunk: dict[str, list[NDArray[np.float64]]] = {k: [] for k in _PER_STEP}

    def rows() -> dict[str, NDArray[np.float64]]:
        out = {k: np.stack(v) if v else np.zeros((0, n)) for k, v in chunk.items()}
        for v in chunk.values():
            v.clear()
        return out

    active = np.ones(n, bool)
    for k in range(steps):
        sensed = veh.sense(rng)
        range_m, beam_e, beam_n = (None, None, None) if ranger is None else ranger.read(veh)
        cmd = ctrl.step(Observation(sensed.position_m[:, 0], sensed.position_m[:, 1], sensed.alt_m, range_m, beam_e,
                                    beam_n))
        veh.set_velocity_command(np.column_stack([cmd.v_east_mps, cmd.v_north_mps, cmd.v_up_mps]),
                                 None if latency_s is None else latency_s(k * period))
        pos, vel = veh.position_m, veh.velocity_mps
        for key, value in (
            ("t_s", np.full(n, k * period)), ("east_m", pos[:, 0]), ("north_m", pos[:, 1]), ("alt_m", pos[:, 2]),
            ("error_m", cmd.error_m), ("reference_m", cmd.reference_m), ("v_cmd_east_mps", cmd.v_east_mps),
            ("v_cmd_north_mps", cmd.v_north_mps), ("v_cmd_up_mps", cmd.v_up_mps), ("v_east_mps", vel[:, 0]),
            ("v_north_mps", vel[:, 1]), ("v_up_mps", vel[:, 2]), ("power_w", veh.power_w),
            ("energy_j", veh.energy_j), ("waypoint_index", cmd.waypoint_index),
            ("horizontal_stop", cmd.horizontal_stop), ("cross_track_m", cmd.cross_track_m), ("active", active),
            ("range_m", np.full(n, np.nan) if range_m is None else range_m),
        ):
            chunk[key].append(value)
        acc.finish(active & cmd.complete, k * period)
        active = active & ~cmd.complete
        if not active.any():
            break
        if len(chunk["t_s"]) == chunk_periods:
            flush(rows())
        veh.advance(period)
    flush(rows())
    return active


def _fly_compiled(veh, ctrl, ground, rng, steps: int, period: float, latency_s, acc: _Accumulator, flush,
                  chunk_periods: int) -> NDArray[np.bool_]:
    """``_fly_python`` for the paper's controller on the compiled vehicle, in compiled calls (``sim.compiled``);
    ``ground`` answers the controller's terrain queries in place of ``ctrl.ground`` (the same heights)."""
    loop = compiled.CompiledLoop(veh, ctrl, rng, chunk_periods)
    n = veh.n
    active = np.ones(n, bool)
    default_latency = veh.params.command_latency_s
    r = 0

    def rows(count: int) -> dict[str, NDArray[np.float64]]:
        out = {key: loop.rows[c, :count].copy() for c, key in enumerate(compiled.ROW)}
        out["active"] = loop.active_rows[:count].copy()
        out["range_m"] = np.full((count, n), np.nan)  # no rangefinder on this loop
        return out

    for k in range(steps):
        latency = default_latency if latency_s is None else _checked_latency(latency_s(k * period))
        if not loop.period(r, k * period, latency, ground, active, acc.flight_time_s, acc.completed):
            r += 1
            break
        r += 1
        if r == chunk_periods:
            flush(rows(r))
            r = 0
        loop.advance(period)
    flush(rows(r))
    loop.close()
    return active


def _checked_latency(latency_s: float) -> float:
    latency = float(latency_s)
    if not latency >= 0 or not np.isfinite(latency):
        raise ConfigurationError(f"command latency must be finite and >= 0 s, got {latency_s!r}")
    return latency


@dataclass(frozen=True)
class SimulationResult:
    """One simulated flight: its log, summary figures (scalars) and whether it completed."""

    log: FlightLog
    summary: BatchSummary
    completed: bool
    frame: LocalFrame


def simulate(terrain: Terrain, mission: Mission, params: ControllerSpec | None = None,
             vehicle: VehicleParams | None = None, *, adjust: bool = True, max_time_s: float | None = None,
             seed: int | None = 0, progress: bool = False, world: Terrain | None = None,
             rangefinder: RangefinderParams | None = None, wind: Wind | None = None) -> SimulationResult:
    """Fly ``mission`` with one vehicle; see :func:`simulate_batch` for the parameters."""
    params = params or ControllerParams()
    for f in fields(params):
        if np.ndim(getattr(params, f.name)) != 0:
            raise SimulationError(f"simulate flies one vehicle: {f.name} must be a scalar (use simulate_batch)")
    result = simulate_batch(terrain, mission, params, vehicle, n=1, adjust=adjust, max_time_s=max_time_s,
                            seed=seed, record=True, progress=progress, world=world, rangefinder=rangefinder, wind=wind)
    return SimulationResult(log=result.log(0), summary=result.summary,
                            completed=bool(result.summary.completed[0]), frame=result.frame)


class _Accumulator:
    """Running per-vehicle sums for :class:`BatchSummary`, updated from chunks of rows (K, N)."""

    def __init__(self, n: int, target_agl_m: NDArray[np.float64], period_s: float) -> None:
        self.target = target_agl_m
        self.period_s = period_s
        self.count = np.zeros(n)
        self.sum = np.zeros(n)
        self.sq = np.zeros(n)
        self.err_count = np.zeros(n)
        self.err_sum = np.zeros(n)
        self.err_sq = np.zeros(n)
        self.max_abs = np.zeros(n)
        self.min_agl = np.full(n, np.inf)
        self.below_half_s = np.zeros(n)
        self.hdist = np.zeros(n)
        self.vdist = np.zeros(n)
        self.energy_j = np.zeros(n)
        self.flight_time_s = np.full(n, np.nan)
        self.completed = np.zeros(n, bool)

    def add(self, rows: dict[str, NDArray[np.float64]]) -> None:
        active = rows["active"]
        w = active.astype(float)
        agl = rows["agl_m"]
        dev = agl - self.target
        self.count += w.sum(axis=0)
        self.sum += (w * dev).sum(axis=0)
        self.sq += (w * dev * dev).sum(axis=0)
        self.max_abs = np.maximum(self.max_abs, np.where(active, np.abs(dev), 0.0).max(axis=0))
        self.min_agl = np.minimum(self.min_agl, np.where(active, agl, np.inf).min(axis=0))
        self.below_half_s += (w * (agl < 0.5 * self.target)).sum(axis=0) * self.period_s
        error = rows["error_m"]
        finite = active & np.isfinite(error)
        e = np.where(finite, error, 0.0)
        self.err_count += finite.sum(axis=0)
        self.err_sum += e.sum(axis=0)
        self.err_sq += (e * e).sum(axis=0)
        # distance flown over each period, from the velocity at its start
        self.hdist += (w * np.hypot(rows["v_east_mps"], rows["v_north_mps"])).sum(axis=0) * self.period_s
        self.vdist += (w * np.abs(rows["v_up_mps"])).sum(axis=0) * self.period_s
        # energy is cumulative: its value on the last active row is the largest on active rows
        self.energy_j = np.maximum(self.energy_j, np.where(active, rows["energy_j"], 0.0).max(axis=0))

    def finish(self, done: NDArray[np.bool_], t_s: float, timed_out: bool = False) -> None:
        new = done & np.isnan(self.flight_time_s)
        self.flight_time_s = np.where(new, t_s, self.flight_time_s)
        if not timed_out:
            self.completed |= new

    def summary(self, world: _Accumulator | None = None) -> BatchSummary:
        """The figures; ``world``: the accumulator of the rows over the world (default: this one, no world)."""
        world = world or self
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(self.sq / self.count)
            emean = self.err_sum / self.err_count
            estd = np.sqrt(np.maximum(self.err_sq / self.err_count - emean**2, 0.0))
        return BatchSummary(
            **self._agl_figures(""), agl_error_rms_m=rms, agl_error_max_abs_m=self.max_abs,
            error_mean_m=emean, error_std_m=estd, time_below_half_agl_s=self.below_half_s,
            horizontal_distance_m=self.hdist, vertical_distance_m=self.vdist, flight_time_s=self.flight_time_s,
            energy_j=self.energy_j, completed=self.completed.copy(), **world._agl_figures("world_"),
        )

    def _agl_figures(self, prefix: str) -> dict[str, NDArray[np.float64]]:
        """AGL error mean and std and the minimum AGL, keys named with ``prefix``."""
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.sum / self.count
            std = np.sqrt(np.maximum(self.sq / self.count - mean**2, 0.0))
        return {f"{prefix}agl_error_mean_m": mean, f"{prefix}agl_error_std_m": std, f"{prefix}min_agl_m": self.min_agl}


def _progress(enabled: bool, route_length_m: float):
    """Progress bar over the route length flown by vehicle 0, on stderr."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=round(route_length_m, 1), unit="m", desc="simulating", leave=False,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} m [{elapsed}<{remaining}]")
