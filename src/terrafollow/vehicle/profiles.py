"""Named vehicle profiles: the ArduCopter quad calibrated on the SITL recordings, with two sensor sets.

``arducopter-sitl`` reproduces the shared recordings of ``terrafollow fly`` against ArduCopter 4.7
SITL (``terrafollow replay``; docs/vehicle-model.md): SITL's barometer is noise-free and the
altitude and position the autopilot reports are its simulator's true state, so no sensor noise,
delay or lag; its frame model's air is at 25 deg C at every altitude.

``arducopter`` (the default) is the same airframe and autopilot with a real vehicle's sensors, measured on
SITL flights of the 0.94 km Calicanto slope with the sensors set to real parts' levels (docs/vehicle-model.md,
"Real sensors, measured"; ``scripts/sitl_ground_truth.py --sitl-params SIM_BARO_RND=0.4,SIM_BAR2_RND=0.4,
SIM_GPS1_VERR_X=0.087,... --gnss-wander 1.7,60,1``), the autopilot's estimate as ``fly`` reads it against SITL's
truth (``replay.sensing``):

- altitude: 0.04 m of error (0.030-0.053 m in six flights) wandering over 3 s (1.8-7.2 s), and no lag
  (``sensing_delay_s`` = ``sensing_lag_s`` = 0: it runs 0.03-0.045 s *ahead* of the truth, as with SITL's
  ideal barometer, which the model cannot); the barometer an MS5611's (TE MS5611-01BA03 datasheet: 0.027 mbar
  RMS at the 1024 oversampling ArduPilot's driver uses, 0.23 m, SIM_BARO_RND 0.4 of uniform noise);
- position: still the assumed 0.3 m per horizontal axis wandering over 5 s, not a real receiver's. SITL's EKF
  passes a receiver's error on (92-98 % of its std, adding 0.02 m of its own), so the figure is the receiver's:
  a u-blox NEO-M8N's is 1.7 m (datasheet: 2.0 m CEP with SBAS), which costs the preview 0.3-0.4 m of true AGL
  error std on the slope. Taken as the default it moves the emulator's vehicle too, where it sets off fly's
  no-progress stop at the start (the first waypoint 5 m off in the estimate): not changed until that is dealt
  with. An RTK fixed solution fly sees on the link replaces the figure (``link.autopilot.with_gnss_fix``).

Fit your own vehicle's dynamics with ``terrafollow tune identify``; it cannot measure these sensor figures
(a log holds the estimate, not the truth it wanders about).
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
    "arducopter-sitl": replace(VehicleParams(), gnss_noise_m=0.0, baro_noise_m=0.0, sensing_delay_s=0.0,
                               sensing_lag_s=0.0, air_temperature_c=25.0),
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


def assumed_vehicle_note(vehicle: VehicleParams) -> str:
    """What a flight on an assumed vehicle (no ``--vehicle``) takes for granted, and how to measure it."""
    return (f"vehicle model: the assumed profile {DEFAULT_PROFILE!r} (real parts' figures measured on SITL, not on this vehicle): "
            f"{vehicle.gnss_noise_m:g} m GNSS error (assumed), {vehicle.baro_noise_m:g} m altitude error, "
            f"the altitude trailing climbs by {vehicle.sensing_delay_s + vehicle.sensing_lag_s:g} s (fly measures it in "
            "flight); fit this vehicle's dynamics with `terrafollow tune identify --flight LOG` on one of its flights "
            "and give the result as --vehicle V.json (on SITL: --vehicle arducopter-sitl)")
