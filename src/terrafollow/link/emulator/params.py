"""The emulator's parameter protocol: PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET -> PARAM_VALUE.

A parameter set while in a mode takes effect at the next mode entry (ArduCopter re-initialises its
position controller from the parameters at mode entry; see ``EmulatedCopter.set_mode``).
"""

from __future__ import annotations

import math

from terrafollow.link.emulator.copter import EmulatedCopter
from terrafollow.link.emulator.dispatch import Dispatcher
from terrafollow.link.emulator.wire import Wire
from terrafollow.link.mav import mavlink, param_name


class ParameterService:
    """Answers parameter reads and writes from ``copter.params`` (ArduPilot units)."""

    def __init__(self, copter: EmulatedCopter, wire: Wire) -> None:
        self.copter = copter
        self.wire = wire

    def install(self, dispatcher: Dispatcher) -> None:
        dispatcher.on_message("PARAM_REQUEST_READ", self._read)
        dispatcher.on_message("PARAM_REQUEST_LIST", self._list)
        dispatcher.on_message("PARAM_SET", self._set)

    def _read(self, msg: mavlink.MAVLink_message) -> None:
        name = param_name(msg)
        names = sorted(self.copter.params)
        if msg.param_index >= 0 and not name:
            if msg.param_index < len(names):
                self._value(names[msg.param_index])
        elif name in self.copter.params:
            self._value(name)

    def _list(self, msg: mavlink.MAVLink_message) -> None:
        for name in sorted(self.copter.params):
            self._value(name)

    def _set(self, msg: mavlink.MAVLink_message) -> None:
        name = param_name(msg)
        if name in self.copter.params and math.isfinite(msg.param_value):
            self.copter.params[name] = float(msg.param_value)
            self.copter.event(f"param {name} = {msg.param_value:g} (active at next mode entry)")
            self._value(name)

    def _value(self, name: str) -> None:
        names = sorted(self.copter.params)
        self.wire.queue(self.wire.mav.param_value_encode(name.encode(), float(self.copter.params[name]),
                                                         mavlink.MAV_PARAM_TYPE_REAL32, len(names),
                                                         names.index(name)))
