"""numba kernels of the vehicle model: every physics step of one ``advance`` in one compiled call.

These functions know nothing of ``VehicleParams``: they take the state as one array (S, N)
(rows in ``layout.STATE`` order, one column per vehicle), the parameters as one float array
(``layout.PARAMS`` order) and the commands still to take effect as arrays. They are a scalar
translation of :class:`terrafollow.vehicle.multicopter.ReferenceMulticopter` (NumPy over the
vehicle axis, or Python floats for one vehicle), which stays the reference: the agreement test
(tests/test_vehicle_kernels.py) holds them to 1e-9 on the shared missions and the built-in scenario.

Two differences of form, none of result: the time schedule of the physics steps (step lengths,
where a command takes effect, whether GUID_TIMEOUT has run out) is the same for every vehicle,
so it is worked out once and every vehicle is then stepped through it on its own; and the lean
limit direction is kept per vehicle (the reference keeps it for the batch while any is saturated,
which multiplies the others' moves by exactly 1).
Compiled with ``cache=True``: the first call in a fresh environment compiles (seconds), later
processes load the machine code from numba's cache (``__pycache__``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from terrafollow.vehicle.aero import (
    GAS_CONSTANT_JPKGK,
    LAPSE_RATE_KPM,
    MIN_COURSE_SPEED_MPS,
    PRESSURE_EXPONENT,
    SEA_LEVEL_DENSITY_KGPM3,
    SEA_LEVEL_PRESSURE_PA,
    SEA_LEVEL_TEMPERATURE_K,
)
from terrafollow.vehicle.layout import *  # noqa: F403  (state rows and parameter entries, named in the kernels)

_TINY = 1e-12
_EPS_T = 1e-9


@njit(cache=True)
def _sqrt_controller(error, p, second_ord_lim, dt):
    abs_err = abs(error)
    linear_dist = second_ord_lim / (p * p)
    if abs_err > linear_dist:
        rate = math.sqrt(max(2.0 * second_ord_lim * (abs_err - 0.5 * linear_dist), 0.0))
    else:
        rate = abs_err * p
    return math.copysign(min(rate, abs_err / dt), error)


@njit(cache=True)
def _shape_vel_accel(vel_cmd, vel, accel, accel_min, accel_max, jerk_max, dt):
    vel_error = vel_cmd - vel
    kpa = jerk_max / (accel_max if vel_error > 0.0 else -accel_min)
    target = min(max(_sqrt_controller(vel_error, kpa, jerk_max, dt), accel_min), accel_max)
    step = jerk_max * dt
    return accel + min(max(target - accel, -step), step)


@njit(cache=True)
def _limit_accel_corner_xy(vx, vy, ax, ay, accel_max):
    length = math.sqrt(ax * ax + ay * ay)
    if not length > accel_max:
        return ax, ay
    pre = 2.0 * accel_max / max(length, _TINY) if length > 2.0 * accel_max else 1.0
    pax, pay = ax * pre, ay * pre
    speed = math.sqrt(vx * vx + vy * vy)
    inv = 1.0 / (speed if speed > 0.0 else 1.0)
    ux, uy = vx * inv, vy * inv
    along = pax * ux + pay * uy
    cx, cy = pax - ux * along, pay - uy * along
    cross = math.sqrt(cx * cx + cy * cy)
    amax2 = accel_max * accel_max
    if along <= 0.0:
        new_along = max(along, -accel_max)
        new_cross = min(cross, math.sqrt(max(amax2 - new_along * new_along, 0.0)))
    else:
        new_cross = min(cross, accel_max)
        new_along = min(along, math.sqrt(max(amax2 - new_cross * new_cross, 0.0)))
    cs = new_cross / max(cross, _TINY) if cross > 0.0 else 0.0
    return cx * cs + ux * new_along, cy * cs + uy * new_along


@njit(cache=True)
def _shape_vel_accel_xy(cmd_x, cmd_y, vx, vy, ax, ay, accel_max, jerk_max, dt):
    ex, ey = cmd_x - vx, cmd_y - vy
    err = math.sqrt(ex * ex + ey * ey)
    scale = _sqrt_controller(err, jerk_max / accel_max, jerk_max, dt) / max(err, _TINY)
    tx, ty = _limit_accel_corner_xy(vx, vy, ex * scale, ey * scale, accel_max)
    dx, dy = tx - ax, ty - ay
    step = jerk_max * dt
    d = math.sqrt(dx * dx + dy * dy)
    s = step / max(d, _TINY) if d > step else 1.0
    return ax + dx * s, ay + dy * s


@njit(cache=True)
def drag_accel_mps2(prm, vx, vy, vz, ux, uy, uz, rho, rotor):
    """``aero.drag_accel_mps2`` on floats."""
    g = prm[P_G]
    tn = math.sqrt(ux * ux + uy * uy + g * g)
    zx, zy, zz = ux / tn, uy / tn, g / tn
    sh = math.sqrt(vx * vx + vy * vy)
    if sh > MIN_COURSE_SPEED_MPS:
        inv = 1.0 / sh
        hx, hy = vx * inv, vy * inv
    else:
        hx, hy = 1.0, 0.0
    d = hx * zx + hy * zy
    bx, by, bz = hx - d * zx, hy - d * zy, -d * zz
    bn = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / bn, by / bn, bz / bn
    yx, yy, yz = zy * bz - zz * by, zz * bx - zx * bz, zx * by - zy * bx
    vbx = vx * bx + vy * by + vz * bz
    vby = vx * yx + vy * yy + vz * yz
    vbz = vx * zx + vy * zy + vz * zz
    cq = -0.5 * rho / prm[P_MASS]
    fx, fy = cq * prm[P_CDA] * abs(vbx) * vbx, cq * prm[P_CDA] * abs(vby) * vby
    fz = cq * prm[P_CDA_UP] * abs(vbz) * vbz
    if not rotor:
        return fx * bx + fy * yx + fz * zx, fx * by + fy * yy + fz * zy, fx * bz + fy * yz + fz * zz
    thrust_g = abs(1.0 + uz / g) * math.sqrt(1.0 + (ux * ux + uy * uy) / (g * g))
    lin = -prm[P_ROTOR_DRAG] * math.sqrt(rho / SEA_LEVEL_DENSITY_KGPM3 * thrust_g)
    return (fx * bx + fy * yx + fz * zx + lin * vx,
            fx * by + fy * yy + fz * zy + lin * vy,
            fx * bz + fy * yz + fz * zz + lin * vz)


@njit(cache=True)
def electrical_power_w(prm, vx, vy, vz, ax, ay, az, rho, dx, dy, dz):
    """One vehicle's electrical power (W) with airframe drag ``d`` (N): ``energy.power_components_w`` on floats."""
    m = prm[P_MASS]
    fx, fy, fz = m * ax - dx, m * ay - dy, m * (az + prm[P_G]) - dz
    thrust = math.sqrt(fx * fx + fy * fy + fz * fz)
    v_hover = math.sqrt(thrust / (2.0 * prm[P_DISC] * rho))
    v_h2 = vx * vx + vy * vy
    safe_vh = max(v_hover, 1e-9)
    mu2 = v_h2 / (safe_vh * safe_vh)
    v_level = v_hover * math.sqrt(math.sqrt(1.0 + 0.25 * mu2 * mu2) - 0.5 * mu2)
    kappa = prm[P_KAPPA]
    if vz >= 0.0:
        induced = kappa * thrust * (0.5 * vz + math.sqrt(0.25 * vz * vz + v_level * v_level))
    else:
        x = vz / max(v_level, 1e-9)
        if x >= -2.0:
            vi = v_level * (kappa - x * (1.125 + x * (1.372 + x * (1.718 + 0.655 * x))))
        else:
            vi = -0.5 * vz - math.sqrt(max(0.25 * vz * vz - v_level * v_level, 0.0))
        induced = max(thrust * (vz + vi), 0.0)
    profile = ((1.0 / prm[P_FOM] - kappa) * thrust * v_hover * (1.0 + (3.0 / prm[P_TIP] ** 2) * v_h2))
    parasite = abs(dx * vx + dy * vy)
    kinetic = m * (ax * vx + ay * vy)
    rotor = profile + max(induced + parasite + kinetic, 0.0)
    return rotor * (1.0 / prm[P_MOTOR_EFF]) + prm[P_AVIONICS]


@njit(cache=True)
def air_density_kgpm3(alt_amsl_m, temperature_k):
    """``aero.air_density_kgpm3`` on one float; ``temperature_k`` NaN for the ISA temperature."""
    h = min(alt_amsl_m, 11000.0)
    theta = 1.0 - LAPSE_RATE_KPM * h / SEA_LEVEL_TEMPERATURE_K
    temperature = SEA_LEVEL_TEMPERATURE_K * theta if math.isnan(temperature_k) else temperature_k
    return SEA_LEVEL_PRESSURE_PA * theta ** PRESSURE_EXPONENT / (GAS_CONSTANT_JPKGK * temperature)


@njit(cache=True)
def _alpha(dt, tc):
    return 1.0 - math.exp(-dt / tc) if tc > 0 else 1.0


@njit(cache=True)
def _fly_vehicle(x, i, prm, steps, hs, take, use, a_h, a_z, a_alt, lo_at, end0, commands, hist_t, hist_z,
                 duration_s):
    """Vehicle ``i`` through the step schedule made by ``advance``; its column of ``x`` in place."""
    kacc, iacc = prm[P_ACCZ_K], prm[P_ACCZ_I]
    cx, cy, cz = x[CX, i], x[CY, i], x[CZ, i]
    px, py, pz, vx, vy, vz = x[PX, i], x[PY, i], x[PZ, i], x[VX, i], x[VY, i], x[VZ, i]
    ax, ay, az = x[AX, i], x[AY, i], x[AZ, i]
    ux, uy, uz, jz = x[UX, i], x[UY, i], x[UZ, i], x[JZ, i]
    pdx, pdy, pdz, vdx, vdy, vdz = x[PDX, i], x[PDY, i], x[PDZ, i], x[VDX, i], x[VDY, i], x[VDZ, i]
    adx, ady, adz = x[ADX, i], x[ADY, i], x[ADZ, i]
    lx, ly = x[LIMX, i], x[LIMY, i]
    ivx, ivy = x[IVX, i], x[IVY, i]
    rho = air_density_kgpm3(x[PZ, i], prm[P_AIR_TEMP_K])  # the air density of the altitude at the start of the interval
    alt_est = x[ALT_EST, i]
    kxy, kz, kvh, kvz = prm[P_POSXY], prm[P_POSZ], prm[P_VELXY], prm[P_VELZ]
    ki, imax = prm[P_VELXY_I], prm[P_VELXY_IMAX]
    for k in range(steps):
        dt = hs[k]
        j = take[k]
        if j >= 0:
            cx, cy, cz = commands[j, i, 0], commands[j, i, 1], commands[j, i, 2]
        if use[k]:
            ccx, ccy, ccz = cx, cy, cz
        else:
            ccx = ccy = ccz = 0.0
        hh = 0.5 * dt * dt
        dpx, dpy, dpz = vdx * dt + hh * adx, vdy * dt + hh * ady, vdz * dt + hh * adz
        dvx, dvy = adx * dt, ady * dt
        ex, ey = pdx - px, pdy - py
        wx, wy = vdx + kxy * ex - vx, vdy + kxy * ey - vy
        if (dpx * lx + dpy * ly) > 0 and (ex * lx + ey * ly) > 0:
            dpx, dpy = dpx * 0.0, dpy * 0.0
        if (dvx * lx + dvy * ly) > 0 and (wx * lx + wy * ly) > 0 and (vdx * lx + vdy * ly) >= 0:
            dvx, dvy = dvx * 0.0, dvy * 0.0
        pdx, pdy, pdz = pdx + dpx, pdy + dpy, pdz + dpz
        vdx, vdy, vdz = vdx + dvx, vdy + dvy, vdz + adz * dt

        if vdz > prm[P_SPEED_UP]:
            gain = (prm[P_OVERSPEED] / prm[P_SPEED_UP]) * vdz
        elif vdz < -prm[P_SPEED_DN]:
            gain = (-prm[P_OVERSPEED] / prm[P_SPEED_DN]) * vdz
        else:
            gain = 1.0
        amax = prm[P_ACCEL_Z] * gain
        adz = _shape_vel_accel(ccz, vdz, adz, -min(amax, prm[P_MAX_DECEL_Z]), amax, prm[P_JERK_Z] * gain, dt)
        adx, ady = _shape_vel_accel_xy(ccx, ccy, vdx, vdy, adx, ady, prm[P_ACCEL_XY], prm[P_JERK_XY], dt)

        gx, gy, gz = drag_accel_mps2(prm, vx, vy, vz, ux, uy, uz, rho, True)
        erx, ery = vdx + kxy * (pdx - px) - vx, vdy + kxy * (pdy - py) - vy
        if not ((ivx * lx + ivy * ly) > 0 and (erx * lx + ery * ly) > 0):
            ivx, ivy = ivx + ki * erx * dt, ivy + ki * ery * dt
        i_len = math.sqrt(ivx * ivx + ivy * ivy)
        if i_len > imax:
            ivx, ivy = ivx * (imax / i_len), ivy * (imax / i_len)
        ucx = adx + kvh * erx + ivx
        ucy = ady + kvh * ery + ivy
        atz = adz + kvz * (vdz + kz * (pdz - pz) - vz)
        h_max = prm[P_G] * prm[P_TAN_MAX]  # AC_PosControl limits the acceleration target to g tan(ANGLE_MAX)
        h_len = math.sqrt(ucx * ucx + ucy * ucy)
        if h_len > h_max:
            lx, ly = ucx, ucy
            scale = h_max / max(h_len, 1e-12)
            ucx, ucy = ucx * scale, ucy * scale
        else:
            lx = ly = 0.0
        ux = ux + a_h[k] * (ucx - ux)
        uy = uy + a_h[k] * (ucy - uy)
        if kacc > 0:
            eq = (kacc * (atz - gz) + jz) / (1.0 + kacc)
            uz_new = eq + (uz - eq) * a_z[k]
            jz = jz + iacc * (atz - uz_new - gz) * dt
            uz = uz_new
        else:
            uz = (atz - gz) + (uz - (atz - gz)) * a_z[k]

        tilt_gain = 1.0 + uz / prm[P_G]  # the lean atan(a_h / g) on a thrust that also lifts a_z
        ax, ay, az = ux * tilt_gain + gx, uy * tilt_gain + gy, uz + gz
        px, py, pz = px + vx * dt + hh * ax, py + vy * dt + hh * ay, pz + vz * dt + hh * az
        vx, vy, vz = vx + ax * dt, vy + ay * dt, vz + az * dt
        # altitude estimate: the true altitude sensing_delay_s ago (time-stamped history), low-passed
        hist_z[end0 + k, i] = pz
        last, j0 = end0 + k, lo_at[k]
        target = hist_t[last] - prm[P_SENSE_DELAY]
        t0, z0 = hist_t[j0], hist_z[j0, i]
        if j0 == last or t0 >= target:
            delayed = z0
        else:
            delayed = z0 + (target - t0) / (hist_t[j0 + 1] - t0) * (hist_z[j0 + 1, i] - z0)
        alt_est = alt_est + a_alt[k] * (delayed - alt_est)
    x[PX, i], x[PY, i], x[PZ, i], x[VX, i], x[VY, i], x[VZ, i] = px, py, pz, vx, vy, vz
    x[AX, i], x[AY, i], x[AZ, i], x[UX, i], x[UY, i], x[UZ, i], x[JZ, i] = ax, ay, az, ux, uy, uz, jz
    x[PDX, i], x[PDY, i], x[PDZ, i], x[VDX, i], x[VDY, i], x[VDZ, i] = pdx, pdy, pdz, vdx, vdy, vdz
    x[ADX, i], x[ADY, i], x[ADZ, i], x[LIMX, i], x[LIMY, i] = adx, ady, adz, lx, ly
    x[CX, i], x[CY, i], x[CZ, i], x[RHO, i], x[ALT_EST, i] = cx, cy, cz, rho, alt_est
    x[IVX, i], x[IVY, i] = ivx, ivy
    gx, gy, gz = drag_accel_mps2(prm, vx, vy, vz, ux, uy, uz, rho, False)
    m = prm[P_MASS]
    power = electrical_power_w(prm, vx, vy, vz, ax, ay, az, rho, m * gx, m * gy, m * gz)
    x[ENERGY, i] = x[ENERGY, i] + 0.5 * (x[POWER, i] + power) * duration_s
    x[POWER, i] = power


@njit(cache=True)
def _schedule(prm, t_s, t_cmd_s, duration_s, dt_s, due_s, hist_t, hist_lo, hist_n):
    """The step schedule of ``advance``, the same for every vehicle: step lengths, commands taken,
    GUID_TIMEOUT, the lags' factors and the altitude history entries (times written to ``hist_t``)."""
    n_due = due_s.shape[0]
    cap = int(duration_s / dt_s) + n_due + 2
    hs = np.empty(cap)
    take = np.full(cap, -1, np.int64)
    use = np.empty(cap, np.bool_)
    a_h = np.empty(cap)
    a_z = np.empty(cap)
    a_alt = np.empty(cap)
    lo_at = np.empty(cap, np.int64)
    kacc = prm[P_ACCZ_K]
    ttc = prm[P_THRUST_TC]
    # the schedule, the same for every vehicle
    end0 = hist_lo + hist_n
    t = t_s
    t_cmd = t_cmd_s
    t_end = t_s + duration_s
    nxt = 0
    k = 0
    lo = hist_lo
    while t < t_end - _EPS_T:
        h = min(dt_s, t_end - t)
        if nxt < n_due:
            due = due_s[nxt] - t
            if _EPS_T < due < h - _EPS_T:
                h = due
        while nxt < n_due and due_s[nxt] <= t + _EPS_T:
            take[k] = nxt
            nxt += 1
            t_cmd = t
        use[k] = t - t_cmd <= prm[P_GUID_TIMEOUT] + _EPS_T
        hs[k] = h
        a_h[k] = _alpha(h, prm[P_ATC_TC])
        a_z[k] = math.exp(-h * (1.0 + kacc) / ttc) if ttc > 0 else 0.0
        a_alt[k] = _alpha(h, prm[P_SENSE_LAG])
        t += h
        hist_t[end0 + k] = t
        # the oldest history entry still needed: the one at or before sensing_delay_s ago
        target = t - prm[P_SENSE_DELAY]
        while lo < end0 + k and hist_t[lo + 1] <= target:
            lo += 1
        lo_at[k] = lo
        k += 1
    return k, hs, take, use, a_h, a_z, a_alt, lo_at, end0, t, t_cmd, nxt, lo


@njit(cache=True)
def advance(x, prm, t_s, t_cmd_s, duration_s, dt_s, due_s, commands, hist_t, hist_z, hist_lo, hist_n):
    """Integrate every vehicle ``duration_s`` seconds in steps of ``dt_s``; state ``x`` (S, N) in place.

    ``due_s`` (P,) sorted times at which ``commands`` (P, N, 3) take effect (a step straddling
    one is split there). ``hist_t`` (H,) and ``hist_z`` (H, N): time-stamped true altitudes for
    the sensing delay, live in ``[hist_lo, hist_lo + hist_n)``; the caller leaves room for one
    entry per step (``int(duration_s / dt_s) + P + 2``). Returns ``(t_s, t_cmd_s, commands
    taken, hist_lo, hist_n)`` after the interval.
    """
    steps, hs, take, use, a_h, a_z, a_alt, lo_at, end0, t, t_cmd, nxt, lo = _schedule(
        prm, t_s, t_cmd_s, duration_s, dt_s, due_s, hist_t, hist_lo, hist_n)
    for i in range(x.shape[1]):
        _fly_vehicle(x, i, prm, steps, hs, take, use, a_h, a_z, a_alt, lo_at, end0, commands, hist_t, hist_z,
                     duration_s)
    return t, t_cmd, nxt, lo, end0 + steps - lo


@njit(cache=True, parallel=True)
def advance_parallel(x, prm, t_s, t_cmd_s, duration_s, dt_s, due_s, commands, hist_t, hist_z, hist_lo, hist_n):
    """``advance`` with the vehicles shared among numba's threads (worth it from ``PARALLEL_MIN_N``)."""
    steps, hs, take, use, a_h, a_z, a_alt, lo_at, end0, t, t_cmd, nxt, lo = _schedule(
        prm, t_s, t_cmd_s, duration_s, dt_s, due_s, hist_t, hist_lo, hist_n)
    for i in prange(x.shape[1]):
        _fly_vehicle(x, i, prm, steps, hs, take, use, a_h, a_z, a_alt, lo_at, end0, commands, hist_t, hist_z,
                     duration_s)
    return t, t_cmd, nxt, lo, end0 + steps - lo


PARALLEL_MIN_N = 256
"""Batches from this size are stepped on all cores: below it, starting the threads costs more."""
