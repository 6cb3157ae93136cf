"""Electrical power of a multicopter from rotor momentum theory.

Model (per vehicle, all rotors together, disc area A = n * pi * R^2):

- Thrust T = |m (a + g z) + D| (N), D the drag force, m the mass.
- Hover induced velocity v_h = sqrt(T / (2 rho A)); ideal hover power T * v_h = T^1.5 / sqrt(2 rho A).
- Forward flight at horizontal airspeed V: the level-flight induced velocity
  v_0 = v_h * sqrt(sqrt(1 + (V/v_h)^4 / 4) - (V/v_h)^2 / 2)
  (Zeng, Xu & Zhang 2019, "Energy minimization for wireless communication with rotary-wing UAV",
  IEEE Trans. Wireless Commun. 18(4), eq. (12), induced term).
- Axial climb at v_c >= 0 (momentum theory): induced + climb power
  T * (v_c / 2 + sqrt((v_c / 2)^2 + v_0^2)); it adds between T v_c / 2 (slow climb) and T v_c (fast).
- Descent (v_c < 0): momentum theory fails in the vortex-ring state, so the induced velocity
  follows Leishman's empirical curve (Principles of Helicopter Aerodynamics, 2nd ed., eq. 2.142):
  v_i / v_0 = kappa - 1.125 x - 1.372 x^2 - 1.718 x^3 - 0.655 x^4, x = v_c / v_0, for -2 <= x < 0,
  and the windmill-brake solution below; the power T (v_c + v_i) is floored at 0: the rotors
  never regenerate.
- Profile power P_0 (1 + 3 V^2 / U_tip^2) (Zeng eq. (12), first term) with
  P_0 = (1 / FM - kappa) * T^1.5 / sqrt(2 rho A): at hover, ideal / total rotor power = FM
  (figure of merit); rotor speed scales as sqrt(T / rho), hence the same T^1.5 / sqrt(rho) law.
- Parasite power |D_h . v_h| of the horizontal drag (Zeng eq. (12), third term, with the drag of
  ``terrafollow.vehicle.aero``); vertical drag enters through the thrust T (climb: T v_c includes it). And the
  horizontal kinetic power m a_h . v_h (negative while braking, but the rotor power never goes below
  the profile power).
- Electrical power = rotor power / motor_efficiency + avionics power.

The induced term carries kappa (induced_power_factor) as in Zeng et al.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.vehicle.aero import drag_force_n, isa_density_kgpm3
from terrafollow.vehicle.params import GRAVITY_MPS2, VehicleParams
from terrafollow.vehicle.shaping import NUMPY_OPS, Ops


def hover_power_w(params: VehicleParams, alt_amsl_m: ArrayLike = 0.0) -> NDArray[np.float64]:
    """Electrical hover power (W) at an ISA altitude (m AMSL)."""
    zero = np.zeros((np.size(alt_amsl_m), 3))
    return electrical_power_w(params, zero, zero, isa_density_kgpm3(np.ravel(alt_amsl_m)))


def electrical_power_w(params: VehicleParams, velocity_mps: ArrayLike, accel_mps2: ArrayLike,
                       density_kgpm3: ArrayLike) -> NDArray[np.float64]:
    """Electrical power (W, shape (N,)) at velocity and acceleration (m/s, m/s^2, (N, 3) ENU; still air).

    ``density_kgpm3`` has shape (N,) (see ``terrafollow.vehicle.aero``); the drag is taken at the
    thrust that acceleration needs (``aero.drag_force_n``, the airframe's part). Model and sources:
    module docstring.
    """
    v = np.asarray(velocity_mps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    rho = np.broadcast_to(np.asarray(density_kgpm3, dtype=float), v.shape[:1])
    d = drag_force_n(params, v, rho, a, rotor=False)
    return np.asarray(power_components_w(NUMPY_OPS, params, v[:, 0], v[:, 1], v[:, 2], a[:, 0], a[:, 1], a[:, 2], rho,
                                         d[:, 0], d[:, 1], d[:, 2]), dtype=float)


def power_components_w(o: Ops, params: VehicleParams, vx: Any, vy: Any, vz: Any, ax: Any, ay: Any, az: Any,
                       rho: Any, dx: Any, dy: Any, dz: Any) -> Any:
    """``electrical_power_w`` on components (arrays (N,) with ``NUMPY_OPS``, floats with ``SCALAR_OPS``),
    given the airframe's drag force ``d`` (N)."""
    m = params.mass_kg
    fx, fy, fz = m * ax - dx, m * ay - dy, m * (az + GRAVITY_MPS2) - dz
    thrust = o.sqrt(fx * fx + fy * fy + fz * fz)
    disc_area = params.rotor_count * math.pi * params.rotor_radius_m ** 2
    v_hover = o.sqrt(thrust / (2.0 * disc_area * rho))
    v_h2 = vx * vx + vy * vy
    safe_vh = o.maximum(v_hover, 1e-9)
    mu2 = v_h2 / (safe_vh * safe_vh)
    v_level = v_hover * o.sqrt(o.sqrt(1.0 + 0.25 * mu2 * mu2) - 0.5 * mu2)
    kappa = params.induced_power_factor
    climb = kappa * thrust * (0.5 * vz + o.sqrt(0.25 * vz * vz + v_level * v_level))
    x = vz / o.maximum(v_level, 1e-9)
    vrs_vi = v_level * (kappa - x * (1.125 + x * (1.372 + x * (1.718 + 0.655 * x))))
    brake_vi = -0.5 * vz - o.sqrt(o.maximum(0.25 * vz * vz - v_level * v_level, 0.0))
    descent = o.maximum(thrust * (vz + o.where(x >= -2.0, vrs_vi, brake_vi)), 0.0)
    induced = o.where(vz >= 0.0, climb, descent)
    profile = ((1.0 / params.figure_of_merit - kappa) * thrust * v_hover
               * (1.0 + (3.0 / params.tip_speed_mps ** 2) * v_h2))
    parasite = abs(dx * vx + dy * vy)
    kinetic = m * (ax * vx + ay * vy)
    rotor = profile + o.maximum(induced + parasite + kinetic, 0.0)
    return rotor * (1.0 / params.motor_efficiency) + params.avionics_power_w
