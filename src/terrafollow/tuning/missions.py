"""Mission-level tuning: sets of missions over DEMs, generated routes, and the batched mission evaluator.

A :class:`MissionCase` is one mission over one DEM (paths, so a case travels to another process or a
Dask worker and is opened there). A sweep over missions is cut into one chunk per case: all
configurations (``kp``, ``kd``, ``look_ahead_m``) of a sweep fly that case as the vehicles of one
``terrafollow.sim.simulator.simulate_batch`` (its cost per control period barely grows with the
number of vehicles), and the cases are spread over the cores or the Dask workers.

Score of one configuration on one case (lower is better)::

    s = agl_rms_m + time_weight_m * (flight_time_s / ideal_time_s - 1)

``agl_rms_m`` is the RMS of true AGL minus wanted AGL over the flight (m); ``ideal_time_s`` is the
route length at the speed the vehicle can hold (the commanded horizontal speed, or the vehicle's
lean-limited top speed at the start altitude if lower). The time term is the paper's "mission time" side of
the trade-off: the horizontal stop rule (vertical speed above 90 % of its limit) lengthens a flight
when the gains ask for steep climbs. ``time_weight_m = 10`` makes a 10 % longer flight cost as much
as 1 m of RMS AGL error. A flight that touches the ground (true AGL <= 0) or does not finish scores
inf. A set's score is the mean over its cases.

Sensor noise matters: the derivative term amplifies barometer noise (Kd * noise / Ts), so one
flight's score is noisy. Each configuration is therefore flown by ``replicates`` vehicles with
independent noise in the same batch (nearly free: the per-period cost hardly grows with N), and
their figures are averaged. Replicate r of every configuration flies the noise of seed ``seed + r``
(common random numbers across configurations; replicate 0 is ``simulate --seed SEED``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from terrafollow.control.pd import PAPER_KD, PAPER_KP
from terrafollow.control.preview import vertical_lead_s
from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.geodesy import LocalFrame, distance_m
from terrafollow.mission import load_mission
from terrafollow.mission.model import AltitudeFrame, Mission, Waypoint
from terrafollow.sim.simulator import SimulationError, simulate_batch
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.tuning.sweep import Config, Row, config_key, run_sweep
from terrafollow.vehicle import VehicleParams, max_level_speed_mps
from terrafollow.vehicle.wind import Wind

BUILTIN_DEM = "builtin"
"""DEM name of matplotlib's Jacksboro DEM (``terrafollow.terrain.builtin_terrain``)."""


@dataclass(frozen=True)
class MissionCase:
    """One mission over one DEM.

    ``dem`` is a tuple of DEM paths (tiles of one mosaic) or ``(BUILTIN_DEM,)``; ``mission`` is a
    mission file path, or ``waypoints`` gives the route as ((lat_deg, lon_deg), ...) for generated
    routes. ``target_agl_m``: wanted height above ground (m).
    """

    name: str
    dem: tuple[str, ...]
    mission: str | None = None
    waypoints: tuple[tuple[float, float], ...] = ()
    target_agl_m: float = 40.0

    def __post_init__(self) -> None:
        if (self.mission is None) == (len(self.waypoints) == 0):
            raise ConfigurationError(f"mission case {self.name!r}: give either a mission file or waypoints")
        if not self.target_agl_m > 0:
            raise ConfigurationError(f"mission case {self.name!r}: target AGL must be > 0 m")

    def load(self):  # -> terrafollow.mission.Mission
        """The mission (file read, or generated waypoints at ``target_agl_m`` above terrain)."""

        if self.mission is not None:
            return load_mission(self.mission)
        wps = tuple(Waypoint(lat_deg=lat, lon_deg=lon, alt_m=self.target_agl_m, alt_frame=AltitudeFrame.TERRAIN,
                             speed_mps=None, source=f"generated waypoint {i}")
                    for i, (lat, lon) in enumerate(self.waypoints))
        return Mission(path=f"generated:{self.name}", waypoints=wps, name=self.name, format="generated")


@functools.lru_cache(maxsize=8)
def open_terrain(dem: tuple[str, ...]):  # -> terrafollow.terrain.Terrain
    """Open a DEM once per process (workers keep it between chunks)."""

    if dem == (BUILTIN_DEM,):
        return builtin_terrain()
    return Terrain.open(list(dem))


@functools.lru_cache(maxsize=64)
def _load(case: MissionCase):
    return case.load()


def random_routes(dem: tuple[str, ...], count: int, *, seed: int, legs: int = 2, leg_m: float = 700.0,
                  margin_m: float = 250.0, target_agl_m: float = 40.0, prefix: str = "gen",
                  sample_m: float = 30.0) -> list[MissionCase]:
    """``count`` random routes of ``legs`` straight legs of ``leg_m`` metres, inside the DEM's valid data.

    Deterministic for a seed. Each leg turns by up to 90 degrees; every point within ``margin_m`` of
    the route (sampled every ``sample_m``, also sideways) must be valid DEM data, so a vehicle that
    overshoots a corner stays over covered ground.
    """

    terrain = open_terrain(tuple(dem))
    west, south, east, north = terrain.bounds_wgs84
    diagonal_m = float(distance_m(south, west, north, east))
    rng = np.random.default_rng(seed)
    cases: list[MissionCase] = []
    attempts = 0
    while len(cases) < count:
        attempts += 1
        if leg_m + 2 * margin_m > diagonal_m or attempts > 200 * count:
            raise ConfigurationError(f"{dem}: could not place {count} routes of {legs} x {leg_m:g} m inside the DEM "
                                     f"(its bounds span {diagonal_m:.0f} m corner to corner)")
        lat0 = rng.uniform(south, north)
        lon0 = rng.uniform(west, east)
        frame = LocalFrame(float(lat0), float(lon0))
        heading = rng.uniform(0.0, 2.0 * math.pi)
        pts = [np.zeros(2)]
        for i in range(legs):
            if i:
                heading += rng.uniform(-math.pi / 2, math.pi / 2)
            pts.append(pts[-1] + leg_m * np.array([math.sin(heading), math.cos(heading)]))
        lat, lon = frame.to_geodetic(np.array([p[0] for p in pts]), np.array([p[1] for p in pts]))
        if np.any((lat < south) | (lat > north) | (lon < west) | (lon > east)):
            continue  # a waypoint outside the DEM's bounds: reject before sampling the route
        if not _covered(terrain, frame, np.array(pts), margin_m, sample_m):
            continue
        cases.append(MissionCase(name=f"{prefix}{len(cases)}", dem=tuple(dem),
                                 waypoints=tuple((float(a), float(b)) for a, b in zip(lat, lon)),
                                 target_agl_m=target_agl_m))
    return cases


def _covered(terrain, frame, pts: np.ndarray, margin_m: float, sample_m: float) -> bool:
    east, north = [], []
    for a, b in zip(pts[:-1], pts[1:]):
        d = b - a
        length = float(np.hypot(*d))
        u = d / length
        n = np.array([-u[1], u[0]])
        s = np.linspace(-margin_m, length + margin_m, int((length + 2 * margin_m) / sample_m) + 2)
        for off in (-margin_m, 0.0, margin_m):
            p = a + s[:, None] * u + off * n
            east.append(p[:, 0])
            north.append(p[:, 1])
    e = np.concatenate(east)
    nn = np.concatenate(north)
    lat, lon = frame.to_geodetic(e, nn)
    west, south, eb, nb = terrain.bounds_wgs84
    if np.any((lat < south) | (lat > nb) | (lon < west) | (lon > eb)):
        return False
    try:
        _, valid = terrain.heights_m(lat, lon, with_mask=True)
    except TerrafollowError:
        return False
    return bool(np.all(valid))


@dataclass(frozen=True)
class MissionScore:
    """How configurations are scored on missions; see the module docstring."""

    time_weight_m: float = 10.0
    max_v_hor_mps: float = 15.0

    def __post_init__(self) -> None:
        if not self.time_weight_m >= 0 or not self.max_v_hor_mps > 0:
            raise ConfigurationError("mission score needs time_weight_m >= 0 and max_v_hor_mps > 0")

    def describe(self) -> str:
        return (f"s = agl_rms_m + {self.time_weight_m:g} m * (flight_time_s / ideal_time_s - 1), "
                f"inf on ground contact or unfinished; mean over missions")


@dataclass(frozen=True)
class MissionSetup:
    """What is held fixed while gains vary: the cases, the vehicle, the score and the sensor seed."""

    cases: tuple[MissionCase, ...]
    vehicle: object | None = None  # terrafollow.vehicle.VehicleParams; None = defaults
    score: MissionScore = field(default_factory=MissionScore)
    seed: int = 0
    replicates: int = 4
    controller: str = "paper"
    wind: Wind | None = None  # the air every mission is flown in; the preview plans its speed for it

    def __post_init__(self) -> None:
        if self.controller not in TUNED:
            raise ConfigurationError(f"cannot tune controller {self.controller!r}: choose among {sorted(TUNED)}")
        if not self.cases:
            raise ConfigurationError("a mission set needs at least one mission")
        names = [c.name for c in self.cases]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"mission case names must be distinct, got {names}")
        if self.replicates < 1:
            raise ConfigurationError(f"replicates must be >= 1, got {self.replicates}")


TUNED: dict[str, dict[str, float]] = {
    "paper": {"kp": PAPER_KP, "kd": PAPER_KD, "look_ahead_m": 8.0},
    "preview": {"smoothing_m": 20.0, "floor_fraction": 0.8, "kp": 1.0, "ff_lead_s": vertical_lead_s(VehicleParams())},
}
"""Each tunable controller's tuned parameters and their defaults (the paper's gains; the preview's defaults)."""


def batch_params(controller: str, chunk: Sequence[Config], reps: int, target_agl_m: float, max_v_hor_mps: float):
    """One controller parameter set for ``len(chunk) * reps`` vehicles: each configuration ``reps`` times."""
    from terrafollow.control import controller_params

    values = {name: np.repeat(np.array([c.get(name, default) for c in chunk], float), reps)
              for name, default in TUNED[controller].items()}
    return controller_params(controller, target_agl_m=target_agl_m, max_v_hor_mps=max_v_hor_mps, **values)


CASE_KEY = "case"
"""Configuration key naming the case (its index in ``MissionSetup.cases``) in per-case sweeps."""

CASE_METRICS = ("agl_rms_m", "agl_std_m", "flight_time_s", "min_agl_m", "score")


def evaluate_case_chunk(chunk: list[Config], setup: MissionSetup) -> list[Row]:
    """Sweep evaluator: the chunk's configurations fly one case (``chunk[0]["case"]``) in one batched simulation.

    Configurations carry the parameters of ``setup.controller`` named in :data:`TUNED` (missing ones
    take their defaults) and the case index. Rows: ``agl_rms_m``, ``agl_std_m``, ``flight_time_s``, ``min_agl_m``, ``score``.
    """

    index = {int(c[CASE_KEY]) for c in chunk}
    if len(index) != 1:
        raise ConfigurationError(f"a mission chunk must hold one case, got cases {sorted(index)}")
    case = setup.cases[index.pop()]
    n = len(chunk)
    reps = setup.replicates
    vehicle = setup.vehicle if setup.vehicle is not None else VehicleParams()
    mission = _load(case)
    terrain = open_terrain(case.dem)
    params = batch_params(setup.controller, chunk, reps, case.target_agl_m, setup.score.max_v_hor_mps)
    if setup.wind is not None and setup.controller == "preview":
        params = replace(params, wind=setup.wind)
    try:
        # one noise stream per replicate (a single seed would give every vehicle the same noise)
        seeds = [setup.seed + r for _ in range(n) for r in range(reps)]
        full = simulate_batch(terrain, mission, params, vehicle, n=n * reps, seed=seeds, record=False,
                              wind=setup.wind).summary
    except SimulationError as exc:
        raise TerrafollowError(f"mission case {case.name!r}: {exc}") from None
    s = _ReplicateMeans(full, n, reps)
    ideal_s = mission.length_m / min(setup.score.max_v_hor_mps, float(max_level_speed_mps(
        vehicle, terrain.height_m(float(mission.lat_deg[0]), float(mission.lon_deg[0])) + case.target_agl_m)))
    ok = s.completed & (s.min_agl_m > 0)
    score = np.where(ok, s.agl_error_rms_m + setup.score.time_weight_m * (s.flight_time_s / ideal_s - 1.0), np.inf)
    return [{"agl_rms_m": float(s.agl_error_rms_m[i]), "agl_std_m": float(s.agl_error_std_m[i]),
             "flight_time_s": float(s.flight_time_s[i]), "min_agl_m": float(s.min_agl_m[i]),
             "score": float(score[i])} for i in range(n)]


def combine_cases(configs: Sequence[Config], case_rows: Sequence[Row], setup: MissionSetup) -> list[Row]:
    """Per-configuration rows from per-(case, configuration) rows.

    Each row: the configuration, ``<case>:<metric>`` for every case and metric, and ``agl_rms_m``,
    ``flight_time_s``, ``score`` as means over the cases.
    """

    by_key = {config_key(r_cfg): r for r_cfg, r in
              ((({k: v for k, v in r.items() if k not in CASE_METRICS}), r) for r in case_rows)}
    out: list[Row] = []
    for c in configs:
        row: Row = dict(c)
        per_case = []
        for j, case in enumerate(setup.cases):
            r = by_key[config_key({**c, CASE_KEY: float(j)})]
            row.update({f"{case.name}:{m}": r[m] for m in CASE_METRICS})
            per_case.append(r)
        row.update({"agl_rms_m": float(np.mean([r["agl_rms_m"] for r in per_case])),
                    "flight_time_s": float(np.mean([r["flight_time_s"] for r in per_case])),
                    "score": float(np.mean([r["score"] for r in per_case]))})
        out.append(row)
    return out


def evaluate_mission_chunk(chunk: list[Config], setup: MissionSetup) -> list[Row]:
    """Every configuration of ``chunk`` on every case of ``setup``, in this process; rows as ``combine_cases``."""
    case_rows = []
    for j in range(len(setup.cases)):
        cfgs = [{**c, CASE_KEY: float(j)} for c in chunk]
        case_rows += [{**c, **r} for c, r in zip(cfgs, evaluate_case_chunk(cfgs, setup))]
    return [{k: v for k, v in r.items() if k not in chunk[0]} for r in combine_cases(chunk, case_rows, setup)]


def sweep_missions(configs: Sequence[Config], setup: MissionSetup, *, workers: int | None = None,
                   scheduler: str | None = None, checkpoint=None, progress: bool = True,
                   desc: str = "missions"):
    """Run ``configs`` on every case: one chunk per case (all configurations in one batch), cases spread
    over the workers or the Dask cluster, checkpointed per (case, configuration). Returns
    (``SweepResult`` of the per-case rows, combined rows per configuration as ``combine_cases``)."""

    unique = list({config_key(c): dict(c) for c in configs}.values())
    expanded = [{**c, CASE_KEY: float(j)} for j in range(len(setup.cases)) for c in unique]
    result = run_sweep(functools.partial(evaluate_case_chunk, setup=setup), expanded, chunk_size=len(unique),
                       workers=workers, scheduler=scheduler, checkpoint=checkpoint, progress=progress, desc=desc)
    return result, combine_cases(unique, result.rows, setup)


class _ReplicateMeans:
    """Figures of a summary of n * reps vehicles averaged over each configuration's replicates (n,)."""

    def __init__(self, summary, n: int, reps: int) -> None:
        def mean(a):
            return np.asarray(a, float).reshape(n, reps).mean(axis=1)

        self.agl_error_rms_m = np.sqrt(mean(np.asarray(summary.agl_error_rms_m) ** 2))
        self.agl_error_std_m = mean(summary.agl_error_std_m)
        self.flight_time_s = mean(summary.flight_time_s)
        self.min_agl_m = np.asarray(summary.min_agl_m, float).reshape(n, reps).min(axis=1)
        self.completed = np.asarray(summary.completed, bool).reshape(n, reps).all(axis=1)


# ------------------------------------------------------------------------------------- standard sets

def shared_real_cases(data_dir: str | Path, target_agl_m: float = 40.0) -> list[MissionCase]:
    """The three real missions of the shared data folder over their DEMs (paper scenarios A, B, and Big Tujunga)."""
    d = Path(data_dir)
    specs = (("calicanto", ("N39W001.hgt",), "calicanto_rural.kml"),
             ("mulhacen", ("N37W004.hgt", "N36W004.hgt"), "mulhacen_mountain.kml"),
             ("bigtujunga", ("srtm_bigtujunga30m_utm11.tif",), "bigtujunga_steep.kml"))
    cases = []
    for name, dems, kml in specs:
        paths = tuple(str(d / "dem" / f) for f in dems if (d / "dem" / f).exists())
        mission = d / "missions" / kml
        if not paths or not mission.exists():
            raise ConfigurationError(f"{d}: missing {dems[0]} or {kml} for mission case {name!r}")
        cases.append(MissionCase(name=name, dem=paths, mission=str(mission), target_agl_m=target_agl_m))
    return cases


def standard_split(data_dir: str | Path | None, *, per_dem: int = 2, seed: int = 2022, legs: int = 2,
                   leg_m: float = 700.0) -> tuple[tuple[MissionCase, ...], tuple[MissionCase, ...]]:
    """Training and held-out sets over the real DEMs and the builtin Jacksboro DEM.

    Training: ``per_dem`` generated routes over each DEM (calicanto, mulhacen, bigtujunga, jacksboro).
    Held out: the three real mission files (routes never seen in training) plus ``per_dem`` further
    generated routes over Jacksboro with another seed. Without ``data_dir`` both sets use Jacksboro only.
    """
    train: list[MissionCase] = []
    held: list[MissionCase] = []
    dems: list[tuple[str, tuple[str, ...]]] = []
    if data_dir is not None:
        d = Path(data_dir) / "dem"
        dems += [("calicanto", (str(d / "N39W001.hgt"),)),
                 ("mulhacen", (str(d / "N37W004.hgt"),)),
                 ("bigtujunga", (str(d / "srtm_bigtujunga30m_utm11.tif"),))]
        held += shared_real_cases(data_dir)
    dems.append(("jacksboro", (BUILTIN_DEM,)))
    for k, (name, paths) in enumerate(dems):
        train += random_routes(paths, per_dem, seed=seed + k, legs=legs, leg_m=leg_m, prefix=f"train-{name}-")
    held += random_routes((BUILTIN_DEM,), per_dem, seed=seed + 100, legs=legs, leg_m=leg_m,
                          prefix="heldout-jacksboro-")
    return tuple(train), tuple(held)


def cases_from_args(dems: Sequence[str], missions: Sequence[str], target_agl_m: float) -> list[MissionCase]:
    """Cases pairing each mission file with the DEM tiles given (all missions over one mosaic)."""
    dem = tuple(dems) if dems else (BUILTIN_DEM,)
    return [MissionCase(name=Path(m).stem, dem=dem, mission=str(m), target_agl_m=target_agl_m) for m in missions]
