"""Wind: a steady wind with a direction, and turbulence about it, as ArduPilot's SITL applies them.

SITL (``Aircraft::update_wind``) takes SIM_WIND_SPD along SIM_WIND_DIR, the direction the wind blows
FROM (meteorological: 0 a north wind, blowing south), and the frame model's drag acts on the airspeed,
ground velocity minus wind. SIM_WIND_TURB adds turbulence: a first-order low-pass (coefficient 0.98 per
physics step, 1200 Hz) of normal noise scaled so that its standard deviation is SIM_WIND_TURB, i.e. a
Gauss-Markov process with a correlation time of 1/1200 s / -ln 0.98 = 41 ms, once for the horizontal
gust's magnitude (along a fresh random azimuth every step: white at 1200 Hz, SIM_WIND_TURB^2 / 2 of
variance per horizontal axis) and once vertically. Here each axis (east, north, up) is one such
process with SITL's variance (SIM_WIND_TURB / sqrt 2 horizontally, SIM_WIND_TURB up), sampled at the
physics step and held over it: the mean drag a gust adds (the drag is quadratic) is SITL's. SITL also thins the wind near home (SIM_WIND_T 0: sqrt(h / SIM_WIND_T_ALT)
below SIM_WIND_T_ALT, 60 m, of barometric height): not modelled, the wind is the same at every height
(SIM_WIND_T 1).

A gust front (:class:`GustFront`) changes the steady wind at a time, as SIM_WIND_SPD/SIM_WIND_DIR set in
flight do on SITL: ``SITL_State::_simulator_servos`` moves the wind in force toward the new values by 5 % each
physics step (``0.95 * active + 0.05 * SIM_WIND_SPD``, the same for the direction in degrees), a 16 ms time
constant at 1200 Hz, shorter than the model's 10 ms step holds: here the steady wind steps at ``at_s``.
The turbulence goes on through it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.errors import ConfigurationError

_EPS_T_S = 1e-9
"""Times this close count as equal (``WindSeries.index``'s rounding)."""
SITL_TURBULENCE_TC_S = (1.0 / 1200.0) / -math.log(0.98)
"""SITL's turbulence correlation time, s: its 0.98 low-pass per 1/1200 s physics step."""


@dataclass(frozen=True)
class GustFront:
    """From ``at_s`` (s of the vehicle's clock: a simulation's from the mission's start) the steady wind is
    ``speed_mps`` from ``from_deg``: a gust front passing, or a wind forecast too light."""

    at_s: float
    speed_mps: float
    from_deg: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ConfigurationError(f"GustFront.at_s must be finite and >= 0 s, got {self.at_s!r}")
        if not (math.isfinite(self.speed_mps) and self.speed_mps >= 0):
            raise ConfigurationError(f"GustFront.speed_mps must be finite and >= 0 m/s, got {self.speed_mps!r}")
        if not (math.isfinite(self.from_deg) and 0 <= self.from_deg < 360):
            raise ConfigurationError(f"GustFront.from_deg must lie in [0, 360) degrees, got {self.from_deg!r}")


def _enu_mps(speed_mps: float, from_deg: float) -> tuple[float, float, float]:
    """A horizontal wind's velocity (east, north, up), m/s: where the air goes, opposite ``from_deg``."""
    a = math.radians(from_deg)
    return -speed_mps * math.sin(a), -speed_mps * math.cos(a), 0.0


@dataclass(frozen=True)
class Wind:
    """A steady wind of ``speed_mps`` from ``from_deg`` (degrees from north, clockwise, in [0, 360)),
    plus turbulence of ``turbulence_mps`` 1-sigma (SIM_WIND_TURB: vertically and of the horizontal gust's
    magnitude, so 1/sqrt(2) of it per horizontal axis) with correlation time ``turbulence_tc_s``;
    ``seed`` the turbulence's random stream (one stream shared by every vehicle of a batch); ``front``: the
    steady wind changing in flight (the controllers plan for the wind before it: a front is not forecast)."""

    speed_mps: float
    from_deg: float
    turbulence_mps: float = 0.0
    turbulence_tc_s: float = SITL_TURBULENCE_TC_S
    seed: int = 0
    front: GustFront | None = None

    def __post_init__(self) -> None:
        for name in ("speed_mps", "turbulence_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"Wind.{name} must be finite and >= 0 m/s, got {value!r}")
        if not (math.isfinite(self.from_deg) and 0 <= self.from_deg < 360):
            raise ConfigurationError(f"Wind.from_deg must lie in [0, 360) degrees, got {self.from_deg!r}")
        if not (math.isfinite(self.turbulence_tc_s) and self.turbulence_tc_s > 0):
            raise ConfigurationError(f"Wind.turbulence_tc_s must be finite and > 0 s, got {self.turbulence_tc_s!r}")

    @classmethod
    def from_dict(cls, values: dict) -> Wind:
        """The wind from its ``asdict`` form (a flight's settings file), its front included."""
        front = values.get("front")
        return cls(**{**values, **({"front": GustFront(**front)} if isinstance(front, dict) else {})})

    @property
    def calm(self) -> bool:
        """No steady wind and no turbulence (before any front): still air to plan for."""
        return self.speed_mps == 0 and self.turbulence_mps == 0

    @property
    def gust_sigma_mps(self) -> tuple[float, float, float]:
        """1-sigma of the turbulence per axis (east, north, up), m/s: SITL's horizontal gust magnitude along a
        random azimuth is 1/sqrt 2 of SIM_WIND_TURB per horizontal axis, its vertical gust all of it."""
        t = self.turbulence_mps
        return t / math.sqrt(2.0), t / math.sqrt(2.0), t

    @property
    def velocity_enu_mps(self) -> tuple[float, float, float]:
        """The steady wind's velocity (east, north, up), m/s, before any front: where the air goes."""
        return _enu_mps(self.speed_mps, self.from_deg)

    def steady_at(self, t_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The steady wind in force at times ``t_s`` (s): its speed (m/s) and the direction it blows from (deg)."""
        t = np.asarray(t_s, float)
        after = np.zeros(t.shape, bool) if self.front is None else t >= self.front.at_s - _EPS_T_S
        f = self.front or self
        return (np.where(after, float(f.speed_mps), float(self.speed_mps)),
                np.where(after, float(f.from_deg), float(self.from_deg)))

    def steady_enu_mps(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """The steady wind's velocity (..., 3) east/north/up at times ``t_s`` (s), m/s."""
        t = np.asarray(t_s, float)
        before = np.array(self.velocity_enu_mps)
        if self.front is None:
            return np.broadcast_to(before, (*t.shape, 3)).copy()
        after = np.array(_enu_mps(self.front.speed_mps, self.front.from_deg))
        return np.where((t >= self.front.at_s - _EPS_T_S)[..., None], after, before)


def _from_text(cls, text: str, option: str, counts: tuple[int, ...], form: str):
    """``text``, comma-separated numbers (as many as one of ``counts``), as ``cls(*numbers)``; bad input names
    ``option`` and the ``form`` it takes."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in counts or len(values) != len(parts):
        raise ConfigurationError(f"{option} must be {form}, got {text!r}")
    try:
        return cls(*values)
    except ConfigurationError as exc:
        raise ConfigurationError(f"{option} {text!r}: {exc}") from None


def wind_from_text(text: str, option: str = "--wind") -> Wind:
    """``SPEED,FROM_DEG[,TURBULENCE]`` (m/s, degrees, m/s 1-sigma) as a :class:`Wind`; bad input names ``option``."""
    return _from_text(Wind, text, option, (2, 3), "SPEED,FROM_DEG[,TURBULENCE] (m/s, degrees, m/s)")


def front_from_text(text: str, option: str = "--gust-front") -> GustFront:
    """``AT_S,SPEED,FROM_DEG`` (s, m/s, degrees) as a :class:`GustFront`; bad input names ``option``."""
    return _from_text(GustFront, text, option, (3,), "AT_S,SPEED,FROM_DEG (s, m/s, degrees)")


class WindSeries:
    """The wind a vehicle meets, (east, north, up) m/s, sampled every ``step_s`` from time 0 and held over
    each sample: the steady wind in force at the sample's start (a front steps it) plus one Gauss-Markov
    process per axis, drawn ahead as time needs it. The compiled and the NumPy vehicle read the same
    samples (:meth:`index` of the time)."""

    def __init__(self, wind: Wind | None, step_s: float) -> None:
        self.step_s = step_s if wind is not None else math.inf
        self._wind = wind
        self._rng = np.random.default_rng(wind.seed) if wind is not None else None
        mean = np.zeros(3) if wind is None else wind.steady_enu_mps(0.0)
        self._gust = np.zeros(3) if wind is None else self._sigma_mps() * self._rng.standard_normal(3)
        self.samples: NDArray[np.float64] = (mean + self._gust).reshape(1, 3)

    def _sigma_mps(self) -> NDArray[np.float64]:
        """1-sigma of the gust per axis (east, north, up), m/s."""
        return np.array(self._wind.gust_sigma_mps)

    def index(self, t_s: float) -> int:
        """The sample in force at time ``t_s`` (s)."""
        return int((t_s + 1e-9) / self.step_s)

    def cover(self, t_s: float) -> NDArray[np.float64]:
        """The samples (K, 3), drawn on until time ``t_s`` is covered."""
        w = self._wind
        need = self.index(t_s) + 2
        have = self.samples.shape[0]
        if w is None or need <= have:
            return self.samples
        count = max(need - have, have)  # grow geometrically
        mean = w.steady_enu_mps((have + np.arange(count)) * self.step_s)
        if w.turbulence_mps == 0:
            more = mean
        else:
            from scipy.signal import lfilter

            decay = math.exp(-self.step_s / w.turbulence_tc_s)
            shock = self._sigma_mps() * math.sqrt(1.0 - decay * decay) * self._rng.standard_normal((count, 3))
            gust = lfilter([1.0], [1.0, -decay], shock, axis=0, zi=decay * self._gust[None, :])[0]
            self._gust = gust[-1]
            more = gust + mean
        self.samples = np.concatenate([self.samples, more])
        return self.samples
