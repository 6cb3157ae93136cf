"""Benchmark helpers: the NumPy reference vehicle in place of the compiled one, numba's compile cost."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import time

from terrafollow.control.terrain_following import ReferenceController
from terrafollow.sim import simulator, step
from terrafollow.vehicle.multicopter import ReferenceMulticopter

_FIRST_CALL = """
import time
t0 = time.perf_counter()
import numpy as np
from terrafollow.vehicle import Multicopter, VehicleParams
t1 = time.perf_counter()
veh = Multicopter(VehicleParams(), np.zeros((1, 3)))
veh.set_velocity_command(np.ones((1, 3)))
veh.advance(0.2)
print(time.perf_counter() - t1)
"""


@contextlib.contextmanager
def reference_models():
    """Simulations and step responses on the NumPy vehicle and controller (the 'before')."""
    saved = simulator.Multicopter, step.Multicopter, simulator.TerrainFollowingController
    simulator.Multicopter = step.Multicopter = ReferenceMulticopter
    simulator.TerrainFollowingController = ReferenceController
    try:
        yield
    finally:
        simulator.Multicopter, step.Multicopter, simulator.TerrainFollowingController = saved


def timed(fn, repeat: int = 1):
    """(best wall time in s, last result) of ``repeat`` calls."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def first_call_s() -> tuple[float, float]:
    """Wall time of the first ``advance`` in a fresh process: numba cache empty, then warm (s)."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold, warm = (float(subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True,
                                           capture_output=True, text=True).stdout) for _ in range(2))
    return cold, warm
