"""Layout of the compiled vehicle model's arrays: state rows and parameter entries (no numba here).

:mod:`terrafollow.vehicle.kernels` (which loads numba, only when a vehicle is made) and
:class:`terrafollow.vehicle.multicopter.Multicopter` share it; importing it is free, so a command's
``--help`` does not compile or load anything.
"""

from __future__ import annotations

STATE = ("px", "py", "pz", "vx", "vy", "vz", "ax", "ay", "az", "ux", "uy", "uz",
         "pdx", "pdy", "pdz", "vdx", "vdy", "vdz", "adx", "ady", "adz", "limx", "limy",
         "cx", "cy", "cz", "rho", "power", "energy", "alt_est", "jz", "ivx", "ivy")
"""Rows of the state array, the reference's state components in the same order."""

(PX, PY, PZ, VX, VY, VZ, AX, AY, AZ, UX, UY, UZ, PDX, PDY, PDZ, VDX, VDY, VDZ, ADX, ADY, ADZ, LIMX, LIMY,
 CX, CY, CZ, RHO, POWER, ENERGY, ALT_EST, JZ, IVX, IVY) = range(len(STATE))

PARAMS = ("wpnav_speed_up_mps", "wpnav_speed_dn_mps", "wpnav_accel_z_mps2", "psc_jerk_z_mps3", "wpnav_accel_mps2",
          "psc_jerk_xy_mps3", "guid_timeout_s", "psc_posxy_p", "psc_velxy_p", "psc_posz_p", "psc_velz_p",
          "atc_input_tc_s", "thrust_time_constant_s", "mass_kg", "drag_area_m2", "drag_area_up_m2",
          "sensing_delay_s", "sensing_lag_s", "tan_angle_max", "accz_k", "accz_i", "disc_area_m2",
          "induced_power_factor", "figure_of_merit", "tip_speed_mps", "motor_efficiency", "avionics_power_w",
          "gravity_mps2", "max_decel_z_mps2", "overspeed_gain_z", "psc_velxy_i", "psc_velxy_imax_mps2",
          "rotor_drag_per_s", "air_temperature_k")
"""Entries of the parameter array: ``VehicleParams`` fields and the figures derived from them
(``tan_angle_max`` = tan ANGLE_MAX; ``accz_k``/``accz_i`` the acceleration PI in (m/s^2)/(m/s^2);
``disc_area_m2`` all rotors' disc area; ``air_temperature_k`` the fixed air temperature, NaN for ISA) and the constants of ``shaping``."""

(P_SPEED_UP, P_SPEED_DN, P_ACCEL_Z, P_JERK_Z, P_ACCEL_XY, P_JERK_XY, P_GUID_TIMEOUT, P_POSXY, P_VELXY, P_POSZ,
 P_VELZ, P_ATC_TC, P_THRUST_TC, P_MASS, P_CDA, P_CDA_UP, P_SENSE_DELAY, P_SENSE_LAG, P_TAN_MAX, P_ACCZ_K,
 P_ACCZ_I, P_DISC, P_KAPPA, P_FOM, P_TIP, P_MOTOR_EFF, P_AVIONICS, P_G, P_MAX_DECEL_Z, P_OVERSPEED, P_VELXY_I,
 P_VELXY_IMAX, P_ROTOR_DRAG, P_AIR_TEMP_K) = range(len(PARAMS))
