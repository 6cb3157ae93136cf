"""Vehicle-model speed, compiled kernel (after) against the NumPy reference (before), same run.

One 650 s mission-length flight (N = 1), batches of 1000 and 10 000 vehicles (peak memory of the
10 000), the 441-gain step search, and numba's compile time of the vehicle and controller
kernels (first call in a fresh process with an empty cache, then with the cache warm). Goal (issue 14): >= 1e6 vehicle-s per
wall-s for N = 1000 on 2 cores.

    .venv/bin/python benchmarks/bench_vehicle.py
"""

from __future__ import annotations

import tracemalloc

import numpy as np
from _compare import clock, first_call_s, machine, reference_models, runs

from terrafollow.tuning.step import step_search
from terrafollow.vehicle import Multicopter, VehicleParams, kernels
from terrafollow.vehicle.multicopter import ReferenceMulticopter


def fly(cls, n: int, duration_s: float, repeat: int = 1) -> tuple[float, float, float]:
    """(best wall s, median wall s, CPU s) of ``duration_s`` of 5 Hz commands to ``n`` vehicles of class ``cls``."""
    veh = cls(VehicleParams(), np.tile([0.0, 0.0, 500.0], (n, 1)))
    cmd = np.tile([3.0, 10.0, 1.0], (n, 1))

    def run() -> None:
        for k in range(int(round(duration_s / 0.2))):
            veh.sense()
            veh.set_velocity_command(cmd * (1.0 if (k // 50) % 2 == 0 else -1.0))
            veh.advance(0.2)
    wall, median, cpu, _ = runs(run, repeat)
    return wall, median, cpu


def main() -> None:
    print(machine())
    cold, warm = first_call_s()
    print(f"first call in a fresh process, numba cache empty (compile) / warm (load): vehicle advance "
          f"{cold[0]:.2f} / {warm[0]:.3f} s, controller step {cold[1]:.2f} / {warm[1]:.3f} s, simulation loop "
          f"{cold[2]:.2f} / {warm[2]:.3f} s, terrain sampler {cold[3]:.2f} / {warm[3]:.3f} s (the multi-threaded vehicle "
          f"kernel, N >= 256, and terrain sampler, >= 16384 points, compile on their first use too)")
    fly(Multicopter, 1, 1.0)
    fly(Multicopter, kernels.PARALLEL_MIN_N, 1.0)  # the multi-threaded kernel compiled or loaded
    for n, duration_s in ((1, 650.0), (1000, 100.0)):
        before, _, _ = fly(ReferenceMulticopter, n, duration_s)
        after, median, cpu = fly(Multicopter, n, duration_s, repeat=3)
        rate = n * duration_s / after
        ns = after / (n * duration_s / VehicleParams().physics_dt_s) * 1e9
        print(f"N={n:5d} {duration_s:4.0f} s simulated: {after:6.3f} s wall best, {median:6.3f} s median, {cpu:6.3f} s CPU "
              f"({rate:10.0f} vehicle-s/s, {ns:.0f} ns wall per vehicle-step) vs NumPy {before:6.3f} s "
              f"({n * duration_s / before:9.0f} vehicle-s/s): {before / after:5.1f}x"
              + (f"; goal >= 1e6 vehicle-s/s: {'PASS' if rate >= 1e6 else 'FAIL'}" if n == 1000 else ""))
    tracemalloc.start()
    wall, _, cpu = fly(Multicopter, 10_000, 20.0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"N=10000   20 s simulated: {wall:6.3f} s wall, {cpu:6.3f} s CPU ({10_000 * 20.0 / wall:10.0f} vehicle-s/s), "
          f"peak traced memory {peak / 2**20:.1f} MiB ({peak / 10_000:.0f} B per vehicle)")
    search = lambda: step_search(workers=1, progress=False)  # noqa: E731
    after, median, cpu, found = runs(search)
    with reference_models():
        before, cpu0, found0 = clock(search)
    print(f"441-gain step search (30 s step responses, cost, best pair), one process: {after:.3f} s wall best, "
          f"{median:.3f} s median ({cpu:.3f} s CPU) vs NumPy {before:.3f} s ({cpu0:.3f} s CPU): {before / after:.1f}x; same best: "
          f"{(found.best['kp'], found.best['kd']) == (found0.best['kp'], found0.best['kd'])}")
    print(machine())


if __name__ == "__main__":
    main()
