"""Mission sweeps and auto-tuning (the paper's future work): gains found on training missions, judged on others.

The optimiser is SciPy's ``differential_evolution`` (seeded, bounded, no gradient: the score of a
flight is piecewise and noisy in the gains). It runs *vectorised*: each generation's whole
population is one sweep, i.e. one batched simulation per training mission, spread over local cores
or a Dask cluster by :func:`~terrafollow.tuning.missions.sweep_missions`, with the same checkpoint/resume.
Candidates are rounded to the resolution a user would set (0.01 for gains, 0.1 m for look-ahead),
so a resumed run finds its evaluations in the checkpoint again.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from terrafollow.control.pd import PAPER_KD, PAPER_KP
from terrafollow.errors import ConfigurationError
from terrafollow.tuning.missions import TUNED, MissionSetup, sweep_missions
from terrafollow.tuning.sweep import Config, Grid, Row, SweepResult, config_key

PAPER_LOOK_AHEAD_M = 8.0
"""The paper's look-ahead for scenario A (Table 1; 4 m was best in scenario B, Table 3)."""

PAPER_CONFIG: Config = {"kp": PAPER_KP, "kd": PAPER_KD, "look_ahead_m": PAPER_LOOK_AHEAD_M}

DEFAULT_BOUNDS: Mapping[str, tuple[float, float]] = {"kp": (0.1, 3.0), "kd": (0.0, 3.0), "look_ahead_m": (0.0, 40.0)}
RESOLUTION: Mapping[str, int] = {"kp": 2, "kd": 2, "look_ahead_m": 1}  # decimals kept

PREVIEW_BOUNDS: Mapping[str, tuple[float, float]] = {"smoothing_m": (5.0, 80.0), "floor_fraction": (0.5, 0.95),
                                                     "kp": (0.1, 2.5), "ff_lead_s": (0.0, 1.0)}
"""The preview controller's search space: its preview length (the smoothing of the height plan), the
floor margin (share of the wanted AGL), the feedback gain and the feed-forward lead."""
PREVIEW_RESOLUTION: Mapping[str, int] = {"smoothing_m": 0, "floor_fraction": 2, "kp": 2, "ff_lead_s": 2}

BOUNDS = {"paper": DEFAULT_BOUNDS, "preview": PREVIEW_BOUNDS}
RESOLUTIONS = {"paper": RESOLUTION, "preview": PREVIEW_RESOLUTION}


def mission_sweep(grid: Grid, setup: MissionSetup, *, workers: int | None = None, scheduler: str | None = None,
                  checkpoint: str | Path | None = None, progress: bool = True,
                  desc: str = "mission sweep") -> SweepResult:
    """Every configuration of ``grid`` (axes among kp, kd, look_ahead_m) flown on every case of ``setup``.

    One batched simulation per case holds the whole grid; cases run in parallel. ``evaluated`` and
    ``resumed`` count (case, configuration) pairs.
    """
    per_case, rows = sweep_missions(grid.configs(), setup, workers=workers, scheduler=scheduler,
                                    checkpoint=checkpoint, progress=progress, desc=desc)
    return SweepResult(rows=tuple(rows), evaluated=per_case.evaluated, resumed=per_case.resumed)


def best_of(result: SweepResult) -> Row:
    """Row of lowest score (ties: shorter flight time)."""
    feasible = [r for r in result.rows if np.isfinite(r["score"])]
    if not feasible:
        raise ConfigurationError("every configuration touched the ground or did not finish")
    return min(feasible, key=lambda r: (r["score"], r["flight_time_s"]))


@dataclass(frozen=True)
class AutoTuneResult:
    """Best configuration, its training score, the number of evaluations and the optimiser's message."""

    best: Config
    train_score: float
    evaluations: int  # distinct configurations scored
    generations: int
    message: str


def auto_tune(setup: MissionSetup, *, bounds: Mapping[str, tuple[float, float]] | None = None, seed: int = 0,
              maxiter: int = 10, popsize: int = 4, workers: int | None = None, scheduler: str | None = None,
              checkpoint: str | Path | None = None, progress: bool = True) -> AutoTuneResult:
    """Differential evolution over ``bounds`` minimising the mean mission score of ``setup``.

    ``popsize`` is SciPy's multiplier: the population is ``popsize * len(bounds)`` candidates, all of
    one generation evaluated in one sweep. Deterministic for a seed (SciPy's ``rng``), so a rerun
    with the same checkpoint replays and skips every evaluation already made. ``bounds`` default to the
    search space of ``setup.controller``.
    """
    from scipy.optimize import differential_evolution

    bounds = BOUNDS[setup.controller] if bounds is None else bounds
    resolution = RESOLUTIONS[setup.controller]
    names = tuple(bounds)
    for name in names:
        lo, hi = bounds[name]
        if name not in resolution:
            raise ConfigurationError(f"cannot tune {name!r}: choose among {sorted(resolution)}")
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise ConfigurationError(f"bounds of {name} must satisfy 0 <= low < high, got {lo}, {hi}")
    seen: dict[tuple[float, ...], float] = {}
    bar = tqdm(total=maxiter + 1, desc="auto-tune (generations)", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)

    def to_config(x: Sequence[float]) -> Config:
        return {n: round(float(v), resolution[n]) for n, v in zip(names, x)}

    def objective(xs: np.ndarray) -> np.ndarray:
        configs = [to_config(x) for x in np.atleast_2d(xs.T)]
        _, rows = sweep_missions(configs, setup, workers=workers, scheduler=scheduler, checkpoint=checkpoint,
                                 progress=False)
        by_key = {tuple(r[n] for n in names): r["score"] for r in rows}
        seen.update(by_key)
        bar.update(1)
        scores = np.array([by_key[tuple(c[n] for n in names)] for c in configs])
        return np.where(np.isfinite(scores), scores, 1e9)

    try:
        res = differential_evolution(objective, [bounds[n] for n in names], maxiter=maxiter, popsize=popsize,
                                     rng=seed, polish=False, vectorized=True, updating="deferred", tol=0.0,
                                     init="sobol" if _is_pow2(popsize * len(names)) else "latinhypercube")
    finally:
        bar.close()
    best = to_config(res.x)
    return AutoTuneResult(best=best, train_score=float(seen.get(tuple(best[n] for n in names), res.fun)),
                          evaluations=len(seen), generations=int(res.nit), message=str(res.message))


def _is_pow2(n: int) -> bool:
    return n > 0 and (n & (n - 1)) == 0


def compare(configs: Mapping[str, Config], setup: MissionSetup, *, workers: int | None = None,
            scheduler: str | None = None, progress: bool = True) -> dict[str, Row]:
    """Each named configuration flown on the same runs (one batch per case, same sensor seed)."""
    names = list(configs)
    defaults = TUNED[setup.controller]
    full = [{**defaults, **configs[n]} for n in names]
    _, rows = sweep_missions(full, setup, workers=workers, scheduler=scheduler, progress=progress, desc="comparison")
    by_key = {config_key({k: r[k] for k in defaults}): r for r in rows}
    return {n: by_key[config_key(c)] for n, c in zip(names, full)}


def comparison_table(rows: Mapping[str, Row], setup: MissionSetup) -> str:
    """Markdown table: per case RMS / std of AGL error and flight time for each configuration, then the mean."""
    names = list(rows)
    head = "| mission | " + " | ".join(f"{n}: RMS AGL err (m) | {n}: std (m) | {n}: time (s)" for n in names) + " |"
    sep = "|---|" + "---:|" * (3 * len(names))
    lines = [head, sep]
    for case in setup.cases:
        cells = []
        for n in names:
            r = rows[n]
            cells += [f"{r[f'{case.name}:agl_rms_m']:.2f}", f"{r[f'{case.name}:agl_std_m']:.2f}",
                      f"{r[f'{case.name}:flight_time_s']:.1f}"]
        lines.append(f"| {case.name} | " + " | ".join(cells) + " |")
    cells = []
    for n in names:
        r = rows[n]
        std = np.mean([r[f"{c.name}:agl_std_m"] for c in setup.cases])
        cells += [f"**{r['agl_rms_m']:.2f}**", f"{std:.2f}", f"{r['flight_time_s']:.1f}"]
    lines.append("| **mean** | " + " | ".join(cells) + " |")
    lines.append("")
    tuned = list(TUNED[setup.controller])
    lines.append("| configuration | " + " | ".join(tuned) + " | mean score |")
    lines.append("|---|" + "---:|" * (len(tuned) + 1))
    for n in names:
        r = rows[n]
        lines.append(f"| {n} | " + " | ".join(f"{r[k]:g}" for k in tuned) + f" | {r['score']:.3f} |")
    return "\n".join(lines)
