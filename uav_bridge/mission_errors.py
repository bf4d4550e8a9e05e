"""What a mission transfer raises: one exception class per MAV_MISSION_RESULT.

A vehicle that ends an upload, download or clear with an error MISSION_ACK
raises the :class:`MissionAckError` subclass that names the result
(:data:`ACK_ERRORS`); a vehicle that stops answering raises
:class:`MissionTimeoutError`, a read-back that differs :class:`MissionVerifyError`.
All are :class:`MissionError` (the protocol itself: :mod:`uav_bridge.mission_protocol`).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "ACK_ERRORS",
    "MissionAckError",
    "MissionCancelledError",
    "MissionDeniedError",
    "MissionError",
    "MissionGenericError",
    "MissionInvalidError",
    "MissionInvalidParamError",
    "MissionInvalidSequenceError",
    "MissionNoSpaceError",
    "MissionTimeoutError",
    "MissionUnsupportedError",
    "MissionUnsupportedFrameError",
    "MissionVerifyError",
    "ack_error",
]


class MissionError(Exception):
    """A mission transfer failed."""


class MissionTimeoutError(MissionError, TimeoutError):
    """The vehicle stopped answering (after all retries)."""


class MissionVerifyError(MissionError, ValueError):
    """The mission read back from the vehicle is not the one uploaded."""


class MissionAckError(MissionError, ValueError):
    """The vehicle ended the transfer with an error MISSION_ACK.

    Attributes
    ----------
    result : int
        The MAV_MISSION_RESULT value.
    result_name : str
        Its name, e.g. ``"MAV_MISSION_NO_SPACE"``.
    """

    result: int = mavlink.MAV_MISSION_ERROR

    def __init__(self, message: str, result: int | None = None) -> None:
        super().__init__(message)
        if result is not None:
            self.result = result

    @property
    def result_name(self) -> str:
        entry = mavlink.enums["MAV_MISSION_RESULT"].get(self.result)
        return entry.name if entry else f"MAV_MISSION_RESULT({self.result})"


def _ack_class(name: str, result: int, doc: str) -> type[MissionAckError]:
    cls = type(name, (MissionAckError,), {"result": result, "__doc__": doc})
    cls.__module__ = __name__
    return cls


MissionGenericError = _ack_class(
    "MissionGenericError", mavlink.MAV_MISSION_ERROR, "MAV_MISSION_ERROR: generic error."
)
MissionUnsupportedFrameError = _ack_class(
    "MissionUnsupportedFrameError",
    mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
    "MAV_MISSION_UNSUPPORTED_FRAME: an item's coordinate frame is not supported.",
)
MissionUnsupportedError = _ack_class(
    "MissionUnsupportedError",
    mavlink.MAV_MISSION_UNSUPPORTED,
    "MAV_MISSION_UNSUPPORTED: an item's command is not supported.",
)
MissionNoSpaceError = _ack_class(
    "MissionNoSpaceError",
    mavlink.MAV_MISSION_NO_SPACE,
    "MAV_MISSION_NO_SPACE: the mission has more items than the vehicle can store.",
)
MissionInvalidError = _ack_class(
    "MissionInvalidError",
    mavlink.MAV_MISSION_INVALID,
    "MAV_MISSION_INVALID: one of the parameters has an invalid value.",
)
MissionInvalidParamError = _ack_class(
    "MissionInvalidParamError",
    mavlink.MAV_MISSION_INVALID_PARAM1,
    "MAV_MISSION_INVALID_PARAM1..7: the named parameter (``param``) is invalid.",
)
MissionInvalidSequenceError = _ack_class(
    "MissionInvalidSequenceError",
    mavlink.MAV_MISSION_INVALID_SEQUENCE,
    "MAV_MISSION_INVALID_SEQUENCE: an item arrived out of sequence.",
)
MissionDeniedError = _ack_class(
    "MissionDeniedError",
    mavlink.MAV_MISSION_DENIED,
    "MAV_MISSION_DENIED: the vehicle does not accept missions now.",
)
MissionCancelledError = _ack_class(
    "MissionCancelledError",
    mavlink.MAV_MISSION_OPERATION_CANCELLED,
    "MAV_MISSION_OPERATION_CANCELLED: the vehicle cancelled the transfer.",
)

#: MAV_MISSION_RESULT value -> the exception class raised for it.
ACK_ERRORS: dict[int, type[MissionAckError]] = {
    mavlink.MAV_MISSION_ERROR: MissionGenericError,
    mavlink.MAV_MISSION_UNSUPPORTED_FRAME: MissionUnsupportedFrameError,
    mavlink.MAV_MISSION_UNSUPPORTED: MissionUnsupportedError,
    mavlink.MAV_MISSION_NO_SPACE: MissionNoSpaceError,
    mavlink.MAV_MISSION_INVALID: MissionInvalidError,
    **{
        mavlink.MAV_MISSION_INVALID_PARAM1 + k: MissionInvalidParamError
        for k in range(mavlink.MAV_MISSION_INVALID_PARAM7 - mavlink.MAV_MISSION_INVALID_PARAM1 + 1)
    },
    mavlink.MAV_MISSION_INVALID_SEQUENCE: MissionInvalidSequenceError,
    mavlink.MAV_MISSION_DENIED: MissionDeniedError,
    mavlink.MAV_MISSION_OPERATION_CANCELLED: MissionCancelledError,
}


def ack_error(result: int, operation: str, sysid: int) -> MissionAckError:
    """The exception for an error MISSION_ACK `result` received during `operation`."""
    cls = ACK_ERRORS.get(result, MissionAckError)
    name = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    label = name.name if name else f"MAV_MISSION_RESULT({result})"
    exc = cls(f"vehicle {sysid} rejected the mission {operation}: {label}", result)
    if cls is MissionInvalidParamError:
        exc.param = result - mavlink.MAV_MISSION_INVALID_PARAM1 + 1  # type: ignore[attr-defined]
    return exc
