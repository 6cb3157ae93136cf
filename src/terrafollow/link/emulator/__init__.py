"""A MAVLink vehicle that behaves like ArduCopter's GUIDED subset, driven by ``Multicopter``.

It speaks MAVLink 2 over a real socket (``udpout:``, ``tcpin:`` or any pymavlink URL) as system 1,
component 1 (MAV_COMP_ID_AUTOPILOT1), HEARTBEAT type QUADROTOR / autopilot ARDUPILOTMEGA with
ArduCopter mode numbers in ``custom_mode``. What it does, after ArduCopter:

- arming (MAV_CMD_COMPONENT_ARM_DISARM) is refused with COMMAND_ACK FAILED and the STATUSTEXT
  "Arm: Need Position Estimate" until ``prearm_delay_s`` after boot; arming sets home; an armed
  vehicle left on the ground disarms after DISARM_DELAY;
- MAV_CMD_NAV_TAKEOFF only in GUIDED, armed and landed; MAV_CMD_NAV_LAND switches to LAND;
- SET_MODE and MAV_CMD_DO_SET_MODE; every mode change sends a HEARTBEAT at once;
- SET_POSITION_TARGET_GLOBAL_INT velocity setpoints (NED) are obeyed only in GUIDED; the model
  keeps the last one GUID_TIMEOUT, then brakes; LOITER, BRAKE, POSHOLD, ALT_HOLD hold position;
  LAND descends at LAND_SPEED and disarms on the ground; RTL climbs to RTL_ALT, returns and lands;
- MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE, PARAM_REQUEST_READ/LIST, PARAM_SET; a
  parameter set while in a mode takes effect at the next mode entry (ArduCopter re-initialises
  its position controller from the parameters at mode entry);
- GLOBAL_POSITION_INT (zeros before ``position_delay_s``, as ArduPilot before its EKF origin),
  SYS_STATUS (battery), EXTENDED_SYS_STATE (landed state), HOME_POSITION, LOCAL_POSITION_NED, STATUSTEXT.

Time runs ``speedup`` times faster than the wall clock; ``time_boot_ms`` is vehicle time.
Faults (:class:`Faults`) are timed in vehicle seconds after the first GUIDED velocity setpoint.

Modules: ``config`` (EmulatorConfig), ``copter`` (state, flight modes, physics), ``wire`` (socket,
outbox, link faults), ``faults`` (Faults, vehicle-side fault injection), ``dispatch`` (message and
command handler registry), ``guided`` (GUIDED commands), ``params`` (parameter protocol),
``streams`` (telemetry), ``core`` (Emulator: the composition and its loop). A new protocol is a
module with a class whose ``install(dispatcher)`` registers its handlers, added in ``Emulator.__init__``.
"""

from terrafollow.link.emulator.config import EmulatorConfig, GroundFunction
from terrafollow.link.emulator.copter import TruthSample
from terrafollow.link.emulator.core import Emulator
from terrafollow.link.emulator.faults import Faults

__all__ = ["Emulator", "EmulatorConfig", "Faults", "GroundFunction", "TruthSample"]
