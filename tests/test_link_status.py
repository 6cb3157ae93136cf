"""fly's status display: a live line on a terminal, log lines elsewhere."""

from __future__ import annotations

import io

from terrafollow.link.status import Status, StatusDisplay


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def status(t_s: float, state: str = "follow", detail: str = "") -> Status:
    return Status(t_s=t_s, waypoint=2, waypoints=4, along_m=1500.0, route_m=6000.0, agl_m=39.4, error_m=0.6,
                  speed_mps=7.9, speed_cmd_mps=8.0, v_up_mps=0.3, link_age_s=0.1, state=state, detail=detail)


def test_status_line_shows_progress_height_error_speeds_link_and_state():
    line = status(12.0).line()
    for part in ("WP 2/3", "25.0 %", "(1.50/6.00 km)", "AGL   39.4 m", "err  +0.6 m", "v  7.9/ 8.0 m/s",
                 "link  0.1 s", "follow"):
        assert part in line, (part, line)


def test_on_a_tty_one_line_is_redrawn_and_messages_do_not_overwrite_it():
    out = Tty()
    d = StatusDisplay(out, tty_every_s=0.0)
    d.tick(status(0.0))
    d.tick(status(0.2))
    d.message("autopilot: hello")
    d.tick(status(0.4, "hold"))
    d.close()
    text = out.getvalue()
    assert text.count("\n") == 2                      # the message, and the line ended at close
    assert text.count("\r\x1b[K") == 4                # three redraws + clearing the line for the message
    assert "\r\x1b[Kautopilot: hello\n" in text and text.endswith("hold\n")


def test_elsewhere_a_log_line_every_10_s_and_on_each_change_of_state():
    out = io.StringIO()
    d = StatusDisplay(out)
    for k in range(150):  # 30 s at 5 Hz, a hold from 14 s to 15 s; horizontal stops flicker (not logged)
        d.tick(status(0.2 * k, "hold" if 70 <= k < 75 else "follow", "stopped to climb/descend" if k % 3 else ""))
    lines = out.getvalue().splitlines()
    assert all(line.startswith("status: t ") for line in lines) and "\r" not in out.getvalue()
    assert [float(line.split()[2]) for line in lines] == [0.0, 10.0, 14.0, 15.0, 25.0]
