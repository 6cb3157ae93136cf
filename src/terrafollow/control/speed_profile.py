"""The classic velocity planner: the fastest speeds along a route under speed caps and acceleration limits.

Shared by the preview controller (its speed profile every period and its whole-route plan), the optimal flight
(its initial guess) and the bound (the shortest flight the caps allow).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def accel_passes(cap2_mps2: NDArray[np.float64], distance_m: NDArray[np.float64], accel_mps2: float,
                 decel_mps2: float, v0_mps2: NDArray[np.float64] | float | None = None) -> NDArray[np.float64]:
    """Squared speeds (..., K) under the squared caps with bounded braking and acceleration along distance.

    Backward: ``v_k^2 <= cap_j^2 + 2 decel (s_j - s_k)`` for all j >= k; forward from ``v0^2`` at the
    first sample (None: no start condition): ``v_k^2 <= v_j^2 + 2 accel (s_k - s_j)`` for j <= k. Both
    are cumulative minima along the last axis.
    """
    q = cap2_mps2 + 2.0 * decel_mps2 * distance_m
    back = np.flip(np.minimum.accumulate(np.flip(q, -1), axis=-1), -1) - 2.0 * decel_mps2 * distance_m
    fwd = np.minimum.accumulate(back - 2.0 * accel_mps2 * distance_m, axis=-1) + 2.0 * accel_mps2 * distance_m
    if v0_mps2 is not None:
        start = np.asarray(v0_mps2, float)[..., None] + 2.0 * accel_mps2 * np.maximum(
            distance_m - distance_m[..., :1], 0.0)
        fwd = np.minimum(fwd, start)
    return np.maximum(fwd, 0.0)
