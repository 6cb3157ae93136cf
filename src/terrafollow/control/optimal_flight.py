"""The least-error flight along a route within the vehicle's limits: height and speed optimised together.

Direct transcription over distance (the route is fixed, so distance is the natural independent variable
and time is the integral of ds / v), solved by IPOPT through CasADi. Two users:

- the optimal-control bound (:mod:`terrafollow.analysis.bound`): the vehicle's limits, no floor, the
  lean limit as its tangent in the climb rate (never less than the vehicle has), so no controller can
  beat it;
- the preview controller's plan (:mod:`terrafollow.control.preview`): the speed caps the vehicle can fly,
  a share of the climb limit (the rest is feedback margin) and a floor the plan never goes below.

On samples ``s_k``:

- states: altitude ``h_k`` (as its deviation ``e_k`` from the wanted ``ground + AGL``), climb rate ``w_k``,
  vertical acceleration ``a_k``, horizontal speed ``v_k``;
- time: ``dt_k = 2 ds / (v_k + v_k+1)``, ``T = sum dt_k``;
- dynamics (trapezoidal): ``h_k+1 = h_k + dt_k (w_k + w_k+1) / 2``, ``w_k+1 = w_k + dt_k (a_k + a_k+1) / 2``;
- limits: ``-v_down <= w <= v_up``; ``|a| <= WPNAV_ACCEL_Z`` and ``|a_k+1 - a_k| <= PSC_JERK_Z dt_k``, both
  scaled by ArduCopter's overspeed gain (``2 |w| / WPNAV_SPEED_UP`` or ``_DN`` above those rates; downward
  acceleration at most 7.5 m/s^2) at its least value over each interval (the climb rate nearest the hover), so
  the limits hold along the interval; ``|v_k+1^2 - v_k^2| <= 2 WPNAV_ACCEL ds``; ``0 <= v_k <= cap_k``; with
  a lean limit ``v_k <= lean_k + k_k w_k``; with a floor ``h_k >= floor_k``; from a hover at the wanted height
  (``v_0 = w_0 = a_0 = 0``);
- objective: the time-weighted mean square of ``e`` by Simpson's rule over each interval (its middle the
  cubic through the ends' heights and climb rates, against the ground there), subject to ``T <= budget``;
  or, given a maximum error instead, the shortest flight within it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from terrafollow.control.speed_profile import accel_passes
from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.vehicle.shaping import MAX_DECEL_Z_MPS2, OVERSPEED_GAIN_Z

SMOOTH_CLIMB_MPS = 0.02
"""Smoothing of the least and greatest climb rate over an interval (the overspeed gain's argument), m/s."""


class OptimalFlightError(TerrafollowError):
    """IPOPT found no flight within the limits (infeasible limits, or the solver failed)."""


@dataclass(frozen=True)
class FlightLimits:
    """The vehicle's limits an optimal flight respects (SI units).

    ``v_up_mps``/``v_down_mps``: climb and descent clamp; ``accel_z_mps2`` (WPNAV_ACCEL_Z) raised by the
    overspeed gain above ``speed_up_mps``/``speed_dn_mps`` (WPNAV_SPEED_UP/DN); ``jerk_z_mps3`` (PSC_JERK_Z);
    ``accel_hor_mps2`` (WPNAV_ACCEL); ``max_v_hor_mps`` the commanded speed limit (the lean-limited speed also
    caps it along the route).
    """

    v_up_mps: float = 5.0
    v_down_mps: float = 5.0
    accel_z_mps2: float = 1.0
    speed_up_mps: float = 2.5
    speed_dn_mps: float = 1.5
    jerk_z_mps3: float = 5.0
    accel_hor_mps2: float = 2.5
    max_v_hor_mps: float = 15.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigurationError(f"flight limit {name} must be > 0, got {value!r}")

    @classmethod
    def from_vehicle(cls, vehicle, max_v_ver_mps: float = 5.0, max_v_hor_mps: float = 15.0) -> FlightLimits:
        """The limits of a :class:`~terrafollow.vehicle.VehicleParams` and a controller's clamps."""
        return cls(v_up_mps=max_v_ver_mps, v_down_mps=max_v_ver_mps, accel_z_mps2=vehicle.wpnav_accel_z_mps2,
                   speed_up_mps=vehicle.wpnav_speed_up_mps, speed_dn_mps=vehicle.wpnav_speed_dn_mps,
                   jerk_z_mps3=vehicle.psc_jerk_z_mps3, accel_hor_mps2=vehicle.wpnav_accel_mps2,
                   max_v_hor_mps=max_v_hor_mps)


@dataclass(frozen=True)
class OptimalFlight:
    """A flight along the route: arrays (K,) over its distance samples (m, s, m/s, m/s^2); ``converged`` False
    where IPOPT stopped at its iteration limit (the last iterate, which may break a limit slightly)."""

    distance_m: NDArray[np.float64]
    time_s: NDArray[np.float64]
    height_m: NDArray[np.float64]
    climb_mps: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    accel_up_mps2: NDArray[np.float64]
    converged: bool

    def time_at_distance_s(self, distance_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """When the flight passes ``distance_m`` (s): constant horizontal acceleration within each interval, so
        ``v^2`` is linear in distance and ``dt = 2 (x - s_k) / (v_k + v(x))``, the transcription's ``dt_k`` at its end."""
        s, t, v = self.distance_m, self.time_s, self.speed_mps
        x = np.clip(np.asarray(distance_m, float), s[0], s[-1])
        k = np.clip(np.searchsorted(s, x, side="right") - 1, 0, s.size - 2)
        frac = (x - s[k]) / np.maximum(s[k + 1] - s[k], 1e-12)
        vx = np.sqrt(np.maximum(v[k] ** 2 + (v[k + 1] ** 2 - v[k] ** 2) * frac, 0.0))
        return t[k] + 2.0 * (x - s[k]) / np.maximum(v[k] + vx, 1e-9)

    def height_at_time_m(self, time_s: NDArray[np.float64], derivative: int = 0) -> NDArray[np.float64]:
        """The altitude (m) at ``time_s`` or its ``derivative``-th time derivative: the cubic through each
        interval's heights and climb rates, the trajectory the trapezoidal dynamics describe."""
        from scipy.interpolate import CubicHermiteSpline

        t = np.clip(np.asarray(time_s, float), self.time_s[0], self.time_s[-1])
        keep = np.concatenate(([True], np.diff(self.time_s) > 0))
        return CubicHermiteSpline(self.time_s[keep], self.height_m[keep], self.climb_mps[keep])(t, derivative)


def optimal_flight(distance_m: NDArray[np.float64], ground_m: NDArray[np.float64],
                   mid_ground_m: NDArray[np.float64], target_agl_m: float, limits: FlightLimits,
                   speed_cap_mps: NDArray[np.float64], *, lean_mps: NDArray[np.float64] | None = None,
                   lean_per_climb: NDArray[np.float64] | None = None, floor_m: NDArray[np.float64] | None = None,
                   time_budget_s: float | None = None, max_error_m: float | None = None,
                   warm: OptimalFlight | None = None, guess_cap_mps: NDArray[np.float64] | None = None,
                   max_iter: int = 3000) -> OptimalFlight:
    """Least mean-square AGL error with flight time <= ``time_budget_s``; with ``max_error_m`` instead (and no
    budget), the shortest flight whose |AGL error| stays within it at the samples.

    Arrays (K,) over ``distance_m`` (increasing, m): ``ground_m`` the ground, ``speed_cap_mps`` the speed cap
    (> 0 after the first sample), ``lean_mps``/``lean_per_climb`` a lean limit ``v <= lean + k w`` (both or none),
    ``floor_m`` a floor for the altitude; ``mid_ground_m`` (K-1,) the ground half-way along each interval.
    ``warm`` starts IPOPT from an earlier flight on the same samples; otherwise from the wanted height at the
    speed of ``guess_cap_mps`` (default: the caps). Raises :class:`OptimalFlightError` when IPOPT finds none.
    """
    import casadi as ca

    if (time_budget_s is None) == (max_error_m is None):
        raise ConfigurationError("give either a time budget or a maximum error")
    if (lean_mps is None) != (lean_per_climb is None):
        raise ConfigurationError("give a lean limit with its gain per m/s of climb, or neither")
    s = np.asarray(distance_m, float)
    ds = np.diff(s)
    k = s.size
    lim = limits
    wanted = np.asarray(ground_m, float) + target_agl_m
    opti = ca.Opti()
    # the height as its deviation from the wanted one keeps the problem well scaled at any altitude
    e, w, a, v = opti.variable(k), opti.variable(k), opti.variable(k), opti.variable(k)
    h = wanted + e
    dt = 2.0 * ds / (v[1:] + v[:-1])
    total = opti.variable()  # the flight time as its own variable keeps the Hessian sparse
    opti.subject_to(total == ca.sum1(dt))
    opti.subject_to(h[1:] == h[:-1] + dt * (w[1:] + w[:-1]) / 2)
    opti.subject_to(w[1:] == w[:-1] + dt * (a[1:] + a[:-1]) / 2)
    # the overspeed gain is convex in w: over an interval its least value is at the climb rate nearest the hover
    # (1 where w changes sign), so the limits hold all along the interval, not only at the samples. The interval's
    # least and greatest climb rates are smoothed over SMOOTH_CLIMB_MPS (min/max with a kink at w_k = w_k+1 stall
    # IPOPT: 3000 iterations, 0.6 m RMS on Calicanto against 0.035 m in 60); that lowers the gain by at most
    # OVERSPEED_GAIN_Z * SMOOTH_CLIMB_MPS / (2 WPNAV_SPEED_DN), 0.013
    mean_w = (w[1:] + w[:-1]) / 2
    half_gap = ca.sqrt((w[1:] - w[:-1]) ** 2 + SMOOTH_CLIMB_MPS ** 2) / 2
    w_lo, w_hi = mean_w - half_gap, mean_w + half_gap
    gain = ca.fmax(1.0, ca.fmax(OVERSPEED_GAIN_Z * w_lo / lim.speed_up_mps,
                                -OVERSPEED_GAIN_Z * w_hi / lim.speed_dn_mps))   # (K-1,)
    jerk = lim.jerk_z_mps3 * gain * dt
    opti.subject_to(opti.bounded(-jerk, a[1:] - a[:-1], jerk))
    opti.subject_to(opti.bounded(-lim.v_down_mps, w, lim.v_up_mps))
    for ends in (a[:-1], a[1:]):
        opti.subject_to(ends <= lim.accel_z_mps2 * gain)
        opti.subject_to(ends >= -ca.fmin(lim.accel_z_mps2 * gain, MAX_DECEL_Z_MPS2))
    dv2 = v[1:] ** 2 - v[:-1] ** 2
    opti.subject_to(opti.bounded(-2.0 * lim.accel_hor_mps2 * ds, dv2, 2.0 * lim.accel_hor_mps2 * ds))
    opti.subject_to(opti.bounded(0.0, v, np.asarray(speed_cap_mps, float)))
    if lean_mps is not None:  # the lean limit as the climb rate raises or lowers it
        opti.subject_to(v - np.asarray(lean_per_climb, float) * w <= np.asarray(lean_mps, float))
    opti.subject_to(v[1:] >= 0.05)
    opti.subject_to(v[0] == 0.0)
    opti.subject_to(w[0] == 0.0)
    opti.subject_to(a[0] == 0.0)
    start = 0.0
    if floor_m is not None:
        lift = np.asarray(floor_m, float) - wanted
        opti.subject_to(e >= lift)
        start = max(float(lift[0]), 0.0)
    opti.subject_to(e[0] == start)   # the hover is at the wanted height (or the floor)
    # Simpson over each interval, its middle the cubic through (h, w) at both ends at half the interval's time
    mid = (h[1:] + h[:-1]) / 2 + dt * (w[:-1] - w[1:]) / 8 - (np.asarray(mid_ground_m, float) + target_agl_m)
    mean_sq = ca.sum1(dt * (e[1:] ** 2 + 4 * mid ** 2 + e[:-1] ** 2) / 6) / total
    if time_budget_s is not None:
        opti.subject_to(total <= time_budget_s)
        opti.minimize(mean_sq)
    else:
        opti.subject_to(opti.bounded(-max_error_m, e, max_error_m))
        opti.minimize(total)
    guess = np.asarray(speed_cap_mps if guess_cap_mps is None else guess_cap_mps, float)
    _initial_guess(opti, s, wanted, guess, lim, warm, e, w, a, v, total)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "max_iter": max_iter, "tol": 1e-7,
                                                 "acceptable_tol": 1e-4, "sb": "yes"})
    converged = True
    try:
        sol = opti.solve()
        get = sol.value
    except RuntimeError as exc:
        status = opti.stats().get("return_status")
        if status not in ("Maximum_Iterations_Exceeded", "Solved_To_Acceptable_Level"):
            raise OptimalFlightError(f"IPOPT found no optimal flight ({status or exc})") from None
        get, converged = opti.debug.value, status == "Solved_To_Acceptable_Level"
    ev, wv, av, vv = (np.asarray(get(x), float).reshape(-1) for x in (e, w, a, v))
    dtv = 2.0 * ds / np.maximum(vv[1:] + vv[:-1], 1e-9)
    t = np.concatenate(([0.0], np.cumsum(dtv)))
    return OptimalFlight(distance_m=s, time_s=t, height_m=wanted + ev, climb_mps=wv, speed_mps=vv, accel_up_mps2=av,
                         converged=converged)


def _initial_guess(opti, s, wanted, cap, lim: FlightLimits, warm: OptimalFlight | None, e, w, a, v, total) -> None:
    if warm is not None:
        for var, val in ((e, warm.height_m - wanted), (w, warm.climb_mps), (a, warm.accel_up_mps2),
                         (v, warm.speed_mps)):
            opti.set_initial(var, val)
        opti.set_initial(total, float(warm.time_s[-1]))
        return
    fastest = np.sqrt(accel_passes(cap ** 2, s, lim.accel_hor_mps2, lim.accel_hor_mps2, 0.0))
    speed = np.concatenate((fastest[:1], np.maximum(fastest[1:], 0.5)))
    opti.set_initial(e, np.zeros_like(wanted))
    opti.set_initial(w, np.clip(np.gradient(wanted, s) * speed, -lim.v_down_mps, lim.v_up_mps))
    opti.set_initial(a, np.zeros_like(wanted))
    opti.set_initial(v, speed)
    opti.set_initial(total, float(np.sum(2.0 * np.diff(s) / np.maximum(fastest[1:] + fastest[:-1], 1e-9))))
