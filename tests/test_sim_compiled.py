"""The simulator's compiled control loop (``sim.compiled``) against its Python loop on the same compiled models.

Both fly ``Multicopter`` with ``TerrainFollowingController``; the compiled loop replaces the
per-period Python (sensor noise, command queue, log rows, completion), so the logs and summaries
must agree to 1e-9 wherever that Python has a branch: commands queued longer than a period (a
replay's latency function), per-vehicle noise streams and one shared stream, the sensing delay,
no noise at all, the plain autopilot (``adjust=False``), a time limit reached before completion.
(tests/test_vehicle_kernels.py holds the compiled loop to the NumPy references on the shared missions.)
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from terrafollow.control import ControllerParams
from terrafollow.scenario import builtin_mission
from terrafollow.sim import compiled, simulator
from terrafollow.terrain import builtin_terrain
from terrafollow.vehicle import VehicleParams

TOL = 1e-9


def _both(monkeypatch, **kwargs):
    with builtin_terrain() as terrain:
        mission = builtin_mission()
        fast = simulator.simulate_batch(terrain, mission, **kwargs)
        monkeypatch.setattr(compiled, "supports", lambda ctrl, veh: False)
        slow = simulator.simulate_batch(terrain, mission, **kwargs)
        monkeypatch.undo()
    return fast, slow


def _assert_same(fast, slow) -> None:
    assert fast.columns.keys() == slow.columns.keys()
    for key, value in slow.columns.items():
        assert fast.columns[key].shape == value.shape, key
        np.testing.assert_allclose(fast.columns[key], value, rtol=0.0, atol=TOL, err_msg=key)
    np.testing.assert_array_equal(fast.active, slow.active)
    for f in dataclasses.fields(slow.summary):
        np.testing.assert_allclose(getattr(fast.summary, f.name), getattr(slow.summary, f.name), rtol=0.0,
                                   atol=TOL, err_msg=f.name)


@pytest.mark.parametrize("case", [
    dict(n=3, seed=[4, 5, 6], latency_s=lambda t: 0.25 + 0.2 * np.sin(t)),  # up to 0.45 s: two setpoints queued
    # a late setpoint overtaken by the next ones (due earlier), as a replay's logged latency does
    dict(n=2, seed=8, latency_s=lambda t: 0.45 if round(t / 0.2) % 3 == 0 else 0.05),
    dict(n=2, seed=11, vehicle=dataclasses.replace(VehicleParams(), sensing_delay_s=0.07, gnss_noise_tc_s=0.0)),
    dict(n=1, seed=None, vehicle=dataclasses.replace(VehicleParams(), gnss_noise_m=0.0, baro_noise_m=0.0)),
    dict(n=2, adjust=False, record=False),
])
def test_compiled_loop_matches_python_loop(monkeypatch, case) -> None:
    params = ControllerParams(look_ahead_m=np.linspace(0.0, 12.0, case["n"]), steering="leg")
    fast, slow = _both(monkeypatch, params=params, max_time_s=90.0, **case)
    _assert_same(fast, slow)
    assert not fast.summary.completed.any()  # stopped by the time limit, mid-route
    assert (fast.summary.horizontal_distance_m > 500.0).all()


def test_compiled_loop_matches_python_loop_to_completion(monkeypatch) -> None:
    fast, slow = _both(monkeypatch, params=ControllerParams(look_ahead_m=np.array([4.0, 16.0])), n=2, seed=3)
    _assert_same(fast, slow)
    assert fast.summary.completed.all()
    assert fast.summary.flight_time_s[0] != fast.summary.flight_time_s[1]  # one finished first, rows went on
