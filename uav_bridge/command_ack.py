"""The command protocol's answers: waiting for COMMAND_ACK, and the errors it gives.

One :class:`AckWaiter` per command in flight (COMMAND_ACK names only the
command); an IN_PROGRESS answer (PX4's gripper) extends the wait without a
re-send (see :mod:`uav_bridge.autopilot_habits`).
"""

from __future__ import annotations

import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["AckWaiter", "ArmError", "CommandError", "command_name", "result_name"]


class CommandError(ValueError):
    """A COMMAND_LONG was refused (COMMAND_ACK result other than ACCEPTED)."""

    def __init__(self, message: str, result: int) -> None:
        super().__init__(message)
        self.result = result


class ArmError(CommandError):
    """The vehicle would not arm within the time allowed; names its reason."""


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry else f"MAV_RESULT({result})"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry else f"MAV_CMD({command})"


class AckWaiter:
    def __init__(self) -> None:
        self.event = threading.Event()  # set by the final ACK
        self.result: int | None = None
        self.progress_at: float | None = None  # monotonic time of the last IN_PROGRESS

    def wait(self, timeout: float, progress_timeout: float) -> bool:
        """Wait for the final ACK: `timeout`, then on while IN_PROGRESS is fresh."""
        if self.event.wait(timeout):
            return True
        while self.progress_at is not None:
            left = self.progress_at + progress_timeout - time.monotonic()
            if left <= 0:
                return False
            if self.event.wait(left):
                return True
        return False
