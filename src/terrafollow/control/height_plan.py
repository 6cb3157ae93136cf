"""The preview controller's height plan: the height closest to the wanted one that the vehicle can fly.

At a fixed speed profile ``v(s)`` along the route (the plan's own, from its speed caps) the altitude
``h(s)`` is the only unknown, and every vertical limit is linear in it:

- climb rate ``w = h' v`` within ``+-v_climb``;
- vertical acceleration ``a = h'' v^2 + h' v v'`` (``v v' = d(v^2/2)/ds`` the horizontal acceleration)
  within ``+-a_z``;
- vertical jerk ``(a_k+1 - a_k) / dt_k`` within ``+-j_z``, ``dt_k = 2 ds / (v_k + v_k+1)``;
- the floor: ``h >= floor`` (DEM ground plus a share of the AGL, the clearance envelope).

Minimising the time-weighted squared deviation from the wanted height ``ground + AGL`` under them is
a sparse convex QP, solved by Clarabel (finite differences on the route's samples: a few thousand
variables for a 6 km route, tens of milliseconds). Where the terrain allows, the plan is the wanted
height itself; where it does not, the least-squares compromise the limits leave, never below the floor.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from terrafollow.errors import TerrafollowError

if TYPE_CHECKING:  # SciPy is loaded when a plan is built, not when the CLI starts (`--help`)
    import scipy.sparse as sp

_MIN_SPEED_MPS = 0.5
"""Below this planned speed a sample's time weight is capped (a stop would weigh it infinitely)."""


class HeightPlanError(TerrafollowError):
    """The height plan's QP has no solution (the solver's status names why)."""


def _differences(n: int, dt_s: float) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
    """Sparse operators on n samples ``dt_s`` apart: climb (n-1, n), acceleration (n-2, n), jerk (n-3, n)."""
    import scipy.sparse as sp

    def band(coeffs: tuple[float, ...]) -> sp.csr_matrix:
        m = n - len(coeffs) + 1
        return sp.diags([np.full(m, c) for c in coeffs], list(range(len(coeffs))), shape=(m, n), format="csr")

    return band((-1.0 / dt_s, 1.0 / dt_s)), band((1.0 / dt_s ** 2, -2.0 / dt_s ** 2, 1.0 / dt_s ** 2)), \
        band((-1.0 / dt_s ** 3, 3.0 / dt_s ** 3, -3.0 / dt_s ** 3, 1.0 / dt_s ** 3))


def optimal_height_m(distance_m: NDArray[np.float64], wanted_m: NDArray[np.float64], floor_m: NDArray[np.float64],
                     time_s: NDArray[np.float64], climb_mps: float, accel_mps2: float, jerk_mps3: float, *,
                     speed_up_mps: float | None = None, speed_dn_mps: float | None = None, step_s: float = 0.2,
                     passes: int = 3) -> NDArray[np.float64]:
    """The height (K,) nearest ``wanted_m`` over the time of the flight ``time_s`` (time-weighted least squares)
    within the vertical limits and never below ``floor_m``; arrays (K,) over ``distance_m`` (increasing), m and s.

    The flight (when each sample is passed, ``time_s``, inf where it is never reached) is fixed, so the altitude
    on a grid ``step_s`` apart in time is the only unknown, and climb, acceleration and jerk are its finite
    differences; the flight starts in a hover (no climb, no acceleration). With ``speed_up_mps``/``speed_dn_mps``
    (WPNAV_SPEED_UP/DN) the acceleration and jerk limits are raised by ArduCopter's overspeed gain
    ``max(1, 2 w / speed_up, -2 w / speed_dn)`` at the climb rate ``w`` the plan flies, taken at the climb nearest
    the hover over each sample's two intervals (1 where the climb changes sign). The gain is not convex in the
    height, so it is iterated: each of ``passes`` solves takes the previous plan's gain (the first, none), never
    more than an earlier pass found. Samples never reached keep ``wanted_m``
    (at least ``floor_m``).

    Raises :class:`HeightPlanError` if Clarabel finds no solution (e.g. a floor no flyable profile clears).
    """
    import scipy.sparse as sp
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    from terrafollow.vehicle.shaping import MAX_DECEL_Z_MPS2, NUMPY_OPS, overspeed_gain

    s = np.asarray(distance_m, float)
    floor = np.asarray(floor_m, float)
    fallback = np.maximum(np.asarray(wanted_m, float), floor)
    reached = np.isfinite(time_s)
    end_s = float(np.max(time_s[reached])) if reached.any() else 0.0
    n = int(math.ceil(end_s / step_s)) + 1
    if n < 4:
        return fallback
    t = np.linspace(0.0, end_s, n)
    dt = end_s / (n - 1)
    along = np.interp(t, time_s[reached], s[reached])
    r = np.interp(along, s, wanted_m)
    lo = np.interp(along, s, floor)
    climb, accel, jerk = _differences(n, dt)
    rows = sp.vstack([sp.identity(n, format="csr"), climb, accel, jerk], format="csc")
    base = rows @ r
    cut = np.cumsum([n, n - 1, n - 2])

    def bounds(gain: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        up = accel_mps2 * gain
        down = np.minimum(up, max(MAX_DECEL_Z_MPS2, accel_mps2))
        j = jerk_mps3 * np.minimum(gain[1:], gain[:-1])
        w_lo, w_hi = np.full(n - 1, -climb_mps), np.full(n - 1, climb_mps)
        w_lo[0] = w_hi[0] = 0.0                       # from a hover: no climb, no acceleration
        a_lo, a_hi = -down, up.copy()
        a_lo[0] = a_hi[0] = 0.0
        lower = np.concatenate([lo, w_lo, a_lo, -j]) - base
        upper = np.concatenate([np.full(n, np.inf), w_hi, a_hi, j]) - base
        lower[:n] = lo - r
        lower[0] = upper[0] = max(lo[0] - r[0], 0.0)  # the hover is at the wanted height (or the floor)
        return lower, upper

    overspeed = speed_up_mps is not None and speed_dn_mps is not None
    gain = np.ones(n - 2)
    x = np.zeros(n)
    for k in range(passes if overspeed else 1):
        if k:
            w = np.gradient(r + x, dt)
            nearest = np.clip(0.0, minimum_filter1d(w, size=3, mode="nearest"), maximum_filter1d(w, size=3, mode="nearest"))
            found = overspeed_gain(NUMPY_OPS, nearest, speed_up_mps, speed_dn_mps)[1:-1]
            gain = found if k == 1 else np.minimum(gain, found)
        x = _solve_box_qp(rows, *bounds(gain))
    height = np.interp(np.where(reached, time_s, 0.0), t, r + x)
    return np.where(reached, np.maximum(height, floor), fallback)


def _solve_box_qp(rows: sp.csc_matrix, lower: NDArray[np.float64], upper: NDArray[np.float64]) -> NDArray[np.float64]:
    """argmin |x|^2 subject to lower <= rows x <= upper (infinite bounds dropped, equal ones kept as equalities),
    by Clarabel's interior-point method (robust on these banded, badly scaled difference operators)."""
    import clarabel
    import scipy.sparse as sp

    n = rows.shape[1]
    rows = sp.csr_matrix(rows)
    equal = lower == upper
    le = ~equal & np.isfinite(upper)
    ge = ~equal & np.isfinite(lower)
    a = sp.vstack([rows[equal], rows[le], -rows[ge]], format="csc")
    b = np.concatenate([upper[equal], upper[le], -lower[ge]])
    cones = [clarabel.ZeroConeT(int(equal.sum())), clarabel.NonnegativeConeT(int(le.sum() + ge.sum()))]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(sp.identity(n, format="csc") * 2.0, np.zeros(n), a, b, cones, settings)
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        raise HeightPlanError(f"height plan: Clarabel {sol.status}")
    return np.asarray(sol.x, float)
