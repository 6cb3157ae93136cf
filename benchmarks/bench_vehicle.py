"""Vehicle-model speed, compiled kernel (after) against the NumPy reference (before), same run.

One 650 s mission-length flight (N = 1), batches of 1000 and 10 000 vehicles (peak memory of the
10 000), the 441-gain step-response grid, and numba's compile time (first call in a fresh
process with an empty cache, then with the cache warm). Goal (issue 14): >= 1e6 vehicle-s per
wall-s for N = 1000 on 2 cores.

    .venv/bin/python benchmarks/bench_vehicle.py
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
from _compare import first_call_s, reference_models, timed

from terrafollow.sim.step import step_response
from terrafollow.vehicle import Multicopter, VehicleParams
from terrafollow.vehicle.multicopter import ReferenceMulticopter


def fly(cls, n: int, duration_s: float) -> float:
    veh = cls(VehicleParams(), np.tile([0.0, 0.0, 500.0], (n, 1)))
    cmd = np.tile([3.0, 10.0, 1.0], (n, 1))
    t0 = time.perf_counter()
    for k in range(int(round(duration_s / 0.2))):
        veh.sense()
        veh.set_velocity_command(cmd * (1.0 if (k // 50) % 2 == 0 else -1.0))
        veh.advance(0.2)
    return time.perf_counter() - t0


def main() -> None:
    cold, warm = first_call_s()
    print(f"first advance in a fresh process: {cold:.2f} s with an empty numba cache (compile), "
          f"{warm:.3f} s with the cache warm")
    fly(Multicopter, 1, 1.0)
    for n, duration_s in ((1, 650.0), (1000, 100.0)):
        before = fly(ReferenceMulticopter, n, duration_s)
        after = fly(Multicopter, n, duration_s)
        rate = n * duration_s / after
        print(f"N={n:5d} {duration_s:4.0f} s simulated: {after:6.3f} s wall ({rate:10.0f} vehicle-s/s) vs "
              f"NumPy {before:6.3f} s ({n * duration_s / before:9.0f} vehicle-s/s): {before / after:5.1f}x"
              + (f"; goal >= 1e6 vehicle-s/s: {'PASS' if rate >= 1e6 else 'FAIL'}" if n == 1000 else ""))
    tracemalloc.start()
    wall = fly(Multicopter, 10_000, 20.0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"N=10000   20 s simulated: {wall:6.3f} s wall ({10_000 * 20.0 / wall:10.0f} vehicle-s/s), "
          f"peak traced memory {peak / 2**20:.1f} MiB ({peak / 10_000:.0f} B per vehicle)")
    kp, kd = np.meshgrid(np.arange(0.0, 2.01, 0.1), np.arange(0.0, 2.01, 0.1))
    after, _ = timed(lambda: step_response(kp.ravel(), kd.ravel()).metrics())
    with reference_models():
        before, _ = timed(lambda: step_response(kp.ravel(), kd.ravel()).metrics())
    print(f"441-gain step response (30 s each) + metrics: {after:.3f} s wall vs NumPy {before:.3f} s: "
          f"{before / after:.1f}x")


if __name__ == "__main__":
    main()
