"""The paper's discrete PD law on vertical velocity (Wubben et al. 2022, eq. 4).

    v_ver[t] = Kp * e[t] + Kd * (e[t] - e[t-1]) / Ts,   clamped to +-max_v_ver

with Ts in seconds (0.2 s), not milliseconds: the authors' code divided by 200, which made
the derivative term 1000 times too weak. Everything is batched: gains and errors broadcast
over a leading vehicle axis of shape (N,), so one object runs a whole gain grid at once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.errors import ConfigurationError

PAPER_KP = 1.5
PAPER_KD = 1.9
PAPER_PERIOD_S = 0.2
PAPER_MAX_V_VER_MPS = 5.0


class VerticalPD:
    """Discrete PD on altitude error with output clamp; state is the previous error per vehicle.

    Parameters
    ----------
    kp : float or array (N,)
        Proportional gain, (m/s) per m of error.
    kd : float or array (N,)
        Derivative gain, (m/s) per (m/s) of error rate.
    period_s : float
        Sampling period Ts, seconds.
    max_v_ver_mps : float or array (N,)
        Output clamp, m/s (symmetric).
    """

    def __init__(self, kp: ArrayLike = PAPER_KP, kd: ArrayLike = PAPER_KD,
                 period_s: float = PAPER_PERIOD_S, max_v_ver_mps: ArrayLike = PAPER_MAX_V_VER_MPS) -> None:
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.max_v_ver_mps = np.asarray(max_v_ver_mps, dtype=float)
        self.period_s = float(period_s)
        if not self.period_s > 0:
            raise ConfigurationError(f"PD period must be > 0 s, got {period_s!r}")
        for name, value in (("kp", self.kp), ("kd", self.kd), ("max_v_ver_mps", self.max_v_ver_mps)):
            if not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ConfigurationError(f"PD {name} must be finite and >= 0, got {value!r}")
        self._prev_error_m: NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forget the previous error: the next step has no derivative term."""
        self._prev_error_m = None

    def step(self, error_m: ArrayLike, hold: ArrayLike | None = None) -> NDArray[np.float64]:
        """One control period: error (m, shape (N,)) -> clamped vertical velocity (m/s, up positive).

        On the first call after construction or ``reset`` the previous error is taken equal to
        the current one, so a controller switched on mid-air does not kick. Where ``hold``
        (bool, (N,)) is true the error is unknown: the output is 0 and the previous error is
        kept, so the derivative does not jump when the error comes back.
        """
        e = np.asarray(error_m, dtype=float)
        prev = e if self._prev_error_m is None else self._prev_error_m
        if hold is not None:
            hold = np.asarray(hold, dtype=bool)
            e = np.where(hold, prev, e)
        v = self.kp * e + self.kd * (e - prev) / self.period_s
        self._prev_error_m = e.copy()
        v = np.minimum(np.maximum(v, -self.max_v_ver_mps), self.max_v_ver_mps)
        return v if hold is None else np.where(hold, 0.0, v)
