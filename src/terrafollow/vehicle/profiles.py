"""Named vehicle profiles.

``arducopter-sitl`` reproduces the shared recordings of ``terrafollow fly`` against ArduCopter 4.7
SITL (``terrafollow replay``, docs/vehicle-model.md): ArduCopter's vertical acceleration PI
(PSC_ACCZ_P/I around MOT_THST_HOVER), a 10 ms physics step (AC_PosControl's jerk-limited shaping is
not step-size invariant), the measured 53 ms mean command latency, and SITL's ideal sensors (its
barometer is noise-free and the altitude the autopilot reports is its simulator's true state).
``arducopter`` (still the default) is the model the step-response table was calibrated on: an
ideal vertical acceleration loop, a 50 ms step, and typical real-vehicle sensors (altitude 0.1 s
old and smoothed over 0.3 s with 0.1 m of wandering error, 0.3 m of GNSS noise). The SITL
recordings show its altitude lag is not what ArduCopter's EKF does; making the SITL dynamics the
default waits on re-baselining the figures that rest on it (see docs/vehicle-model.md).
"""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path

from terrafollow.errors import ConfigurationError
from terrafollow.vehicle.params import VehicleParams

DEFAULT_PROFILE = "arducopter"

PROFILES: dict[str, VehicleParams] = {
    "arducopter": VehicleParams(),
    "arducopter-sitl": replace(VehicleParams(), psc_accz_p=0.5, psc_accz_i=1.0, physics_dt_s=0.01,
                               command_latency_s=0.053, gnss_noise_m=0.0, baro_noise_m=0.0, sensing_delay_s=0.0,
                               sensing_lag_s=0.0),
}


def vehicle_profile(name_or_path: str | Path | None) -> VehicleParams:
    """A profile by name (``PROFILES``), or a JSON object of ``VehicleParams`` fields (as ``tune identify``
    writes; fields it does not name keep the default profile's values); None: the default profile."""
    if name_or_path is None:
        return PROFILES[DEFAULT_PROFILE]
    key = str(name_or_path)
    if key in PROFILES:
        return PROFILES[key]
    path = Path(key)
    if path.suffix.lower() != ".json" and not path.exists():
        raise ConfigurationError(f"unknown vehicle {key!r}: give one of {', '.join(sorted(PROFILES))} or a .json file")
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigurationError(f"{path}: cannot read vehicle model: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigurationError(f"{path}: line {exc.lineno}: not JSON: {exc.msg}") from None
    known = {f.name for f in fields(VehicleParams)}
    if not isinstance(data, dict) or set(data) - known:
        unknown = sorted(set(data) - known) if isinstance(data, dict) else data
        raise ConfigurationError(f"{path}: unknown vehicle parameters {unknown!r}")
    try:
        return replace(PROFILES[DEFAULT_PROFILE], **data)
    except TypeError as exc:
        raise ConfigurationError(f"{path}: {exc}") from None
