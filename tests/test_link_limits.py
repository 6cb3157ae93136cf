"""Hard command limits, MAVLink encodings and autopilot-parameter units (no sockets)."""

from __future__ import annotations

import hashlib
import math

import pytest

from terrafollow.errors import ConfigurationError
from terrafollow.link.autopilot import vehicle_params_from_autopilot
from terrafollow.link.limits import CommandLimits, limit_command
from terrafollow.link.mav import COPTER_MODES, VELOCITY_ONLY_TYPE_MASK, Endpoint, encode_velocity, mavlink, signing_key

LIM = CommandLimits(min_clearance_m=10.0, ceiling_agl_m=120.0, max_climb_mps=2.5, max_descent_mps=1.5,
                    max_horizontal_mps=8.0, clearance_climb_mps=1.0)


def test_descent_is_never_commanded_below_the_minimum_clearance():
    out = limit_command(3.0, 0.0, -4.0, agl_m=6.0, limits=LIM)
    assert out.v_up_mps == pytest.approx(LIM.clearance_climb_mps)
    assert "minimum clearance" in out.reasons


def test_no_climb_at_the_ceiling_and_rates_are_bounded():
    assert limit_command(0.0, 0.0, 2.0, agl_m=120.5, limits=LIM).v_up_mps == 0.0
    assert limit_command(0.0, 0.0, 9.0, agl_m=50.0, limits=LIM).v_up_mps == LIM.max_climb_mps
    assert limit_command(0.0, 0.0, -9.0, agl_m=50.0, limits=LIM).v_up_mps == -LIM.max_descent_mps
    free = limit_command(1.0, 2.0, -0.5, agl_m=50.0, limits=LIM)
    assert (free.v_east_mps, free.v_north_mps, free.v_up_mps, free.reasons) == (1.0, 2.0, -0.5, ())


def test_unknown_ground_or_nan_never_descends():
    assert limit_command(0.0, 0.0, -1.0, agl_m=None, limits=LIM).v_up_mps == 0.0
    out = limit_command(math.nan, 1.0, math.nan, agl_m=math.nan, limits=LIM)
    assert (out.v_east_mps, out.v_north_mps) == (0.0, 0.0) and out.v_up_mps >= 0.0


def test_horizontal_cap_keeps_the_direction():
    out = limit_command(12.0, 9.0, 0.0, agl_m=40.0, limits=LIM)
    assert math.hypot(out.v_east_mps, out.v_north_mps) == pytest.approx(8.0)
    assert out.v_north_mps / out.v_east_mps == pytest.approx(9.0 / 12.0)


def test_limits_reject_nonsense():
    with pytest.raises(ConfigurationError):
        CommandLimits(min_clearance_m=50.0, ceiling_agl_m=40.0)
    with pytest.raises(ConfigurationError):
        CommandLimits(max_climb_mps=-1.0)


def test_velocity_setpoint_encoding_is_arducopter_velocity_only():
    # 3527: ignore x, y, z (bits 0-2), ax, ay, az (6-8), yaw (10), yaw rate (11); use vx, vy, vz
    assert VELOCITY_ONLY_TYPE_MASK == 3527
    assert not VELOCITY_ONLY_TYPE_MASK & (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
                                          | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                                          | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    ep = Endpoint(conn=type("C", (), {"mav": mav})())
    msg = encode_velocity(ep, 1234, v_north_mps=1.0, v_east_mps=2.0, v_down_mps=-0.5)
    decoded = mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))
    assert decoded.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (decoded.vx, decoded.vy, decoded.vz) == (1.0, 2.0, -0.5)  # NED: climbing is vz < 0


def test_copter_mode_numbers_follow_arducopter():
    assert {k: COPTER_MODES[k] for k in ("STABILIZE", "ALT_HOLD", "AUTO", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE")} == {
        "STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}


def test_signing_key_hex_or_passphrase_like_mavproxy():
    hexkey = "ab" * 32
    assert signing_key(hexkey) == bytes.fromhex(hexkey)
    assert signing_key("correct horse") == hashlib.sha256(b"correct horse").digest()
    with pytest.raises(ConfigurationError):
        signing_key("")


def test_autopilot_parameters_convert_from_arducopter_units():
    vp = vehicle_params_from_autopilot({"WPNAV_SPEED_UP": 400, "WPNAV_ACCEL_Z": 200, "ANGLE_MAX": 4500,
                                        "PSC_JERK_Z": 8, "GUID_TIMEOUT": 2})
    assert (vp.wpnav_speed_up_mps, vp.wpnav_accel_z_mps2, vp.angle_max_deg, vp.psc_jerk_z_mps3, vp.guid_timeout_s) == (
        4.0, 2.0, 45.0, 8.0, 2.0)
    with pytest.raises(ConfigurationError, match="ANGLE_MAX"):
        vehicle_params_from_autopilot({"ANGLE_MAX": 0})
