"""The compiled vehicle kernel against the NumPy reference: the same flight to 1e-9.

Closed loop, ``simulate_batch`` with both compiled models (vehicle and controller) against both
NumPy references.

``Multicopter`` advances through ``terrafollow.vehicle.kernels`` (numba); ``ReferenceMulticopter``
is the NumPy model it was translated from. Agreement is asserted on open-loop command sequences
that reach every branch (lean limit, command latency splits, GUID_TIMEOUT braking, the sensing
delay, the ideal acceleration loop) and closed loop on the real missions and the built-in one,
where any difference would be amplified by the controller.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from terrafollow.control import ControllerParams, terrain_following
from terrafollow.control.terrain_following import ReferenceController
from terrafollow.mission import load_mission
from terrafollow.scenario import builtin_mission
from terrafollow.sim import simulator
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.vehicle import Multicopter, VehicleParams, kernels
from terrafollow.vehicle.multicopter import ReferenceMulticopter

from conftest import shared_file

TOL = 1e-9
STATE = ("position_m", "velocity_mps", "accel_mps2", "desired_velocity_mps", "power_w", "energy_j")


def _fly_open_loop(cls, params: VehicleParams, n: int, periods: int = 400):
    rng = np.random.default_rng(7)
    start = np.tile([0.0, 0.0, 1500.0], (n, 1))
    v0 = rng.normal(0.0, 2.0, (n, 3))
    veh = cls(params, start, v0, desired_velocity_mps=0.5 * v0, desired_position_m=start + rng.normal(0.0, 1.0, (n, 3)))
    out = []
    for k in range(periods):
        if k % 80 < 60:  # then 4 s without a command: longer than GUID_TIMEOUT, the vehicle brakes
            cmd = rng.normal(0.0, 8.0, (n, 3)) * (k % 40 < 30)   # fast enough to saturate the lean limit
            veh.set_velocity_command(cmd, float(rng.uniform(0.0, 0.25)))  # some due after the next period
        veh.advance(0.2 if k % 7 else 0.137)  # periods that end between physics steps
        out.append(np.concatenate([getattr(veh, name).reshape(n, -1) for name in STATE]
                                  + [veh.sense().alt_m[:, None]], axis=1))
    return np.array(out), veh.time_s


VARIANTS = [{}, {"sensing_delay_s": 0.07, "sensing_lag_s": 0.0}, {"psc_accz_p": 0.0, "thrust_time_constant_s": 0.0},
            {"command_latency_s": 0.0, "physics_dt_s": 0.005}]


@pytest.mark.parametrize("n, variant", [(n, v) for n in (1, 6) for v in VARIANTS]
                         + [(kernels.PARALLEL_MIN_N, VARIANTS[1])])  # the multi-threaded kernel
def test_kernel_matches_reference_open_loop(n: int, variant: dict) -> None:
    params = dataclasses.replace(VehicleParams(), **variant)
    compiled, t_compiled = _fly_open_loop(Multicopter, params, n)
    reference, t_reference = _fly_open_loop(ReferenceMulticopter, params, n)
    assert t_compiled == t_reference
    assert np.abs(reference[..., :3]).max() > 100.0  # it went somewhere
    kinematic = slice(0, 12)  # positions, velocities, accelerations, desired velocities: m, m/s, m/s^2
    np.testing.assert_allclose(compiled[..., kinematic], reference[..., kinematic], rtol=0.0, atol=TOL)
    np.testing.assert_allclose(compiled[..., -1], reference[..., -1], rtol=0.0, atol=TOL)  # altitude estimate
    # power follows the kinetic term m a.v: 1e-9 m/s^2 at 20 m/s on 3 kg is 6e-8 W, 1e-10 of ~600 W
    np.testing.assert_allclose(compiled[..., 12:14], reference[..., 12:14], rtol=1e-10, atol=TOL)


def _agree(monkeypatch, terrain, mission, params, **kwargs) -> simulator.BatchResult:
    fast = simulator.simulate_batch(terrain, mission, params, **kwargs)
    monkeypatch.setattr(simulator, "Multicopter", ReferenceMulticopter)
    monkeypatch.setattr(terrain_following, "TerrainFollowingController", ReferenceController)  # what build() makes
    ref = simulator.simulate_batch(terrain, mission, params, **kwargs)
    monkeypatch.undo()
    assert fast.columns.keys() == ref.columns.keys() and fast.columns["t_s"].shape == ref.columns["t_s"].shape
    for key in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps", "v_up_mps", "energy_j", "v_cmd_up_mps"):
        np.testing.assert_allclose(fast.columns[key], ref.columns[key], rtol=0.0, atol=TOL, err_msg=key)
    for f in dataclasses.fields(ref.summary):
        np.testing.assert_allclose(getattr(fast.summary, f.name), getattr(ref.summary, f.name),
                                   rtol=0.0, atol=TOL, err_msg=f.name)
    return fast


@pytest.mark.shared_data
@pytest.mark.parametrize("dem, mission", [
    (("N37W004.hgt", "N36W004.hgt"), "mulhacen_mountain.kml"), (("N39W001.hgt",), "calicanto_rural.kml"),
    (("srtm_bigtujunga30m_utm11.tif",), "bigtujunga_steep.kml")])
def test_simulate_agrees_with_reference_on_shared_missions(monkeypatch, dem, mission) -> None:
    paths = [shared_file("dem", d) for d in dem]
    with Terrain.open(paths) as terrain:
        result = _agree(monkeypatch, terrain, load_mission(shared_file("missions", mission)),
                        ControllerParams(target_agl_m=40.0, look_ahead_m=4.0))
    assert result.summary.completed.all()


def test_simulate_batch_agrees_with_reference_builtin(monkeypatch) -> None:
    look = np.array([0.0, 8.0, 20.0])
    with builtin_terrain() as terrain:
        result = _agree(monkeypatch, terrain, builtin_mission(), ControllerParams(look_ahead_m=look), n=3,
                        seed=[1, 2, 3], max_time_s=200.0)
    assert (result.summary.horizontal_distance_m > 1500.0).all()
