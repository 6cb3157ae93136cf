"""Vehicle-model speed: one 650 s mission-length flight (N = 1), a 1000-vehicle batch, the 441-gain
step-response grid. Prints wall times and vehicle-seconds per wall second.

    .venv/bin/python benchmarks/bench_vehicle.py
"""

from __future__ import annotations

import time

import numpy as np

from terrafollow.sim.step import step_response
from terrafollow.vehicle import Multicopter, VehicleParams


def fly(n: int, duration_s: float) -> float:
    veh = Multicopter(VehicleParams(), np.tile([0.0, 0.0, 500.0], (n, 1)))
    cmd = np.tile([3.0, 10.0, 1.0], (n, 1))
    t0 = time.perf_counter()
    for k in range(int(round(duration_s / 0.2))):
        veh.sense()
        veh.set_velocity_command(cmd * (1.0 if (k // 50) % 2 == 0 else -1.0))
        veh.advance(0.2)
    return time.perf_counter() - t0


def main() -> None:
    for n, duration_s in ((1, 650.0), (1000, 100.0)):
        wall = fly(n, duration_s)
        print(f"N={n:5d} {duration_s:6.0f} s simulated: {wall:6.3f} s wall, {n * duration_s / wall:9.0f} vehicle-s/s")
    kp, kd = np.meshgrid(np.arange(0.0, 2.01, 0.1), np.arange(0.0, 2.01, 0.1))
    t0 = time.perf_counter()
    step_response(kp.ravel(), kd.ravel()).metrics()
    print(f"441-gain step response (30 s each) + metrics: {time.perf_counter() - t0:.3f} s wall")


if __name__ == "__main__":
    main()
