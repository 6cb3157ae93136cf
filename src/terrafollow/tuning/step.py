"""The paper's step-response gain search (Wubben et al. 2022, Section 3.2, Figures 4-6).

An altitude setpoint step (10 m -> 20 m, as the authors' tuning run) is applied to the vehicle
model under the discrete PD law; every (Kp, Kd) of the grid is one vehicle of one batched
``terrafollow.sim.step.step_response``.

Cost (lower is better)::

    J = rise_time_s + w * overshoot_pct,   w = 0.1 s per %   (ties: shorter settling time)

Both terms are what the paper says it traded: a fast rise so the vehicle keeps up with terrain
that keeps changing, and little overshoot because overshoot is flying too high (legal ceiling)
or, as undershoot on a descent, too low (crash). The weight makes 10 % overshoot on the 10 m
step (1 m too high/low) cost as much as 1 s of rise time; 1 s of rise time at the paper's 15 m/s
ground speed is 15 m of route on which the vehicle lags a terrain change, i.e. the same order of
altitude error as that 1 m overshoot on the paper's hill slopes (about 1:15). Gains whose response
never reaches 90 % of the step, or never settles within the 2 % band, are infeasible (J = inf).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from terrafollow.control.pd import (
    PAPER_KD,
    PAPER_KP,
    PAPER_MAX_V_VER_MPS,
    PAPER_PERIOD_S,
)
from terrafollow.errors import ConfigurationError
from terrafollow.sim.step import step_metrics, step_response
from terrafollow.tuning.sweep import (
    Config,
    Grid,
    Row,
    SweepResult,
    float_range,
    run_sweep,
)
from terrafollow.vehicle import VehicleParams

PAPER_GAIN_VALUES = float_range(0.0, 2.0, 0.1)
"""The paper's grid for each of Kp and Kd: 0.0 to 2.0 in steps of 0.1 (21 values, 441 pairs)."""

METRICS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_m")


@dataclass(frozen=True)
class StepCost:
    """``J = rise_time_s + overshoot_weight_s_per_pct * overshoot_pct``; inf where it never rises/settles."""

    overshoot_weight_s_per_pct: float = 0.1

    def __post_init__(self) -> None:
        if not self.overshoot_weight_s_per_pct >= 0:
            raise ConfigurationError(f"overshoot weight must be >= 0 s/%, got {self.overshoot_weight_s_per_pct!r}")

    def __call__(self, rise_time_s: NDArray[np.float64], overshoot_pct: NDArray[np.float64],
                 settling_time_s: NDArray[np.float64]) -> NDArray[np.float64]:
        j = np.asarray(rise_time_s, float) + self.overshoot_weight_s_per_pct * np.asarray(overshoot_pct, float)
        feasible = np.isfinite(j) & np.isfinite(np.asarray(settling_time_s, float))
        return np.where(feasible, j, np.inf)

    def describe(self) -> str:
        return f"J = rise_time_s + {self.overshoot_weight_s_per_pct:g} s/% * overshoot_pct (tie-break: settling time)"


@dataclass(frozen=True)
class StepSetup:
    """The step experiment: setpoint ``start_m`` -> ``end_m`` (m), simulated for ``duration_s``."""

    start_m: float = 10.0
    end_m: float = 20.0
    duration_s: float = 30.0
    period_s: float = PAPER_PERIOD_S
    max_v_ver_mps: float = PAPER_MAX_V_VER_MPS
    vehicle: object | None = None  # terrafollow.vehicle.VehicleParams; None = its defaults

    def __post_init__(self) -> None:
        if self.start_m == self.end_m:
            raise ConfigurationError(f"step needs start != end, got {self.start_m} m -> {self.end_m} m")
        if not self.duration_s > 0:
            raise ConfigurationError(f"step duration must be > 0 s, got {self.duration_s!r}")

    def simulate(self, kp: NDArray[np.float64], kd: NDArray[np.float64]):  # -> terrafollow.sim.step.StepResponse

        return step_response(kp, kd, start_m=self.start_m, end_m=self.end_m, duration_s=self.duration_s,
                             vehicle=self.vehicle if self.vehicle is not None else VehicleParams(),
                             period_s=self.period_s, max_v_ver_mps=self.max_v_ver_mps)


def evaluate_step_chunk(chunk: list[Config], setup: StepSetup = StepSetup(),
                        cost: StepCost = StepCost()) -> list[Row]:
    """Sweep evaluator: one batched step response for the chunk's ``kp``/``kd``; metrics and cost per row."""

    kp = np.array([c["kp"] for c in chunk], dtype=float)
    kd = np.array([c["kd"] for c in chunk], dtype=float)
    with np.errstate(invalid="ignore"):  # never-rising gains: inf - inf rise time -> nan -> infeasible
        m = step_metrics(setup.simulate(kp, kd))
    values = {name: np.asarray(getattr(m, name), dtype=float) for name in METRICS}
    j = cost(values["rise_time_s"], values["overshoot_pct"], values["settling_time_s"])
    return [{**{name: float(values[name][i]) for name in METRICS}, "cost": float(j[i])} for i in range(len(chunk))]


def best_row(rows: Sequence[Row]) -> Row:
    """Lowest cost; ties (to 1e-9) broken by settling time, then by smaller gains."""
    feasible = [r for r in rows if np.isfinite(r["cost"])]
    if not feasible:
        raise ConfigurationError("no gain pair in the search rises and settles: widen the grid or the duration")
    return min(feasible, key=lambda r: (round(r["cost"], 9), r["settling_time_s"], r["kp"], r["kd"]))


@dataclass(frozen=True)
class StepSearch:
    """A finished search: the grid, every row (grid order), the best row and the cost used."""

    grid: Grid
    result: SweepResult
    best: Row
    cost: StepCost
    setup: StepSetup

    def table(self, name: str) -> NDArray[np.float64]:
        """One metric as an array of shape (len(kp), len(kd))."""
        return self.result.column(name).reshape(self.grid.shape)

    def row(self, kp: float, kd: float) -> Row:
        """The row of one grid point (nearest to the values given)."""
        return min(self.result.rows, key=lambda r: abs(r["kp"] - kp) + abs(r["kd"] - kd))


def step_search(kp_values: Sequence[float] = PAPER_GAIN_VALUES, kd_values: Sequence[float] = PAPER_GAIN_VALUES, *,
                setup: StepSetup = StepSetup(), cost: StepCost = StepCost(), chunk_size: int | None = None,
                workers: int | None = None, scheduler: str | None = None, checkpoint: str | Path | None = None,
                progress: bool = True) -> StepSearch:
    """Grid search over Kp x Kd; by default all pairs in one batched step response (chunk = whole grid)."""
    grid = Grid.of(kp=kp_values, kd=kd_values)
    size = len(grid) if chunk_size is None else chunk_size
    result = run_sweep(functools.partial(evaluate_step_chunk, setup=setup, cost=cost), grid.configs(),
                       chunk_size=size, workers=workers, scheduler=scheduler, checkpoint=checkpoint,
                       progress=progress, desc="step search")
    return StepSearch(grid=grid, result=result, best=best_row(result.rows), cost=cost, setup=setup)


def single_step(kp: float = PAPER_KP, kd: float = PAPER_KD, setup: StepSetup = StepSetup()) -> Row:
    """Metrics of one gain pair (rise 10-90 %, overshoot %, settling 2 %, steady-state error m)."""
    return {"kp": float(kp), "kd": float(kd), **evaluate_step_chunk([{"kp": kp, "kd": kd}], setup)[0]}


# ---------------------------------------------------------------------------------------------- figures

def plot_heatmaps(search: StepSearch, path: str | Path) -> Path:
    """One heatmap per metric and the cost over the Kp x Kd grid; best and paper gains marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kp = np.array(search.grid.axes[0][1])
    kd = np.array(search.grid.axes[1][1])
    names = (*METRICS, "cost")
    labels = {"rise_time_s": "rise time 10-90 % (s)", "overshoot_pct": "overshoot (%)",
              "settling_time_s": "settling time 2 % (s)", "steady_state_error_m": "steady-state error (m)",
              "cost": "cost J"}
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.0), constrained_layout=True)
    for ax, name in zip(axes, names):
        z = search.table(name)
        z = np.where(np.isfinite(z), z, np.nan)
        im = ax.pcolormesh(kd, kp, z, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.85)
        ax.plot(search.best["kd"], search.best["kp"], "r*", ms=12, label=f"best {search.best['kp']:g}/{search.best['kd']:g}")
        ax.plot(PAPER_KD, PAPER_KP, "wo", mfc="none", ms=10, mew=2, label=f"paper {PAPER_KP}/{PAPER_KD}")
        ax.set_xlabel("Kd")
        ax.set_ylabel("Kp")
        ax.set_title(labels[name])
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"Step {search.setup.start_m:g} m -> {search.setup.end_m:g} m, {len(search.grid)} gain pairs; "
                 f"{search.cost.describe()}; grey = never rises/settles", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_curves(pairs: Sequence[tuple[float, float]], path: str | Path, title: str,
                setup: StepSetup = StepSetup(), normalise: bool = True) -> Path:
    """Step response curves (paper Figures 5-6), one line per (kp, kd) in one batched simulation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kp = np.array([p[0] for p in pairs], dtype=float)
    kd = np.array([p[1] for p in pairs], dtype=float)
    resp = setup.simulate(kp, kd)
    t = np.asarray(resp.t_s)
    alt = np.asarray(resp.alt_m)
    y = (alt - setup.start_m) / (setup.end_m - setup.start_m) if normalise else alt
    fig, ax = plt.subplots(figsize=(7.0, 4.2), constrained_layout=True)
    for i, (p, d) in enumerate(pairs):
        ax.plot(t, y[:, i], label=f"Kp={p:g}, Kd={d:g}")
    ax.axhline(1.0 if normalise else setup.end_m, color="k", lw=0.8, ls="--")
    ax.set_xlabel("time since the step (s)")
    ax.set_ylabel("normalised altitude" if normalise else "altitude (m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(search: StepSearch, out_dir: str | Path) -> list[Path]:
    """Heatmaps, CSV of all rows and the curves of paper Figures 5a, 5b and 6 into ``out_dir``."""
    out = Path(out_dir)
    best = (search.best["kp"], search.best["kd"])
    return [
        search.result.write_csv(out / "step_search.csv"),
        plot_heatmaps(search, out / "step_search_heatmaps.png"),
        plot_curves([(k, 0.0) for k in (0.5, 1.0, 1.5, 2.0)], out / "step_fig5a_kp.png",
                    "Figure 5a: influence of Kp (Kd = 0)", search.setup),
        plot_curves([(PAPER_KP, d) for d in (0.0, 0.5, 1.0, 1.5, 1.9)], out / "step_fig5b_kd.png",
                    f"Figure 5b: influence of Kd (Kp = {PAPER_KP})", search.setup),
        plot_curves([best, (PAPER_KP, PAPER_KD)], out / "step_fig6_best.png",
                    "Figure 6: best gains of the search vs the paper's", search.setup),
    ]
