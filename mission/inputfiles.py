"""Reading a user's input file as text, or saying in one line why not.

Task files (:mod:`mission.geoinput`) and mission files
(:mod:`uav_bridge.planfiles`) come from people and other programs: a file may
be huge, binary, or in another encoding. :func:`read_text` refuses those
before any parsing, and every loader raises :class:`InputFileError` (a
``ValueError``) naming the file, the line/item/feature and the field.

The size limit protects the machine (a 2 GB "CSV" would be read whole and
grow many times in memory); it is :data:`DEFAULT_LIMIT_MB` megabytes, and the
environment variable ``MRTA_MAX_INPUT_MB`` raises it.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DEFAULT_LIMIT_MB", "LIMIT_ENV", "InputFileError", "input_limit_bytes", "read_text"]

#: Largest input file read, in MB (10^6 bytes), unless ``MRTA_MAX_INPUT_MB`` says otherwise.
DEFAULT_LIMIT_MB = 50.0
LIMIT_ENV = "MRTA_MAX_INPUT_MB"


class InputFileError(ValueError):
    """A task or mission file that cannot be used; the message names file, place and field."""


def input_limit_bytes() -> int:
    """The size limit of input files, from ``MRTA_MAX_INPUT_MB`` or the default."""
    text = os.environ.get(LIMIT_ENV)
    if text is None or not text.strip():
        return int(DEFAULT_LIMIT_MB * 1e6)
    try:
        mb = float(text)
    except ValueError:
        raise ValueError(f"{LIMIT_ENV}={text!r} is not a number of megabytes") from None
    if not mb > 0 or mb == float("inf"):
        raise ValueError(f"{LIMIT_ENV}={text!r} must be a positive number of megabytes")
    return int(mb * 1e6)


def read_text(
    path: str | os.PathLike, what: str = "input file", error: type[InputFileError] = InputFileError
) -> str:
    """The text of a UTF-8 file (a BOM allowed) no larger than the limit.

    Parameters
    ----------
    path : path-like
    what : str
        What the file is to the user ("task file"), for the messages.
    error : subclass of InputFileError
        The loader's own error type, raised instead.

    Raises
    ------
    InputFileError
        Too large (naming the limit and ``MRTA_MAX_INPUT_MB``), binary (a NUL
        byte), or not UTF-8 (naming the line and byte).
    OSError
        It cannot be read (missing, a folder, no permission).
    """
    path = Path(path)
    limit = input_limit_bytes()
    size = path.stat().st_size
    if size > limit:
        raise error(
            f"{path}: {size / 1e6:.1f} MB is more than the {limit / 1e6:g} MB allowed for a "
            f"{what}; raise the limit with the environment variable {LIMIT_ENV}=MB"
        )
    data = path.read_bytes()
    if len(data) > limit:  # grew since the stat
        raise error(f"{path}: more than the {limit / 1e6:g} MB allowed for a {what}")
    nul = data.find(b"\0")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise error(f"{path}, line {line}: binary data (a NUL byte), not a {what}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise error(
            f"{path}, line {line}, column {column}: byte 0x{data[exc.start]:02x} is not UTF-8 "
            f"text; save the {what} as UTF-8"
        ) from None
