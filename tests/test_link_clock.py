"""``fly``'s view of the autopilot's clock (the speed-up check at the start, the rate over the flight) and its streams."""

from __future__ import annotations

import numpy as np

from terrafollow.control import ControllerParams
from terrafollow.link import session as session_module
from terrafollow.link.config import FlyConfig
from terrafollow.link.session import Session


class _Position:
    def __init__(self, boot_ms: int) -> None:
        self.time_boot_ms, self.lat, self.lon, self.alt, self.relative_alt = boot_ms, 1, 1, 0, 0
        self.vx = self.vy = self.vz = 0

    def get_type(self) -> str:
        return "GLOBAL_POSITION_INT"


def _session(monkeypatch, speedup: float, arrivals_s, boot_s) -> Session:
    session = Session(FlyConfig(connect="-", controller=ControllerParams(), speedup=speedup), out=lambda _: None)
    for wall, boot in zip(arrivals_s, boot_s):
        monkeypatch.setattr(session_module.time, "monotonic", lambda w=wall: w)
        session._take(_Position(int(round(boot * 1e3))), 0.0)
    return session


def test_a_stall_of_the_companion_does_not_fool_the_speedup_check(monkeypatch):
    """25 Hz telemetry of a 6x vehicle (150 samples per wall s); this process stalls 0.1 s at 0.15 s and the
    waiting samples arrive at once: a least-squares fit over the first 0.3 s reads 5.2x, over 1 s 6.1x."""
    boot = np.arange(0, 12.0, 0.04)          # vehicle s
    wall = boot / 6.0
    stalled = (wall > 0.15) & (wall < 0.25)
    wall = np.where(stalled, 0.25, wall)
    s = _session(monkeypatch, 6.0, 100.0 + wall, boot)
    assert abs(s.speedup_measured() / 6.0 - 1.0) < 0.05
    assert s.clock_rate() == s.speedup_measured()  # 2 wall s of samples: the same line
    s.measure_clock_from_here()
    assert s.clock_rate() is None


def test_a_simulator_that_falls_behind_is_measured_over_the_whole_flight(monkeypatch):
    """SITL asked for 10x keeps 10x for 2 s, then runs 9x: the start says 10x, the flight's rate 9.1x."""
    wall = np.arange(0.0, 30.0, 0.004)
    boot = np.where(wall < 2.0, 10.0 * wall, 20.0 + 9.0 * (wall - 2.0))
    s = _session(monkeypatch, 10.0, 50.0 + wall, boot)
    assert abs(s.speedup_measured() - 10.0) < 0.01
    assert 9.0 < s.clock_rate() < 9.2
    assert _session(monkeypatch, 10.0, [0.0, 0.3, 0.6], [0.0, 3.0, 6.0]).clock_rate() is None  # under 1 wall s


def test_a_stream_another_component_asked_faster_is_not_slowed():
    """The autopilot keeps one interval per message, the last set: the watchdog's 2 Hz ATTITUDE after the
    rangefinder's 20 Hz would leave the rangefinder's readings without an attitude near them."""
    from terrafollow.link.mav import mavlink

    session = Session(FlyConfig(connect="-", controller=ControllerParams()), out=lambda _: None)
    sent = []
    session.command = lambda cmd, msg_id, interval_us, **kw: sent.append((msg_id, interval_us)) or mavlink.MAV_RESULT_ACCEPTED
    att, wind = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_WIND
    session.stream(att, 0.05)
    session.stream(att, 0.5)
    session.stream(wind, 1.0)
    session.stream(att, 0.02)
    assert sent == [(att, 5e4), (att, 5e4), (wind, 1e6), (att, 2e4)]
