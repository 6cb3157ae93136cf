"""Energy model of the reference 3 kg quad against momentum theory and published power curves."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from terrafollow.vehicle import (
    GRAVITY_MPS2,
    Multicopter,
    VehicleParams,
    electrical_power_w,
    hover_power_w,
    isa_density_kgpm3,
)

PRM = VehicleParams()
RHO0 = 1.225


def power_at(v_enu, rho=RHO0, params=PRM):
    v = np.atleast_2d(np.asarray(v_enu, dtype=float))
    return electrical_power_w(params, v, np.zeros_like(v), np.full(len(v), rho))


def test_isa_density():
    assert isa_density_kgpm3(0.0) == pytest.approx(1.225, rel=1e-4)
    assert isa_density_kgpm3(3000.0) == pytest.approx(0.9093, rel=2e-3)   # ISA table


def test_hover_power_from_momentum_theory():
    """Ideal induced power T^1.5 / sqrt(2 rho A) with T = m g = 29.4 N, A = 4 pi 0.127^2 = 0.203 m^2:
    226 W; / figure of merit 0.65 -> 348 W at the shafts; / 0.85 motor+ESC + 15 W avionics -> 425 W.
    Measured 3 kg quads hover at roughly 100-170 W/kg, i.e. 300-500 W."""
    thrust = PRM.mass_kg * GRAVITY_MPS2
    area = PRM.rotor_count * np.pi * PRM.rotor_radius_m ** 2
    ideal = thrust ** 1.5 / np.sqrt(2 * RHO0 * area)
    assert ideal == pytest.approx(226.0, rel=0.01)
    expected = ideal / PRM.figure_of_merit / PRM.motor_efficiency + PRM.avionics_power_w
    hover = float(hover_power_w(PRM, 0.0)[0])
    assert hover == pytest.approx(expected, rel=1e-9)
    assert 300.0 < hover < 500.0


def test_thin_air_costs_power():
    """At fixed thrust rotor power scales as 1/sqrt(rho): +9 % from sea level to 2000 m."""
    p0, p2 = hover_power_w(PRM, [0.0, 2000.0])
    rotor_ratio = (p2 - PRM.avionics_power_w) / (p0 - PRM.avionics_power_w)
    assert rotor_ratio == pytest.approx(np.sqrt(RHO0 / isa_density_kgpm3(2000.0)), rel=1e-6)


def test_climb_power_between_momentum_theory_bounds():
    """Axial climb adds between T v_c / 2 (slow climb) and T v_c (fast climb) to the rotor power,
    i.e. about m g v_c / efficiency; drag-free here to isolate the climb term."""
    prm = replace(PRM, drag_area_up_m2=0.0)
    hover = power_at([0, 0, 0], params=prm)[0]
    ratios = []
    for vc in (1.0, 2.0, 5.0, 20.0):
        extra = power_at([0, 0, vc], params=prm)[0] - hover
        ratios.append(extra / (prm.mass_kg * GRAVITY_MPS2 * vc / prm.motor_efficiency))
    assert all(0.5 <= r <= 1.0 * prm.induced_power_factor for r in ratios)
    assert ratios == sorted(ratios)                       # tends to the full T v_c as v_c grows


def test_descent_power_not_negative_and_below_hover():
    hover = power_at([0, 0, 0])[0]
    descents = power_at([[0, 0, -v] for v in (0.5, 1.5, 3.0, 5.0, 10.0, 20.0)])
    assert np.all(descents > PRM.avionics_power_w)        # no regeneration
    assert descents[0] == pytest.approx(hover, rel=0.01)  # slow descent: vortex-ring onset, ~hover power
    assert np.all(descents[1:] < hover)                   # faster descents save power
    assert np.all(np.diff(descents) < 0)


def test_forward_flight_power_curve_has_minimum_at_moderate_speed():
    """Bucket-shaped curve (Zeng et al. 2019, Fig. 2): induced power falls, parasite rises as V^3."""
    speeds = np.arange(0.0, 16.01, 0.5)
    p = power_at(np.column_stack([speeds, np.zeros_like(speeds), np.zeros_like(speeds)]))
    v_min = speeds[np.argmin(p)]
    assert 3.0 <= v_min <= 10.0
    assert p.min() < p[0]
    assert p[-1] > p[0]


def test_vehicle_integrates_energy_of_a_hover():
    veh = Multicopter(PRM, [[0.0, 0.0, 0.0]])
    veh.advance(10.0)
    assert veh.energy_j[0] == pytest.approx(10.0 * hover_power_w(PRM, 0.0)[0], rel=1e-3)
    assert veh.power_w.shape == (1,)
