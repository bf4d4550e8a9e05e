"""MAVLink 2 message signing for a fleet: the key file, SETUP_SIGNING, signed links.

With a key (``--signing-key FILE``) the bridge signs every message it sends and
believes only messages signed with that key (:class:`SigningCodec`); the
vehicles are given the key with SETUP_SIGNING (:func:`setup_signing_message`)
when they are found still unsigned, and from their first signed message on, an
unsigned one of theirs is dropped too (:class:`~uav_bridge.report_filter.ReportFilter`).

Key file
--------
One fleet, one 32-byte key, written as **64 hexadecimal digits** (upper or lower
case; white space and a trailing newline around them are ignored)::

    python -c "import secrets; print(secrets.token_hex(32))" > fleet.key

Hex and nothing else, on purpose: a mistyped or truncated key fails loudly
(:class:`KeyFileError` names the file and what is wrong) instead of silently
becoming another key, as it would if any other text were taken as a passphrase.
A MAVProxy key made with ``signing setup PASSPHRASE`` is SHA-256 of the
passphrase; the same 32 bytes in hex make the key file::

    python -c "import hashlib; print(hashlib.sha256(b'PASSPHRASE').hexdigest())" > fleet.key

An all-zero key is refused: SETUP_SIGNING with it (and a zero timestamp) is how a
vehicle is told to switch signing *off* (:func:`disable_signing_message`).

What is accepted unsigned
-------------------------
The spec lets a link accept RADIO_STATUS and RADIO unsigned (a radio modem
injects them without the key); ArduPilot's accept list is the same. The bridge
also lets an unsigned HEARTBEAT through its parser, so that a vehicle not keyed
yet is found and given the key; once the vehicle signs, its unsigned HEARTBEATs
are dropped as well. SETUP_SIGNING carries the key in clear: key a vehicle over
a link nobody else listens to (the first time; ArduPilot keeps the key in its
storage, so later runs find it signing already and send it no key).

Vehicles (seen on SITL)
-----------------------
ArduCopter SITL takes SETUP_SIGNING, stores the key and signs from then on, on
every port; it drops unsigned messages except on its first port (serial0, SITL's
TCP 5760+10*I, channel 0, which ArduPilot treats as a secure USB link and where
unsigned messages are always accepted). The PX4 SITL build of
``../shared/sitl/px4`` has no MAVLink signing (no MAV_SIGN_CFG parameter; it
ignores SETUP_SIGNING), so a key is refused for PX4 vehicles
(:func:`check_vehicles`).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "KEY_BYTES",
    "SIGNING_TIMEOUT_S",
    "UNSIGNED_ALLOWED",
    "KeyFileError",
    "SigningCodec",
    "SigningError",
    "add_key_option",
    "check_vehicles",
    "disable_signing_message",
    "frame_source",
    "key_from_args",
    "key_vehicle",
    "load_key",
    "make_codec",
    "mavlink_timestamp",
    "setup_signing_message",
    "start_signing",
    "wait_signing",
]

KEY_BYTES = 32
#: Messages a signed link accepts without a signature (the spec's and ArduPilot's list).
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
#: What the bridge's parser lets through unsigned: the above, and HEARTBEAT (see the module docs).
_PARSER_UNSIGNED = UNSIGNED_ALLOWED | {mavlink.MAVLINK_MSG_ID_HEARTBEAT}
#: 2015-01-01T00:00:00Z, the epoch of MAVLink signing timestamps.
SIGNING_EPOCH_UNIX_S = 1420070400


class KeyFileError(ValueError):
    """A signing key file that cannot be used; the message names the file and the problem."""


class SigningError(ValueError):
    """A vehicle that cannot take part in a signed fleet (e.g. PX4 without signing)."""


def load_key(path: str | os.PathLike) -> bytes:
    """Read a fleet key file: 64 hex digits (see the module docs).

    Raises
    ------
    KeyFileError
        The file is missing or unreadable, or holds anything but 64 hex digits,
        or the all-zero key; the message names the file.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise KeyFileError(f"{p}: no such signing key file") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read the signing key file: {exc.strerror}") from None
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise KeyFileError(
            f"{p}: not a text file; expected 64 hex digits (a 32-byte key)"
        ) from None
    if len(text) != 2 * KEY_BYTES:
        raise KeyFileError(
            f"{p}: expected 64 hex digits (a 32-byte key), got {len(text)} characters"
        )
    bad = next((i for i, c in enumerate(text) if c not in "0123456789abcdefABCDEF"), None)
    if bad is not None:
        raise KeyFileError(f"{p}: character {bad + 1} ({text[bad]!r}) is not a hex digit")
    key = bytes.fromhex(text)
    if not any(key):
        raise KeyFileError(f"{p}: the all-zero key switches signing off; use a random key")
    return key


def mavlink_timestamp(unix_s: float | None = None) -> int:
    """A MAVLink signing timestamp: 10 microsecond units since 2015-01-01 UTC."""
    now = time.time() if unix_s is None else unix_s
    return max(0, int((now - SIGNING_EPOCH_UNIX_S) * 100_000))


def setup_signing_message(target_system: int, target_component: int, key: bytes, timestamp: int):
    """SETUP_SIGNING giving `key` to one vehicle, its timestamp starting at `timestamp`."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"key must be {KEY_BYTES} bytes, got {len(key)}")
    return mavlink.MAVLink_setup_signing_message(
        target_system, target_component, list(key), int(timestamp)
    )


def disable_signing_message(target_system: int, target_component: int):
    """SETUP_SIGNING with the all-zero key and timestamp 0: the vehicle stops signing."""
    return mavlink.MAVLink_setup_signing_message(
        target_system, target_component, [0] * KEY_BYTES, 0
    )


def frame_source(frame: bytes) -> tuple[int, int, bool] | None:
    """(system id, component id, signed) from the header of a MAVLink frame, or None."""
    if len(frame) >= 10 and frame[0] == mavlink.PROTOCOL_MARKER_V2:
        return frame[5], frame[6], bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED)
    if len(frame) >= 6 and frame[0] == mavlink.PROTOCOL_MARKER_V1:
        return frame[3], frame[4], False
    return None


class SigningCodec(mavlink.MAVLink):
    """A pymavlink codec that signs what it packs and accepts only what is signed.

    pymavlink notes a stream's timestamp before it compares the signature, so one
    forged frame with a far-future timestamp would make every genuine frame of
    that stream "old" from then on; here the signature is checked first. And
    pymavlink asks the accept-unsigned callback about badly signed frames too:
    here a bad signature is never accepted, whatever the message.
    """

    bad_signature = False  # of the frame being decoded

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        #: System ids whose frames had the right signature but a timestamp refused
        #: (a new stream over a minute behind ours: a vehicle rebooted, no GPS time yet).
        self.stale_ids: set[int] = set()

    def decode(self, msgbuf: bytearray):
        self.bad_signature = False
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        digest = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        ok = digest == bytes(msgbuf[-6:])
        if ok and not super().check_signature(msgbuf, srcSystem, srcComponent):
            self.stale_ids.add(srcSystem)
            ok = False
        self.bad_signature = not ok
        return ok


def make_codec(
    key: bytes | None, source_system: int, source_component: int, *, link_id: int = 0
) -> mavlink.MAVLink:
    """A codec for one link (or one peer of it): plain without `key`, else signing
    with `link_id`, its timestamp from now, accepting unsigned only what the
    module docs say."""
    if key is None:
        return mavlink.MAVLink(None, source_system, source_component)
    codec = SigningCodec(None, source_system, source_component)
    codec.signing.secret_key = key
    codec.signing.sign_outgoing = True
    codec.signing.link_id = link_id & 0xFF
    codec.signing.timestamp = mavlink_timestamp()
    codec.signing.allow_unsigned_callback = _allow_unsigned
    return codec


def _allow_unsigned(codec, msg_id: int) -> bool:
    return not getattr(codec, "bad_signature", False) and msg_id in _PARSER_UNSIGNED


def key_vehicle(
    vehicle, key: bytes, heartbeat, *, rounds: int = 10, interval_s: float = 0.5
) -> None:
    """Give `vehicle` the fleet key (SETUP_SIGNING) unless it signs already.

    Runs on its own thread from discovery. A vehicle whose first `heartbeat` was
    signed with the key (keyed on an earlier run) is sent no key; otherwise
    SETUP_SIGNING goes out at once, and again each `interval_s` until the vehicle
    signs. The initial timestamp is the link's own: ArduPilot starts its
    timestamp 60 s past the one given and takes a new stream only when it is at
    most 60 s behind.
    """
    if getattr(heartbeat, "_signed", False):
        return
    for _ in range(rounds):
        if vehicle.filter.signs or vehicle.connection.closed:
            return
        link = vehicle.filter.link
        vehicle.send(
            setup_signing_message(vehicle.sysid, vehicle.compid, key, link.signing_timestamp)
        )
        time.sleep(interval_s)


def check_vehicles(vehicles) -> None:
    """Refuse a signed fleet with a vehicle that cannot sign.

    Raises
    ------
    SigningError
        Naming the first PX4 vehicle (PX4 SITL has no MAVLink signing).
    """
    for v in vehicles:
        if v.autopilot == "px4":
            raise SigningError(
                f"vehicle {v.sysid} is PX4, which (as built in shared/sitl) has no MAVLink "
                "signing (no MAV_SIGN_CFG): run without --signing-key"
            )


def wait_signing(vehicles, timeout: float) -> None:
    """Wait until every vehicle signs its messages with the fleet key.

    Raises
    ------
    TimeoutError
        Naming the vehicles that did not within `timeout` seconds.
    """
    deadline = time.monotonic() + timeout
    while True:
        waiting = [v.sysid for v in vehicles if not v.filter.signs]
        if not waiting:
            return
        if time.monotonic() >= deadline:
            raise TimeoutError(
                f"vehicle(s) {', '.join(map(str, waiting))} sent nothing signed with the key "
                f"within {timeout:g} s of SETUP_SIGNING (keyed with another key? it ignores "
                "SETUP_SIGNING?)"
            )
        time.sleep(0.05)


# ----------------------------------------------------------------------------- command line

#: Seconds every vehicle has, after it was found, to sign (SETUP_SIGNING re-sent meanwhile).
SIGNING_TIMEOUT_S = 10.0


def add_key_option(parser) -> None:
    """``--signing-key FILE`` on a command that talks to vehicles."""
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing with the fleet key in FILE (64 hex digits): everything sent "
        "is signed, vehicles not signing yet are keyed with SETUP_SIGNING, unsigned or "
        "badly signed messages are dropped (ArduPilot; PX4 SITL has no signing)",
    )


def key_from_args(args) -> bytes | None:
    """The key named by ``--signing-key``, or None (KeyFileError for a bad file)."""
    path = getattr(args, "signing_key", None)
    return None if path is None else load_key(path)


def start_signing(vehicles, key: bytes | None, timeout: float = SIGNING_TIMEOUT_S) -> None:
    """With a key: refuse vehicles that cannot sign, then wait until all of them sign."""
    if key is None:
        return
    check_vehicles(vehicles)
    wait_signing(vehicles, timeout)
