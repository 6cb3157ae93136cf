"""Routes incoming MAVLink messages to the emulator's protocol handlers.

A handler module registers what it answers: ``on_message("SET_MODE", handler)`` for a message type
(``handler(msg)``), ``on_command(MAV_CMD_..., handler)`` for a COMMAND_LONG addressed to the
vehicle (``handler(command, params)``, the seven parameters as a list). A COMMAND_LONG nobody
registered is answered MAV_RESULT_UNSUPPORTED, as ArduPilot does; other unknown messages are ignored.
"""

from __future__ import annotations

from collections.abc import Callable

from terrafollow.link.emulator.wire import Wire
from terrafollow.link.mav import mavlink

MessageHandler = Callable[[mavlink.MAVLink_message], None]
CommandHandler = Callable[[int, list[float]], None]


class Dispatcher:
    """Message type -> handler and COMMAND_LONG command -> handler; one handler each."""

    def __init__(self, wire: Wire) -> None:
        self.wire = wire
        self._messages: dict[str, MessageHandler] = {"COMMAND_LONG": self._command_long}
        self._commands: dict[int, CommandHandler] = {}

    def on_message(self, kind: str, handler: MessageHandler) -> None:
        if kind in self._messages:
            raise ValueError(f"emulator: a handler for {kind} is already registered")
        self._messages[kind] = handler

    def on_command(self, command: int, handler: CommandHandler) -> None:
        if command in self._commands:
            raise ValueError(f"emulator: a handler for command {command} is already registered")
        self._commands[command] = handler

    def dispatch(self, msg: mavlink.MAVLink_message) -> None:
        handler = self._messages.get(msg.get_type())
        if handler is not None:
            handler(msg)

    def _command_long(self, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, 1):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        handler = self._commands.get(msg.command)
        if handler is None:
            self.wire.ack(msg.command, mavlink.MAV_RESULT_UNSUPPORTED)
        else:
            handler(msg.command, params)
