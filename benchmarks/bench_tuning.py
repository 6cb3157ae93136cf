"""Tuning speed: the paper's 441-pair step search (goal: < 10 s on 2 cores) and mission-sweep throughput.

    .venv/bin/python benchmarks/bench_tuning.py [--dask]

Prints wall times; ``--dask`` also runs the step search on a local Dask cluster (2 worker processes).
"""

from __future__ import annotations

import argparse
import json
import os
import time

from terrafollow.tuning.autotune import mission_sweep
from terrafollow.tuning.missions import BUILTIN_DEM, MissionSetup, random_routes
from terrafollow.tuning.step import step_search
from terrafollow.tuning.sweep import Grid

GOAL_S = 10.0


def _timed(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--dask", action="store_true", help="also time a local Dask cluster")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    print(f"cores available: {cores}")

    t, search = _timed(lambda: step_search(workers=1, progress=False))
    print(f"step search, 441 pairs, one batched step_response in-process: {t:.2f} s "
          f"(goal < {GOAL_S:g} s: {'PASS' if t < GOAL_S else 'FAIL'}); best Kp={search.best['kp']:g} "
          f"Kd={search.best['kd']:g} J={search.best['cost']:.3f}")
    t2, search2 = _timed(lambda: step_search(chunk_size=221, workers=2, progress=False), repeat=1)
    print(f"step search, 2 chunks on 2 local processes (incl. process start-up): {t2:.2f} s; "
          f"same best: {search2.best['kp'] == search.best['kp'] and search2.best['kd'] == search.best['kd']}")
    cases = tuple(random_routes((BUILTIN_DEM,), 2, seed=1, leg_m=500.0))
    setup = MissionSetup(cases=cases, replicates=1)
    grid = Grid.of(kp=[1.0, 1.5], kd=[0.5, 1.9], look_ahead_m=[0.0, 4.0, 8.0, 12.0, 16.0, 20.0])  # 24
    t4, result = _timed(lambda: mission_sweep(grid, setup, workers=1, progress=False), repeat=1)
    sim_s = sum(r["flight_time_s"] for r in result.rows) * len(cases)
    print(f"mission sweep: {len(grid)} configurations x {len(cases)} missions of 1 km in {t4:.1f} s on 1 core "
          f"({sim_s / t4:.0f} vehicle-seconds of flight simulated per wall second)")
    t5, result2 = _timed(lambda: mission_sweep(grid, setup, workers=2, progress=False), repeat=1)
    print(f"mission sweep on 2 local processes (one mission each): {t5:.1f} s; identical rows: "
          f"{json.dumps(result2.rows) == json.dumps(result.rows)}")

    if args.dask:
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            t3, search3 = _timed(lambda: step_search(chunk_size=221, scheduler=cluster.scheduler_address,
                                                     progress=False), repeat=1)
            print(f"step search on a local Dask cluster, 2 workers: {t3:.2f} s; identical rows: "
                  f"{json.dumps(search3.result.rows) == json.dumps(search.result.rows)}")
            t6, result3 = _timed(lambda: mission_sweep(grid, setup, scheduler=cluster.scheduler_address,
                                                       progress=False), repeat=1)
            print(f"mission sweep on the Dask cluster: {t6:.1f} s; identical rows: "
                  f"{json.dumps(result3.rows) == json.dumps(result.rows)}")


if __name__ == "__main__":
    main()
