"""Benchmark helpers: the NumPy reference vehicle in place of the compiled one, numba's compile cost."""

from __future__ import annotations

import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time

from terrafollow.control import terrain_following
from terrafollow.control.terrain_following import ReferenceController
from terrafollow.sim import compiled, simulator, step
from terrafollow.vehicle.multicopter import ReferenceMulticopter

_FIRST_CALL = """
import time
import numpy as np
from terrafollow.control import ControllerParams, Observation, Route, TerrainFollowingController
from terrafollow.vehicle import Multicopter, VehicleParams
t0 = time.perf_counter()
veh = Multicopter(VehicleParams(), np.zeros((1, 3)))
veh.set_velocity_command(np.ones((1, 3)))
veh.advance(0.2)
t1 = time.perf_counter()
flat = lambda e, n: (np.zeros(np.shape(e)), np.ones(np.shape(e), bool))
ctrl = TerrainFollowingController(ControllerParams(), Route(np.array([[0.0, 0.0], [100.0, 0.0]])), flat)
ctrl.step(Observation(np.zeros(1), np.zeros(1), np.zeros(1)))
t2 = time.perf_counter()
from terrafollow.scenario import builtin_mission
from terrafollow.sim.simulator import simulate_batch
from terrafollow.terrain import builtin_terrain
from terrafollow.geodesy import LocalFrame
with builtin_terrain() as terrain:
    t3 = time.perf_counter()
    terrain.compiled_ground(LocalFrame(36.59, -84.25))(np.zeros(1), np.zeros(1))
    t4 = time.perf_counter()
    simulate_batch(terrain, builtin_mission(), ControllerParams(), max_time_s=0.4)
print(t1 - t0, t2 - t1, time.perf_counter() - t4, t4 - t3)
"""


@contextlib.contextmanager
def reference_models():
    """Simulations and step responses on the NumPy vehicle and controller (the 'before')."""
    saved = simulator.Multicopter, step.Multicopter, terrain_following.TerrainFollowingController
    simulator.Multicopter = step.Multicopter = ReferenceMulticopter
    terrain_following.TerrainFollowingController = ReferenceController  # what ControllerParams.build makes
    try:
        yield
    finally:
        simulator.Multicopter, step.Multicopter, terrain_following.TerrainFollowingController = saved


def clock(fn, repeat: int = 1):
    """(best wall s, CPU s of that call, its result) of ``repeat`` calls: on a shared machine the
    wall time carries other jobs' load, the process CPU time less so."""
    best, _, cpu, out = runs(fn, repeat)
    return best, cpu, out


def runs(fn, repeat: int = 3):
    """(best wall s, median wall s, CPU s of the best call, its result) of ``repeat`` calls."""
    times = []
    best = (float("inf"), 0.0, None)
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        w, c = time.perf_counter() - w0, time.process_time() - c0
        times.append(w)
        if w < best[0]:
            best = (w, c, out)
    return best[0], statistics.median(times), best[1], best[2]


def machine() -> str:
    """Cores this process may use and the load average (other jobs share the machine)."""
    one, five, _ = os.getloadavg()
    return f"{len(os.sched_getaffinity(0))} cores, load average {one:.1f} (1 min) {five:.1f} (5 min)"


@contextlib.contextmanager
def python_loop():
    """Simulations through the simulator's Python loop on the compiled models (no ``sim.compiled``)."""
    saved = compiled.supports
    compiled.supports = lambda ctrl, veh: False
    try:
        yield
    finally:
        compiled.supports = saved


def first_call_s() -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Wall time (s) of the first vehicle ``advance``, the first controller ``step``, the first
    (two-period) simulation (its loop's kernels) and the first compiled terrain query in a fresh
    process, numba's cache empty (compiling), then in another with the cache warm (loading)."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        outs = [subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True, capture_output=True,
                               text=True).stdout.split() for _ in range(2)]
    cold, warm = (tuple(float(v) for v in r) for r in outs)
    return cold, warm
