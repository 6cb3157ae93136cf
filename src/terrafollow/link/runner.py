"""The frame every flight runs in (GUIDED ``fly`` and ``fly --auto``): connect, serve terrain if asked,
run the flight, turn how it ended into an exit code, and always close the log and the link."""

from __future__ import annotations

from collections.abc import Callable

from terrafollow.errors import LinkError
from terrafollow.link.outcome import EXIT_AUTOPILOT_REFUSED, EXIT_COMPLETE, FlightStop
from terrafollow.link.terrain_service import attach_to_session


def run_flight(flight, body: Callable[[], str], label: str) -> tuple[int, str]:
    """(exit code, reason) of ``body()`` (which returns the completion reason) run on ``flight``.

    ``flight`` has ``session``, ``config``, ``terrain``, ``out``, ``recorder``, ``terrain_service``
    (set here when ``config.serve_terrain``) and optionally ``status`` (a live display, closed at the end).
    """
    code, reason = EXIT_COMPLETE, "mission complete"
    try:
        flight.session.connect()
        if flight.config.serve_terrain:
            flight.terrain_service = attach_to_session(flight.session, flight.terrain,
                                                       flight.config.terrain_budget_bytes_per_s, flight.out)
        reason = body()
    except FlightStop as stop:
        code, reason = stop.code, stop.reason
    except LinkError as exc:
        code, reason = EXIT_AUTOPILOT_REFUSED, str(exc)
    finally:
        status = getattr(flight, "status", None)
        if status is not None:
            status.close()
        flight.recorder.close()
        if flight.session.ep is not None:
            flight.session.ep.close()
    if flight.terrain_service is not None:
        flight.out(flight.terrain_service.summary())
    flight.out(f"{label}: exit {code}: {reason}")
    return code, reason
