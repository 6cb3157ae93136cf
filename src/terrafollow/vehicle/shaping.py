"""Jerk- and acceleration-limited velocity shaping, written per component for two numeric backends.

A re-implementation of the ideas in ArduPilot's ``libraries/AP_Math/control.cpp``
(``sqrt_controller``, ``shape_vel_accel``, ``shape_vel_accel_xy``, ``limit_accel_corner_xy``,
``shape_accel``) and ``AC_PosControl::calculate_overspeed_gain``: the desired acceleration moves
towards a square-root-controller target at no more than the jerk limit, so the desired velocity
follows an S-curve.

Every function takes an ``Ops`` backend first and works on components (x, y separately): with
``NUMPY_OPS`` the components are arrays (N,) over vehicles; with ``SCALAR_OPS`` they are Python
floats, which is ~20x faster for a single vehicle (NumPy's per-call overhead dominates at N = 1).
The same code runs in both cases.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

OVERSPEED_GAIN_Z = 2.0
"""AC_PosControl: above the configured climb/descent rate, accel and jerk limits scale by 2 v / v_lim."""

MAX_DECEL_Z_MPS2 = 7.5
"""AC_PosControl::input_vel_accel_z caps the downward acceleration limit at 7.5 m/s^2."""

_TINY = 1e-12


class Ops:
    """Element-wise primitives of one backend: arrays (NumPy) or Python floats (math)."""

    def __init__(self, minimum: Any, maximum: Any, sqrt: Any, copysign: Any, where: Any, any_true: Any) -> None:
        self.minimum = minimum
        self.maximum = maximum
        self.sqrt = sqrt
        self.copysign = copysign
        self.where = where
        self.any_true = any_true


NUMPY_OPS = Ops(np.minimum, np.maximum, np.sqrt, np.copysign, np.where, lambda c: bool(np.any(c)))
SCALAR_OPS = Ops(min, max, math.sqrt, math.copysign, lambda c, a, b: a if c else b, bool)


def sqrt_controller(o: Ops, error: Any, p: Any, second_ord_lim: Any, dt: float) -> Any:
    """Linear near zero, sqrt(2 a e) beyond ``second_ord_lim / p^2``; never overshoots in one step."""
    abs_err = abs(error)
    linear_dist = second_ord_lim / (p * p)
    rate = o.where(abs_err > linear_dist,
                   o.sqrt(o.maximum(2.0 * second_ord_lim * (abs_err - 0.5 * linear_dist), 0.0)),
                   abs_err * p)
    return o.copysign(o.minimum(rate, abs_err / dt), error)


def overspeed_gain(o: Ops, vel_desired_up_mps: Any, speed_up_mps: float, speed_dn_mps: float) -> Any:
    """Multiplier (>= 1) of the vertical accel/jerk limits when the desired climb exceeds the limits."""
    v = vel_desired_up_mps
    return o.where(v > speed_up_mps, (OVERSPEED_GAIN_Z / speed_up_mps) * v,
                   o.where(v < -speed_dn_mps, (-OVERSPEED_GAIN_Z / speed_dn_mps) * v, 1.0))


def shape_vel_accel(o: Ops, vel_cmd: Any, vel: Any, accel: Any, accel_min: Any, accel_max: Any,
                    jerk_max: Any, dt: float) -> Any:
    """New desired acceleration on one axis towards ``vel_cmd`` from desired ``vel``/``accel``."""
    vel_error = vel_cmd - vel
    kpa = jerk_max / o.where(vel_error > 0.0, accel_max, -accel_min)
    target = o.minimum(o.maximum(sqrt_controller(o, vel_error, kpa, jerk_max, dt), accel_min), accel_max)
    step = jerk_max * dt
    return accel + o.minimum(o.maximum(target - accel, -step), step)


def limit_accel_corner_xy(o: Ops, vx: Any, vy: Any, ax: Any, ay: Any, accel_max: float) -> tuple[Any, Any]:
    """Limit (ax, ay) to ``accel_max``: braking along (vx, vy) first, otherwise cross-track first.

    With zero velocity this reduces to a plain length limit (the braking branch with no along part).
    """
    length = o.sqrt(ax * ax + ay * ay)
    if not o.any_true(length > accel_max):
        return ax, ay                                     # inside the budget both regimes are identity
    pre = o.where(length > 2.0 * accel_max, 2.0 * accel_max / o.maximum(length, _TINY), 1.0)
    pax, pay = ax * pre, ay * pre
    speed = o.sqrt(vx * vx + vy * vy)
    inv = 1.0 / o.where(speed > 0.0, speed, 1.0)
    ux, uy = vx * inv, vy * inv
    along = pax * ux + pay * uy
    cx, cy = pax - ux * along, pay - uy * along
    cross = o.sqrt(cx * cx + cy * cy)
    amax2 = accel_max * accel_max
    cross_nb = o.minimum(cross, accel_max)
    along_nb = o.minimum(along, o.sqrt(o.maximum(amax2 - cross_nb * cross_nb, 0.0)))
    along_b = o.maximum(along, -accel_max)
    cross_b = o.minimum(cross, o.sqrt(o.maximum(amax2 - along_b * along_b, 0.0)))
    braking = along <= 0.0
    new_along = o.where(braking, along_b, along_nb)
    new_cross = o.where(braking, cross_b, cross_nb)
    cs = o.where(cross > 0.0, new_cross / o.maximum(cross, _TINY), 0.0)
    return cx * cs + ux * new_along, cy * cs + uy * new_along


def shape_vel_accel_xy(o: Ops, cmd_x: Any, cmd_y: Any, vx: Any, vy: Any, ax: Any, ay: Any,
                       accel_max: float, jerk_max: float, dt: float) -> tuple[Any, Any]:
    """New desired horizontal acceleration towards the commanded velocity (cmd_x, cmd_y)."""
    ex, ey = cmd_x - vx, cmd_y - vy
    err = o.sqrt(ex * ex + ey * ey)
    scale = sqrt_controller(o, err, jerk_max / accel_max, jerk_max, dt) / o.maximum(err, _TINY)
    tx, ty = limit_accel_corner_xy(o, vx, vy, ex * scale, ey * scale, accel_max)
    dx, dy = tx - ax, ty - ay
    step = jerk_max * dt
    d = o.sqrt(dx * dx + dy * dy)
    s = o.where(d > step, step / o.maximum(d, _TINY), 1.0)
    return ax + dx * s, ay + dy * s


def shape_pos_vel_accel(o: Ops, pos_cmd: Any, pos: Any, vel: Any, accel: Any, vel_min: Any, vel_max: Any,
                        accel_min: Any, accel_max: Any, jerk_max: Any, dt: float) -> Any:
    """New desired acceleration on one axis towards the position ``pos_cmd`` (at rest) from ``pos``/``vel``/``accel``:
    the square-root controller's velocity (half the braking acceleration and jerk, as ArduPilot's
    ``shape_pos_vel_accel``), limited to [``vel_min``, ``vel_max``], then :func:`shape_vel_accel`."""
    error = pos_cmd - pos
    brake = o.where(error > 0.0, -accel_min, accel_max)
    vel_cmd = sqrt_controller(o, error, 0.5 * jerk_max / brake, 0.5 * brake, dt)
    vel_cmd = o.minimum(o.maximum(vel_cmd, vel_min), vel_max)
    return shape_vel_accel(o, vel_cmd, vel, accel, accel_min, accel_max, jerk_max, dt)
