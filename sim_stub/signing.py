"""MAVLink 2 signing of a stub vehicle, as ArduPilot does it (``GCS_Signing.cpp``).

ArduPilot (and this stub's ArduPilot flavour):

- takes SETUP_SIGNING addressed to it (or broadcast), whether signed or not, as
  long as its link lets the message through: it stores the key and timestamp
  (ArduPilot: in its storage, ``eeprom.bin`` of a SITL instance, so the key
  survives a reboot) and applies them at once;
- signs everything it sends from then on, starting its timestamp 60 s past the
  one it was given (a replay window closed across reboots);
- then accepts on the link only messages signed with the key, and unsigned only
  RADIO_STATUS and RADIO (its accept list), so a SETUP_SIGNING that is to change
  or clear the key must be signed with the current one. ArduPilot's first port
  (channel 0, USB on a board, SITL's serial0) accepts unsigned messages anyway;
  a stub vehicle's one UDP link is like its other ports (a telemetry radio);
- an all-zero key with a zero timestamp switches signing off.

The PX4 flavour has no signing, like the PX4 SITL build of ``../shared/sitl``
(no MAV_SIGN_CFG): it ignores SETUP_SIGNING and reads signed messages without
checking them.

A key file holds 64 hex digits (the bridge's format, ``uav_bridge.signing``).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["KEY_BYTES", "Parser", "Signing", "load_key"]

KEY_BYTES = 32
_ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
_EPOCH_2015 = 1420070400
#: ArduPilot starts its timestamp this far (10 us units) past the stored one.
_RESTART_MARGIN = 60 * 100 * 1000


def load_key(path: str | Path) -> bytes:
    """A fleet key file: 64 hex digits. ValueError names the file and the problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise ValueError(f"{p}: no such signing key file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: cannot read the signing key file ({exc})") from None
    if len(text) != 2 * KEY_BYTES:
        raise ValueError(f"{p}: expected 64 hex digits (a 32-byte key), got {len(text)} characters")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError(f"{p}: not hex digits; expected 64 hex digits (a 32-byte key)") from None
    if not any(key):
        raise ValueError(f"{p}: the all-zero key switches signing off")
    return key


class Parser(mavlink.MAVLink):
    """pymavlink's parser, checking a signature before its timestamp, as the C library
    (``mavlink_signature_check``) does: a forged frame cannot move a stream's timestamp."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)


def _now_timestamp() -> int:
    return max(0, int((time.time() - _EPOCH_2015) * 100_000))


class Signing:
    """One vehicle's signing state: the stored key, and the codecs it governs.

    Parameters
    ----------
    encoder : pymavlink MAVLink
        The vehicle's sending codec; the link's parsers share its signing state
        (one timestamp, one table of streams seen, as the C library keeps per link).
    stored_key : bytes, optional
        A key the vehicle was given before (ArduPilot's storage): signing is on from boot.
    """

    def __init__(self, encoder, stored_key: bytes | None = None) -> None:
        self.encoder = encoder
        self.stored: tuple[bytes, int] | None = None
        self.setups = 0
        if stored_key is not None:
            self._store(stored_key, _now_timestamp())

    @property
    def enabled(self) -> bool:
        return self.encoder.signing.secret_key is not None

    @property
    def rejected(self) -> int:
        """Frames dropped for no, or a wrong, signature."""
        return self.encoder.signing.reject_count

    def attach(self, parser) -> None:
        """Make `parser` check signatures with this vehicle's state."""
        parser.signing = self.encoder.signing

    def handle_setup(self, msg) -> None:
        """SETUP_SIGNING arrived (and got through the link's checks)."""
        self.setups += 1
        self._store(bytes(msg.secret_key), int(msg.initial_timestamp))

    def _store(self, key: bytes, timestamp: int) -> None:
        self.stored = (key, timestamp)
        s = self.encoder.signing
        if not any(key) and timestamp == 0:
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            return
        s.secret_key = key
        s.sign_outgoing = True
        s.link_id = 0
        s.timestamp = timestamp + _RESTART_MARGIN
        s.allow_unsigned_callback = _accept_unsigned


def _accept_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in _ACCEPT_UNSIGNED
