"""Parameters of the simulated multicopter, named after the ArduCopter parameters they stand for.

ArduPilot stores speeds in cm/s, accelerations in cm/s/s and jerks in m/s/s/s (PSC_JERK_*); here
everything is SI (m/s, m/s^2, m/s^3, s, kg, m, W). Defaults are ArduCopter 4.x defaults and a
3 kg quadcopter (the airframe of the SITL figures the tests reproduce).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from terrafollow.errors import ConfigurationError

GRAVITY_MPS2 = 9.80665

_MAY_BE_ZERO = frozenset({"gnss_noise_m", "gnss_noise_tc_s", "baro_noise_m", "psc_accz_p", "psc_accz_i", "sensing_delay_s", "sensing_lag_s", "command_latency_s",
                          "avionics_power_w", "thrust_time_constant_s", "atc_input_tc_s", "drag_area_up_m2",
                          "rotor_drag_per_s", "psc_velxy_i"})


@dataclass(frozen=True)
class VehicleParams:
    """One multicopter under ArduCopter GUIDED velocity control (SI units).

    Autopilot (AC_PosControl / AC_WPNav), ArduPilot name in brackets, ArduPilot unit -> SI:

    - ``wpnav_speed_up_mps`` [WPNAV_SPEED_UP 250 cm/s]: climb rate above which the vertical
      acceleration and jerk limits are raised by the overspeed gain (not a clamp in GUIDED).
    - ``wpnav_speed_dn_mps`` [WPNAV_SPEED_DN 150 cm/s]: same for descent.
    - ``wpnav_accel_z_mps2`` [WPNAV_ACCEL_Z 100 cm/s/s]: vertical acceleration limit.
    - ``psc_jerk_z_mps3`` [PSC_JERK_Z 5 m/s/s/s]: vertical jerk limit.
    - ``wpnav_accel_mps2`` [WPNAV_ACCEL 250 cm/s/s]: horizontal acceleration limit.
    - ``psc_jerk_xy_mps3`` [PSC_JERK_XY 5 m/s/s/s]: horizontal jerk limit.
    - ``angle_max_deg`` [ANGLE_MAX 3000 cdeg]: lean-angle limit; with drag it sets the top speed.
    - ``guid_timeout_s`` [GUID_TIMEOUT 3 s]: without a new command for this long the vehicle brakes.
    - ``psc_posxy_p``, ``psc_velxy_p``, ``psc_posz_p``, ``psc_velz_p`` [PSC_POSXY_P 1, PSC_VELXY_P 2,
      PSC_POSZ_P 1, PSC_VELZ_P 5]: tracking gains of the position controller (1/s).
    - ``psc_velxy_i`` [PSC_VELXY_I 1.0 /s] and ``psc_velxy_imax_mps2`` [PSC_VELXY_IMAX 1000 cm/s/s]: the
      horizontal velocity integrator, which is what cancels drag. It is slow: over Mulhacen's
      stop-go climbs the drag swings between 2.0 and 3.4 m/s^2 every 2.7 s while the recorded
      integrator holds 2.7 m/s^2; not grown along a lean-limited direction (AC_PID_2D's limit).
    - ``atc_input_tc_s`` [ATC_INPUT_TC 0.15 s]: attitude (hence horizontal thrust) response time
      constant, a first-order lag.
    - ``psc_accz_p``, ``psc_accz_i`` [PSC_ACCZ_P 0.5, PSC_ACCZ_I 1.0] and ``mot_thst_hover``
      [MOT_THST_HOVER, 0.39 as SITL's quad learns it]: the vertical acceleration loop. ArduCopter
      turns the acceleration target into throttle with a PI on the acceleration error
      (``0.001 * PID(cm/s^2)``) around the hover throttle, so one m/s^2 of error asks
      ``0.1 * PSC_ACCZ_P`` of throttle while one m/s^2 of thrust costs ``MOT_THST_HOVER / g``: the
      loop answers only ``K / (1 + K)`` of a step at once (K = 0.1 PSC_ACCZ_P g / MOT_THST_HOVER,
      0.56 here) and the integrator brings the rest in about a second. That is why the real
      climb rate trails its target by ~0.12 s (SITL recordings) although AC_PosControl feeds the
      desired acceleration forward. The integrator also absorbs vertical drag. ``psc_accz_p`` 0
      stands for an ideal loop (thrust follows the target, drag compensated, after the motor lag).
    - ``thrust_time_constant_s``: motor spin-up, first-order lag inside that loop, 0.05 s.
    - ``command_latency_s``: from the instant the telemetry a command was computed from was sampled
      to the instant the autopilot acts on the command: GLOBAL_POSITION_INT streams at 10 Hz, so
      the newest sample is 0-100 ms old when the 5 Hz loop runs, plus ~2.5 ms of link and
      scheduling. The SITL recordings measure 2.5-128 ms, 53 ms on average (the phase between the
      two clocks drifts): 0.053 s. A command takes effect exactly then (the physics step is split).

    Airframe:

    - ``mass_kg``; ``drag_area_m2`` (C_d * A forward and sideways), ``drag_area_up_m2`` (along the
      thrust) and ``rotor_drag_per_s`` (momentum drag at hover thrust in sea-level air): the drag law
      of ArduPilot's SITL frame model in the body frame (``terrafollow.vehicle.aero``). Defaults:
      SITL's default frame (SIM_Frame.h: 3 kg, refSpd 15.08 m/s at refAngle 45 deg, refAlt 593 m at
      refTempC 25, mdrag_coef 0.2, disc_area 0.385 m^2) turned into these figures as SIM_Frame's
      ``init`` does: CdA 0.184 m^2 on every axis, and 0.2 sqrt(m g rho_0 A) / m = 0.248 /s.
      The recorded drag of the SITL flights (from lean, climb and acceleration) matches it within
      10 % from 1.5 to 9.5 m/s.
    - ``air_temperature_c``: None, the ISA temperature of the altitude; a number, that temperature at
      every altitude with the ISA pressure (SITL's frame model: 25 deg C). Density sets drag and power.

    Energy (see ``terrafollow.vehicle.energy``): ``rotor_count``, ``rotor_radius_m``,
    ``figure_of_merit`` (hover ideal/actual rotor power), ``induced_power_factor`` (kappa),
    ``tip_speed_mps``, ``motor_efficiency`` (motor + ESC, electrical -> shaft), ``avionics_power_w``.

    Sensors (what the companion computer reads; :mod:`terrafollow.vehicle.profiles` has the
    sets for SITL as recorded and for a real vehicle, and where each figure comes from): ``gnss_noise_m``
    (1-sigma per horizontal axis) with correlation time ``gnss_noise_tc_s`` (the EKF's position output
    wanders with the receiver's error, it does not jump at every read; 0: white); ``baro_noise_m`` (1-sigma
    of the altitude-estimate error) with correlation time ``baro_noise_tc_s``; noise only when ``sense``
    gets a generator. The altitude read is the true altitude ``sensing_delay_s`` ago, low-passed with time
    constant ``sensing_lag_s`` (both 0 by default: measured on SITL, the EKF's altitude does not trail a
    climb; ``fly`` measures their sum in flight, :mod:`terrafollow.link.sensing`). ``arducopter-sitl`` has
    SITL's ideal sensors: all four figures zero.

    Simulation: ``physics_dt_s``, the integration step, 0.01 s. AC_PosControl runs at 400 Hz and
    its jerk-limited shaping is not step-size invariant: replaying SITL's own commands, a 0.05 s
    step leaves the desired climb rate 0.077 m/s RMS off the autopilot's, 0.01 s 0.010 m/s.
    """

    wpnav_speed_up_mps: float = 2.5
    wpnav_speed_dn_mps: float = 1.5
    wpnav_accel_z_mps2: float = 1.0
    psc_jerk_z_mps3: float = 5.0
    wpnav_accel_mps2: float = 2.5
    psc_jerk_xy_mps3: float = 5.0
    angle_max_deg: float = 30.0
    guid_timeout_s: float = 3.0
    psc_posxy_p: float = 1.0
    psc_velxy_p: float = 2.0
    psc_posz_p: float = 1.0
    psc_velz_p: float = 5.0
    psc_velxy_i: float = 1.0
    psc_velxy_imax_mps2: float = 10.0
    atc_input_tc_s: float = 0.15
    psc_accz_p: float = 0.5
    psc_accz_i: float = 1.0
    mot_thst_hover: float = 0.39
    thrust_time_constant_s: float = 0.05
    mass_kg: float = 3.0
    drag_area_m2: float = 0.184
    drag_area_up_m2: float = 0.184
    rotor_drag_per_s: float = 0.248
    air_temperature_c: float | None = None
    rotor_count: int = 4
    rotor_radius_m: float = 0.127
    figure_of_merit: float = 0.65
    induced_power_factor: float = 1.15
    tip_speed_mps: float = 140.0
    motor_efficiency: float = 0.85
    avionics_power_w: float = 15.0
    gnss_noise_m: float = 0.3
    gnss_noise_tc_s: float = 5.0
    baro_noise_m: float = 0.04
    baro_noise_tc_s: float = 3.0
    sensing_delay_s: float = 0.0
    sensing_lag_s: float = 0.0
    command_latency_s: float = 0.053
    physics_dt_s: float = 0.01

    @property
    def vertical_response_lag_s(self) -> float:
        """How long the climb rate trails its target, s (an upper bound).

        Answering K / (1 + K) of a change at once (K = 0.1 PSC_ACCZ_P g / MOT_THST_HOVER), the
        velocity loop (PSC_VELZ_P) leaves the rest as a lag of about 1 / (K PSC_VELZ_P), plus the motor
        lag shortened by the loop to tau / (1 + K): 0.18 s for ArduCopter's defaults, against the
        0.12 s the SITL recordings show (the integrator recovers part of it).
        """
        if self.psc_accz_p <= 0:
            return self.thrust_time_constant_s
        k = 0.1 * self.psc_accz_p * GRAVITY_MPS2 / self.mot_thst_hover
        return self.thrust_time_constant_s / (1.0 + k) + 1.0 / (k * self.psc_velz_p)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "air_temperature_c":
                if value is not None and not (math.isfinite(value) and -60.0 <= value <= 60.0):
                    raise ConfigurationError(f"VehicleParams.air_temperature_c must be None or in [-60, 60] deg C, "
                                             f"got {value!r}")
                continue
            if not math.isfinite(value):
                raise ConfigurationError(f"VehicleParams.{f.name} must be finite, got {value!r}")
            non_negative = f.name in _MAY_BE_ZERO
            if value < 0 or (value == 0 and not non_negative):
                raise ConfigurationError(f"VehicleParams.{f.name} must be {'>= 0' if non_negative else '> 0'}, "
                                         f"got {value!r}")
        if not 0 < self.angle_max_deg < 80:
            raise ConfigurationError(f"VehicleParams.angle_max_deg must be in (0, 80), got {self.angle_max_deg!r}")
        if not 0 < self.mot_thst_hover < 1:
            raise ConfigurationError(f"VehicleParams.mot_thst_hover must lie in (0, 1), got {self.mot_thst_hover!r}")
        if not 0 < self.figure_of_merit < 1 or not 0 < self.motor_efficiency <= 1:
            raise ConfigurationError("VehicleParams.figure_of_merit and motor_efficiency must lie in (0, 1]")
        if 1.0 / self.figure_of_merit < self.induced_power_factor:
            raise ConfigurationError("VehicleParams: 1/figure_of_merit must be >= induced_power_factor "
                                     "(profile power cannot be negative)")
        if self.physics_dt_s > 0.2:
            raise ConfigurationError(f"VehicleParams.physics_dt_s must be <= 0.2 s, got {self.physics_dt_s!r}")
