"""Batched multicopter under ArduCopter GUIDED velocity control (velocity-only SET_POSITION_TARGET).

Each physics step (``VehicleParams.physics_dt_s``) does what AC_PosControl does at 400 Hz:

1. A command acts ``command_latency_s`` after it is sent; without a new one for GUID_TIMEOUT the
   commanded velocity becomes zero (brake to a hover).
2. The desired position/velocity move on with the desired acceleration (``update_pos_vel_accel``);
   horizontally not along the direction the lean limit saturated in (ArduPilot's limit vector).
3. The desired acceleration is shaped towards the command: vertical ``shape_vel_accel`` with the
   overspeed gain, horizontal ``shape_vel_accel_xy`` (see ``terrafollow.vehicle.shaping``).
4. Tracking: acceleration target = desired accel + PSC_VEL*_P (desired vel + PSC_POS*_P pos
   error - vel). Horizontally plus drag compensation (the converged velocity integrators), limited
   by the lean angle ANGLE_MAX, then a first-order lag (ATC_INPUT_TC). Vertically through
   ArduCopter's acceleration PI around the hover throttle (PSC_ACCZ_P/I, MOT_THST_HOVER) with the
   motor lag, solved exactly over each step: only part of a change in the target is answered at
   once, the integrator brings the rest (and cancels vertical drag).
5. Rigid-body integration with quadratic drag (horizontal |v_h| v_h, vertical |v_z| v_z) at the
   ISA density of the altitude,
   electrical power (``terrafollow.vehicle.energy``) and energy, and the altitude estimate
   (delayed and low-passed true altitude, see ``VehicleParams``).

A command takes effect ``latency_s`` after it is sent, at that instant: a physics step that would
straddle it is split there.

Frame: east/north/up metres; up in the DEM datum, taken as AMSL for the air density.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.errors import ConfigurationError
from terrafollow.vehicle.energy import drag_force_n, isa_density_kgpm3, power_components_w
from terrafollow.vehicle.params import GRAVITY_MPS2, VehicleParams
from terrafollow.vehicle.shaping import (
    MAX_DECEL_Z_MPS2,
    NUMPY_OPS,
    SCALAR_OPS,
    overspeed_gain,
    shape_vel_accel,
    shape_vel_accel_xy,
)

Array = NDArray[np.float64]


def max_level_speed_mps(params: VehicleParams, alt_amsl_m: ArrayLike) -> Array:
    """Lean-limited top speed in level flight (m/s) at an ISA altitude (m AMSL).

    Drag at full lean balances the horizontal thrust: rho/2 CdA v^2 = m g tan(ANGLE_MAX).
    """
    rho = isa_density_kgpm3(alt_amsl_m)
    force_n = params.mass_kg * GRAVITY_MPS2 * math.tan(math.radians(params.angle_max_deg))
    return np.sqrt(2.0 * force_n / (rho * params.drag_area_m2))


@dataclass(frozen=True)
class Sensed:
    """What the companion computer reads: GNSS position (N, 3) ENU metres and the altitude (N,) m.

    ``position_m`` carries GNSS noise on east/north (its up column is the true altitude);
    ``alt_m`` is the altitude estimate (delayed, low-passed, with barometer noise), DEM datum.
    """

    time_s: float
    position_m: Array
    alt_m: Array


class Multicopter:
    """N multicopters stepped together; arrays have a leading vehicle axis (N,).

    ``position_m`` (N, 3): initial east/north/up, m (up in the DEM datum ~ AMSL). The vehicles
    start hovering with no command; ``time_s`` starts at 0. Internally each state component is
    an array (N,) stepped with NumPy, or a Python float when N = 1 (same code, see ``shaping``).
    """

    _STATE = ("px", "py", "pz", "vx", "vy", "vz", "ax", "ay", "az", "ux", "uy", "uz",
              "pdx", "pdy", "pdz", "vdx", "vdy", "vdz", "adx", "ady", "adz", "limx", "limy",
              "cx", "cy", "cz", "rho", "power", "energy", "alt_est", "jz")

    def __init__(self, params: VehicleParams, position_m: ArrayLike, velocity_mps: ArrayLike | None = None,
                 accel_mps2: ArrayLike | None = None) -> None:
        p = np.array(position_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
            raise ConfigurationError(f"Multicopter position_m must have shape (N, 3), got {p.shape}")
        v0 = np.zeros_like(p) if velocity_mps is None else np.array(velocity_mps, dtype=float)
        a0 = np.zeros_like(p) if accel_mps2 is None else np.array(accel_mps2, dtype=float)
        for name, arr in (("position_m", p), ("velocity_mps", v0), ("accel_mps2", a0)):
            if arr.shape != p.shape:
                raise ConfigurationError(f"Multicopter {name} must have shape {p.shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
                raise ConfigurationError(f"Multicopter {name} of vehicle {bad} is not finite: {arr[bad]}")
        self.params = params
        n = p.shape[0]
        self._n = n
        self._o = SCALAR_OPS if n == 1 else NUMPY_OPS
        conv = (lambda x: float(x[0])) if n == 1 else (lambda x: np.array(x, dtype=float))
        zero = conv(np.zeros(n))
        s: dict[str, Any] = {name: zero for name in self._STATE}
        s["px"], s["py"], s["pz"] = conv(p[:, 0]), conv(p[:, 1]), conv(p[:, 2])
        s["pdx"], s["pdy"], s["pdz"] = s["px"], s["py"], s["pz"]
        rho = isa_density_kgpm3(p[:, 2])
        thrust = a0 - drag_force_n(params, v0, rho) / params.mass_kg
        for i, axis in enumerate("xyz"):  # a vehicle already moving: its last command was that velocity
            s[f"v{axis}"] = s[f"vd{axis}"] = s[f"c{axis}"] = conv(v0[:, i])
            s[f"a{axis}"] = s[f"ad{axis}"] = conv(a0[:, i])
            s[f"u{axis}"] = conv(thrust[:, i])
        s["jz"] = s["uz"]
        s["alt_est"] = s["pz"]
        s["rho"] = conv(rho)
        s["power"] = power_components_w(self._o, params, zero, zero, zero, zero, zero, zero, s["rho"])
        self._s = s
        self._conv = conv
        self._any_lim = False
        self._t = 0.0
        self._t_cmd = 0.0
        self._pending: list[tuple[float, Array]] = []
        self._tan_max = math.tan(math.radians(params.angle_max_deg))
        thr_per_accel = params.mot_thst_hover / GRAVITY_MPS2
        self._accz = (0.1 * params.psc_accz_p / thr_per_accel, 0.1 * params.psc_accz_i / thr_per_accel)
        self._hist: deque[tuple[float, Any]] = deque([(0.0, s["pz"])])
        self._noise: dict[str, _GaussMarkov] = {}
        self._alpha_cache: dict[float, tuple[float, float, float]] = {}

    # ------------------------------------------------------------------ commands and stepping
    def set_velocity_command(self, v_enu_mps: ArrayLike, latency_s: float | None = None) -> None:
        """Velocity-only target (N, 3) east/north/up m/s sent at ``time_s`` (not clamped).

        It takes effect ``latency_s`` later (default ``command_latency_s``): the age of the
        telemetry it was computed from plus the link and autopilot scheduling.
        """
        v = np.asarray(v_enu_mps, dtype=float)
        if v.shape != (self._n, 3):
            raise ConfigurationError(f"velocity command must have shape ({self._n}, 3), got {v.shape}")
        if not np.all(np.isfinite(v)):
            bad = int(np.argwhere(~np.isfinite(v))[0, 0])
            raise ConfigurationError(f"velocity command of vehicle {bad} is not finite: {v[bad]}")
        latency = self.params.command_latency_s if latency_s is None else float(latency_s)
        if not latency >= 0 or not math.isfinite(latency):
            raise ConfigurationError(f"command latency must be finite and >= 0 s, got {latency_s!r}")
        self._pending.append((self._t + latency, v.copy()))
        self._pending.sort(key=lambda item: item[0])

    def advance(self, duration_s: float) -> None:
        """Integrate ``duration_s`` seconds (>= 0) in physics steps; a last partial step if needed."""
        if not duration_s >= 0 or not math.isfinite(duration_s):
            raise ConfigurationError(f"advance duration must be finite and >= 0 s, got {duration_s!r}")
        dt = self.params.physics_dt_s
        s = self._s
        s["rho"] = self._conv(isa_density_kgpm3(np.atleast_1d(s["pz"])))
        t_end = self._t + duration_s
        while self._t < t_end - 1e-9:
            h = min(dt, t_end - self._t)
            if self._pending:  # end the step where the next command takes effect
                due = self._pending[0][0] - self._t
                if 1e-9 < due < h - 1e-9:
                    h = due
            self._step(h)
        # power once per advance (trapezoid over the interval): it varies slowly against 200 ms,
        # and it is a quarter of the cost of a physics step
        power = power_components_w(self._o, self.params, s["vx"], s["vy"], s["vz"], s["ax"], s["ay"], s["az"], s["rho"])
        s["energy"] = s["energy"] + 0.5 * (s["power"] + power) * duration_s
        s["power"] = power

    def _alphas(self, dt: float) -> tuple[float, float, float]:
        cached = self._alpha_cache.get(dt)
        if cached is not None:
            return cached
        prm = self.params

        def alpha(tc: float) -> float:
            return 1.0 - math.exp(-dt / tc) if tc > 0 else 1.0

        kacc = self._accz[0]
        decay_z = math.exp(-dt * (1.0 + kacc) / prm.thrust_time_constant_s) if prm.thrust_time_constant_s > 0 else 0.0
        out = (alpha(prm.atc_input_tc_s), decay_z, alpha(prm.sensing_lag_s))
        if len(self._alpha_cache) > 16:
            self._alpha_cache.clear()
        self._alpha_cache[dt] = out
        return out

    def _step(self, dt: float) -> None:
        prm, o, s = self.params, self._o, self._s
        while self._pending and self._pending[0][0] <= self._t + 1e-9:
            _, cmd = self._pending.pop(0)
            s["cx"], s["cy"], s["cz"] = self._conv(cmd[:, 0]), self._conv(cmd[:, 1]), self._conv(cmd[:, 2])
            self._t_cmd = self._t
        px, py, pz, vx, vy, vz = s["px"], s["py"], s["pz"], s["vx"], s["vy"], s["vz"]
        pdx, pdy, pdz, vdx, vdy, vdz = s["pdx"], s["pdy"], s["pdz"], s["vdx"], s["vdy"], s["vdz"]
        adx, ady, adz = s["adx"], s["ady"], s["adz"]
        if self._t - self._t_cmd <= prm.guid_timeout_s + 1e-9:
            cx, cy, cz = s["cx"], s["cy"], s["cz"]
        else:
            cx = cy = cz = 0.0
        kxy, kz = prm.psc_posxy_p, prm.psc_posz_p
        h = 0.5 * dt * dt

        # 2. desired kinematics move on, not along a saturated horizontal direction
        dpx, dpy, dpz = vdx * dt + h * adx, vdy * dt + h * ady, vdz * dt + h * adz
        dvx, dvy = adx * dt, ady * dt
        if self._any_lim:
            lx, ly = s["limx"], s["limy"]
            ex, ey = pdx - px, pdy - py
            wx, wy = vdx + kxy * ex - vx, vdy + kxy * ey - vy
            keep_p = o.where(((dpx * lx + dpy * ly) > 0) & ((ex * lx + ey * ly) > 0), 0.0, 1.0)
            keep_v = o.where(((dvx * lx + dvy * ly) > 0) & ((wx * lx + wy * ly) > 0) & ((vdx * lx + vdy * ly) >= 0),
                             0.0, 1.0)
            dpx, dpy, dvx, dvy = dpx * keep_p, dpy * keep_p, dvx * keep_v, dvy * keep_v
        pdx, pdy, pdz = pdx + dpx, pdy + dpy, pdz + dpz
        vdx, vdy, vdz = vdx + dvx, vdy + dvy, vdz + adz * dt

        # 3. shaping of the desired acceleration
        gain = overspeed_gain(o, vdz, prm.wpnav_speed_up_mps, prm.wpnav_speed_dn_mps)
        amax = prm.wpnav_accel_z_mps2 * gain
        adz = shape_vel_accel(o, cz, vdz, adz, -o.minimum(amax, MAX_DECEL_Z_MPS2), amax, prm.psc_jerk_z_mps3 * gain, dt)
        adx, ady = shape_vel_accel_xy(o, cx, cy, vdx, vdy, adx, ady, prm.wpnav_accel_mps2, prm.psc_jerk_xy_mps3, dt)

        # 4. tracking, drag compensation, lean limit, actuator lag
        rho = s["rho"]
        kd_h = -0.5 * prm.drag_area_m2 / prm.mass_kg * rho
        kd_z = -0.5 * prm.drag_area_up_m2 / prm.mass_kg * rho
        kd_h = kd_h * o.sqrt(vx * vx + vy * vy)
        gx, gy, gz = kd_h * vx, kd_h * vy, kd_z * vz * abs(vz)
        kvh, kvz = prm.psc_velxy_p, prm.psc_velz_p
        ucx = adx + kvh * (vdx + kxy * (pdx - px) - vx) - gx
        ucy = ady + kvh * (vdy + kxy * (pdy - py) - vy) - gy
        atz = adz + kvz * (vdz + kz * (pdz - pz) - vz)
        h_max = (GRAVITY_MPS2 + s["uz"]) * self._tan_max
        h_len = o.sqrt(ucx * ucx + ucy * ucy)
        sat = h_len > h_max
        self._any_lim = o.any_true(sat)
        if self._any_lim:
            s["limx"], s["limy"] = o.where(sat, ucx, 0.0), o.where(sat, ucy, 0.0)
            scale = o.where(sat, h_max / o.maximum(h_len, 1e-12), 1.0)
            ucx, ucy = ucx * scale, ucy * scale
        a_h, a_z, a_alt = self._alphas(dt)
        ux = s["ux"] + a_h * (ucx - s["ux"])
        uy = s["uy"] + a_h * (ucy - s["uy"])
        kacc, iacc = self._accz
        if kacc > 0:  # ArduCopter's acceleration PI around the hover throttle
            eq = (kacc * (atz - gz) + s["jz"]) / (1.0 + kacc)
            uz = eq + (s["uz"] - eq) * a_z
            s["jz"] = s["jz"] + iacc * (atz - uz - gz) * dt
        else:  # an ideal acceleration loop: thrust follows the target (drag compensated) after the motor lag
            uz = (atz - gz) + (s["uz"] - (atz - gz)) * a_z

        # 5. rigid body
        ax, ay, az = ux + gx, uy + gy, uz + gz
        px, py, pz = px + vx * dt + h * ax, py + vy * dt + h * ay, pz + vz * dt + h * az
        vx, vy, vz = vx + ax * dt, vy + ay * dt, vz + az * dt
        self._t += dt
        self._hist.append((self._t, pz))
        s.update(px=px, py=py, pz=pz, vx=vx, vy=vy, vz=vz, ax=ax, ay=ay, az=az, ux=ux, uy=uy, uz=uz,
                 pdx=pdx, pdy=pdy, pdz=pdz, vdx=vdx, vdy=vdy, vdz=vdz, adx=adx, ady=ady, adz=adz)
        s["alt_est"] = s["alt_est"] + a_alt * (self._delayed_alt() - s["alt_est"])

    def _vec(self, *names: str) -> Array:
        """State components as a new array: (N, len(names)), or (N,) for one name."""
        if self._n == 1:
            row = [self._s[k] for k in names]
            return np.array([row] if len(row) > 1 else row, dtype=float)
        cols = [self._s[k] for k in names]
        return np.column_stack(cols) if len(cols) > 1 else np.array(cols[0], dtype=float)

    # ------------------------------------------------------------------ state
    @property
    def n(self) -> int:
        """Number of vehicles N."""
        return self._n

    @property
    def time_s(self) -> float:
        """Simulated time since construction, s."""
        return self._t

    @property
    def position_m(self) -> Array:
        """True position (N, 3) east/north/up, m."""
        return self._vec("px", "py", "pz")

    @property
    def velocity_mps(self) -> Array:
        """True velocity (N, 3) east/north/up, m/s."""
        return self._vec("vx", "vy", "vz")

    @property
    def accel_mps2(self) -> Array:
        """True acceleration (N, 3) of the last physics step, m/s^2."""
        return self._vec("ax", "ay", "az")

    @property
    def desired_velocity_mps(self) -> Array:
        """The autopilot's shaped desired velocity (N, 3), m/s (AC_PosControl's vel_desired)."""
        return self._vec("vdx", "vdy", "vdz")

    @property
    def drag_n(self) -> Array:
        """Aerodynamic drag force (N, 3) in still air at the current velocity, N."""
        return drag_force_n(self.params, self.velocity_mps, self._vec("rho"))

    @property
    def power_w(self) -> Array:
        """Electrical power (N,) at the end of the last ``advance``, W."""
        return self._vec("power")

    @property
    def energy_j(self) -> Array:
        """Electrical energy used since construction (N,), J."""
        return self._vec("energy")

    def _delayed_alt(self) -> Any:
        """True altitude ``sensing_delay_s`` ago, interpolated in time-stamped history (any step sizes)."""
        hist = self._hist
        target = self._t - self.params.sensing_delay_s
        while len(hist) > 1 and hist[1][0] <= target:
            hist.popleft()
        t0, z0 = hist[0]
        if len(hist) == 1 or t0 >= target:
            return z0
        t1, z1 = hist[1]
        return z0 + (target - t0) / (t1 - t0) * (z1 - z0)

    def sense(self, rng: np.random.Generator | Sequence[np.random.Generator] | None = None) -> Sensed:
        """Sensed state now: GNSS position and the altitude estimate; noise only with ``rng``.

        One generator: one noise draw shared by every vehicle (common random numbers), so a
        vehicle's noise does not depend on which others share its batch. A sequence of N
        generators: each vehicle its own stream.
        """
        prm = self.params
        pos = self.position_m
        alt = self._vec("alt_est")
        if rng is not None:
            streams = (rng,) if isinstance(rng, np.random.Generator) else tuple(rng)
            if len(streams) not in (1, self._n):
                raise ConfigurationError(f"sense takes one generator or {self._n}, got {len(streams)}")
            for key, sigma, tc, target in (("east", prm.gnss_noise_m, prm.gnss_noise_tc_s, pos[:, 0]),
                                           ("north", prm.gnss_noise_m, prm.gnss_noise_tc_s, pos[:, 1]),
                                           ("alt", prm.baro_noise_m, prm.baro_noise_tc_s, alt)):
                if sigma > 0:
                    process = self._noise.setdefault(key, _GaussMarkov(sigma, tc))
                    target += process.sample(streams, self._t)
        return Sensed(time_s=self._t, position_m=pos, alt_m=alt)


class _GaussMarkov:
    """First-order Gauss-Markov error, std ``sigma`` and correlation time ``tc_s`` (0: white),
    advanced to each sample time; one value per random stream."""

    def __init__(self, sigma: float, tc_s: float) -> None:
        self.sigma, self.tc_s = sigma, tc_s
        self.value: Array | None = None
        self.t_s = 0.0

    def sample(self, streams: tuple[np.random.Generator, ...], t_s: float) -> Array:
        draw = np.array([g.standard_normal() for g in streams])
        if self.value is None or self.tc_s <= 0:
            self.value = self.sigma * draw
        elif t_s > self.t_s:
            decay = math.exp(-(t_s - self.t_s) / self.tc_s)
            self.value = decay * self.value + self.sigma * math.sqrt(1.0 - decay * decay) * draw
        self.t_s = t_s
        return self.value.copy()
