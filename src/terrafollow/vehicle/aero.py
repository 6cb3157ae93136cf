"""Air density and the airframe's drag, written per component for the two numeric backends of ``shaping``.

Drag is what ArduPilot's own multicopter simulator (SITL ``SIM_Frame::calculate_forces``) applies,
and what the shared SITL recordings show (docs/vehicle-model.md): along each body axis i

    D_i = -(rho/2 CdA_i |v_i| v_i + m k sqrt((rho / rho_0) (T / m g)) v_i),

v the airspeed in the body frame (x forward along the course, z along the thrust), CdA_i the
quadratic drag area (``drag_area_m2`` forward and sideways, ``drag_area_up_m2`` along the thrust)
and k (``rotor_drag_per_s``) the rotors' momentum drag, linear in airspeed, growing with the air mass
the rotors move (sqrt(rho T)). At cruise it is half of the drag: the drag of a multicopter is far from
quadratic (SITL at 2.5 km: 0.42 m/s^2 at 1.5 m/s, 3.6 m/s^2 at 8.5 m/s). The body frame matters when
the vehicle leans: pitched forward 25 degrees while descending at 4.5 m/s, its forward airspeed is
only 5 of its 7.5 m/s and the rest blows through the rotors.

The attitude is the one AC_PosControl commands, thrust along (a_x, a_y, g) (lean atan(a_h / g)),
and the heading follows the course over the ground (ArduCopter's GUIDED yaw: the SITL recordings' yaw is
within 1 degree of the course), which in a wind is not the airspeed's direction: the model has no
attitude state of its own.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.vehicle.params import GRAVITY_MPS2, VehicleParams
from terrafollow.vehicle.shaping import NUMPY_OPS, Ops
from terrafollow.vehicle.wind import Wind

SEA_LEVEL_DENSITY_KGPM3 = 1.225
SEA_LEVEL_TEMPERATURE_K = 288.15
LAPSE_RATE_KPM = 0.0065
GAS_CONSTANT_JPKGK = 287.05287
SEA_LEVEL_PRESSURE_PA = SEA_LEVEL_DENSITY_KGPM3 * GAS_CONSTANT_JPKGK * SEA_LEVEL_TEMPERATURE_K  # 101325 Pa
PRESSURE_EXPONENT = GRAVITY_MPS2 / (GAS_CONSTANT_JPKGK * LAPSE_RATE_KPM)
MIN_COURSE_SPEED_MPS = 0.3
"""Below this horizontal speed the heading is taken as east (the drag is then nearly isotropic)."""


def isa_density_kgpm3(alt_amsl_m: ArrayLike) -> NDArray[np.float64]:
    """ISA troposphere air density (kg/m^3) at altitude above mean sea level (m), valid below 11 km."""
    return air_density_kgpm3(alt_amsl_m, None)


def air_density_kgpm3(alt_amsl_m: ArrayLike, temperature_c: float | None) -> NDArray[np.float64]:
    """Air density (kg/m^3): the ISA pressure of the altitude (m AMSL, below 11 km) at the ISA
    temperature (``temperature_c`` None) or at one temperature (deg C) at every altitude, as SITL's
    frame model has it (its ``refTempC``, 25 deg C)."""
    h = np.minimum(np.asarray(alt_amsl_m, dtype=float), 11000.0)
    theta = 1.0 - LAPSE_RATE_KPM * h / SEA_LEVEL_TEMPERATURE_K
    pressure = SEA_LEVEL_PRESSURE_PA * theta ** PRESSURE_EXPONENT
    temperature = SEA_LEVEL_TEMPERATURE_K * theta if temperature_c is None else temperature_c + 273.15
    return pressure / (GAS_CONSTANT_JPKGK * temperature)


def drag_accel_mps2(o: Ops, params: VehicleParams, vx: Any, vy: Any, vz: Any, ux: Any, uy: Any, uz: Any,
                    rho: Any, rotor: bool = True, course: tuple[Any, Any] | None = None) -> tuple[Any, Any, Any]:
    """Drag acceleration (m/s^2, east/north/up) at airspeed ``v`` (m/s) and thrust acceleration ``u``
    (m/s^2: horizontal as commanded to the attitude, vertical excess over g), density ``rho``;
    ``rotor`` False: the airframe's quadratic drag alone (the parasite drag of the power model, whose
    rotor terms already pay for the rotors' own drag); ``course``: the ground velocity (east, north)
    the heading follows (None: the airspeed's, still air). Components are arrays (N,) with
    ``NUMPY_OPS`` or floats with ``SCALAR_OPS``."""
    g = GRAVITY_MPS2
    # body z: the thrust axis; body x: the course, square to it; body y completes the frame
    tn = o.sqrt(ux * ux + uy * uy + g * g)
    zx, zy, zz = ux / tn, uy / tn, g / tn
    cx, cy = (vx, vy) if course is None else course
    sh = o.sqrt(cx * cx + cy * cy)
    moving = sh > MIN_COURSE_SPEED_MPS
    inv = 1.0 / o.maximum(sh, MIN_COURSE_SPEED_MPS)
    hx, hy = o.where(moving, cx * inv, 1.0), o.where(moving, cy * inv, 0.0)
    d = hx * zx + hy * zy
    bx, by, bz = hx - d * zx, hy - d * zy, -d * zz
    bn = o.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / bn, by / bn, bz / bn
    yx, yy, yz = zy * bz - zz * by, zz * bx - zx * bz, zx * by - zy * bx
    vbx = vx * bx + vy * by + vz * bz
    vby = vx * yx + vy * yy + vz * yz
    vbz = vx * zx + vy * zy + vz * zz
    cq = -0.5 * rho / params.mass_kg
    fx, fy = cq * params.drag_area_m2 * abs(vbx) * vbx, cq * params.drag_area_m2 * abs(vby) * vby
    fz = cq * params.drag_area_up_m2 * abs(vbz) * vbz
    if not rotor:
        return fx * bx + fy * yx + fz * zx, fx * by + fy * yy + fz * zy, fx * bz + fy * yz + fz * zz
    thrust_g = abs(1.0 + uz / g) * o.sqrt(1.0 + (ux * ux + uy * uy) / (g * g))
    lin = -params.rotor_drag_per_s * o.sqrt(rho / SEA_LEVEL_DENSITY_KGPM3 * thrust_g)
    return (fx * bx + fy * yx + fz * zx + lin * vx,
            fx * by + fy * yy + fz * zy + lin * vy,
            fx * bz + fy * yz + fz * zz + lin * vz)


def drag_force_n(params: VehicleParams, velocity_mps: ArrayLike, density_kgpm3: ArrayLike,
                 thrust_accel_mps2: ArrayLike | None = None, rotor: bool = True,
                 ground_velocity_mps: ArrayLike | None = None) -> NDArray[np.float64]:
    """Drag force (N, shape (N, 3) ENU) at airspeed (m/s, (N, 3)) and density (kg/m^3, (N,)); the
    attitude from ``thrust_accel_mps2`` (N, 3), level hover thrust if None; ``rotor`` as in
    ``drag_accel_mps2``; ``ground_velocity_mps`` (N, 3) the course the heading follows (None: still air)."""
    v = np.atleast_2d(np.asarray(velocity_mps, dtype=float))
    u = np.zeros_like(v) if thrust_accel_mps2 is None else np.atleast_2d(np.asarray(thrust_accel_mps2, dtype=float))
    rho = np.broadcast_to(np.asarray(density_kgpm3, dtype=float), v.shape[:1])
    c = None if ground_velocity_mps is None else np.atleast_2d(np.asarray(ground_velocity_mps, dtype=float))
    gx, gy, gz = drag_accel_mps2(NUMPY_OPS, params, v[:, 0], v[:, 1], v[:, 2], u[:, 0], u[:, 1], u[:, 2], rho, rotor,
                                 None if c is None else (c[:, 0], c[:, 1]))
    return params.mass_kg * np.column_stack([gx, gy, gz])


def max_level_speed_mps(params: VehicleParams, alt_amsl_m: ArrayLike, wind: Wind | None = None,
                        course_deg: float = 0.0) -> NDArray[np.float64]:
    """Top speed (m/s) in level flight at the lean limit, where drag takes all the horizontal thrust,
    at altitude (m AMSL, any shape) in the vehicle's air (``air_temperature_c``); in a ``wind``, the
    ground speed along ``course_deg`` (see :func:`climbing_top_speed_mps`)."""
    return climbing_top_speed_mps(params, alt_amsl_m, 0.0, wind, course_deg)


def climbing_top_speed_mps(params: VehicleParams, alt_amsl_m: ArrayLike, climb_mps: float, wind: Wind | None = None,
                           course_deg: ArrayLike = 0.0) -> NDArray[np.float64]:
    """Top horizontal speed (m/s) at the lean limit while climbing steadily at ``climb_mps`` (m/s, < 0
    descending) at altitude ``alt_amsl_m`` (m AMSL, any shape): the vehicle model's steady state (the
    drag in the body frame above; AC_PosControl's lean limit g tan(ANGLE_MAX) on a thrust that also holds
    the climb against its drag, less the lift a leaning body's drag gives). In a ``wind`` (its steady
    part, and the mean drag its turbulence adds), the ground speed along the track ``course_deg`` (degrees
    from north, clockwise): slower into a headwind, faster with a tailwind, and 0 where no speed holds the
    track against it; with a
    wind, ``alt_amsl_m``, ``climb_mps`` and ``course_deg`` may be arrays broadcasting together."""
    rho = np.asarray(air_density_kgpm3(alt_amsl_m, params.air_temperature_c), dtype=float)
    u_h = GRAVITY_MPS2 * math.tan(math.radians(params.angle_max_deg))
    if wind is not None:
        return _top_ground_speed_mps(params, rho, u_h, climb_mps, wind, course_deg)

    # the thrust's vertical excess that holds the climb against the vertical drag, a contraction; in
    # level flight that drag (the leaning body's lift) does not depend on the thrust: two rounds are exact
    rounds = 2 if climb_mps == 0 else 30

    def excess(v_mps: NDArray[np.float64]) -> NDArray[np.float64]:
        u_z = np.zeros_like(v_mps)
        for _ in range(rounds):
            g_x, _, g_z = drag_accel_mps2(NUMPY_OPS, params, v_mps, 0.0, climb_mps, u_h, 0.0, u_z, rho)
            u_z = -g_z
        return u_h * (1.0 + u_z / GRAVITY_MPS2) + g_x

    lo, hi = np.zeros_like(rho), np.full_like(rho, 60.0)
    for _ in range(50):  # bisection: the excess falls with speed
        mid = 0.5 * (lo + hi)
        over = excess(mid) < 0
        lo, hi = np.where(over, lo, mid), np.where(over, mid, hi)
    return 0.5 * (lo + hi)


def _gust_points_mps(wind: Wind) -> tuple[tuple[float, float, float], ...]:
    """Equal-weight gusts (east, north, up; m/s) over which the mean drag in ``wind``'s turbulence is taken: the
    six points +-sqrt(3) sigma along each axis, whose mean of a polynomial in the gust up to degree 3 is the
    Gaussian's (the quadratic drag's mean grows by CdA sigma^2 along an airspeed well above sigma); still air's
    one point without turbulence. The attitude (lagging 0.15 s) does not follow SITL's 41 ms gusts."""
    if wind.turbulence_mps == 0:
        return ((0.0, 0.0, 0.0),)
    points = []
    for axis, sigma in enumerate(wind.gust_sigma_mps):
        for sign in (1.0, -1.0):
            g = [0.0, 0.0, 0.0]
            g[axis] = sign * math.sqrt(3.0) * sigma
            points.append((g[0], g[1], g[2]))
    return tuple(points)


def _top_ground_speed_mps(params: VehicleParams, rho: NDArray[np.float64], u_h: float, climb_mps: ArrayLike, wind: Wind,
                          course_deg: ArrayLike) -> NDArray[np.float64]:
    """The top ground speed along ``course_deg`` in ``wind``: the lean limit's horizontal thrust turned
    against the drag of the airspeed (track minus wind), which then need not lie along the track.
    ``rho``, ``climb_mps`` and ``course_deg`` broadcast together (one solve for a whole table)."""
    course = np.radians(np.asarray(course_deg, float))
    rho, course, climb = np.broadcast_arrays(rho, course, np.asarray(climb_mps, float))
    cx, cy = np.sin(course), np.cos(course)
    wx, wy, wz = wind.velocity_enu_mps

    gusts = _gust_points_mps(wind)

    def excess(s_mps: NDArray[np.float64]) -> NDArray[np.float64]:
        vx, vy, vz = s_mps * cx - wx, s_mps * cy - wy, climb - wz
        ux, uy, u_z = u_h * cx, u_h * cy, np.zeros_like(s_mps)
        for _ in range(30):  # the attitude that faces the drag it makes, a contraction
            g_x = g_y = g_z = 0.0
            for dx, dy, dz in gusts:  # the mean drag over the gusts, at the attitude of the mean
                a_x, a_y, a_z = drag_accel_mps2(NUMPY_OPS, params, vx - dx, vy - dy, vz - dz, ux, uy, u_z, rho,
                                                course=(s_mps * cx, s_mps * cy))
                g_x, g_y, g_z = g_x + a_x / len(gusts), g_y + a_y / len(gusts), g_z + a_z / len(gusts)
            g_h = np.maximum(np.hypot(g_x, g_y), 1e-12)
            ux, uy, u_z = -u_h * g_x / g_h, -u_h * g_y / g_h, -g_z
        return u_h * (1.0 + u_z / GRAVITY_MPS2) - g_h

    # from the speed at which the track needs no airspeed along it (the excess falls beyond it)
    lo = np.maximum(cx * wx + cy * wy, 0.0)
    held = excess(lo) >= 0
    hi = 60.0 + lo
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        over = excess(mid) < 0
        lo, hi = np.where(over, lo, mid), np.where(over, mid, hi)
    return np.where(held, 0.5 * (lo + hi), 0.0)
