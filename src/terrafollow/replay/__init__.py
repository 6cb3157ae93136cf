"""Replay a real flight on the vehicle model: open loop (the autopilot's own setpoints) and closed loop
(the same mission re-flown in simulation with the flight's settings)."""


from terrafollow.replay.closedloop import ClosedLoop, closed_loop, read_flight_log
from terrafollow.replay.openloop import Drift, fly_segment, open_loop_drift
from terrafollow.replay.records import FlightRecord, RecordError, read_dataflash, read_record

__all__ = ["ClosedLoop", "Drift", "FlightRecord", "RecordError", "closed_loop", "fly_segment", "open_loop_drift",
           "read_dataflash", "read_flight_log", "read_record"]
