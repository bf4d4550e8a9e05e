"""Naming the vehicle once: messages about a vehicle start with "vehicle N" exactly once.

The bridge's exceptions already name their vehicle ("vehicle 2: mission upload
timed out", "vehicle 2 rejected the mission upload: ..."), and so do the lines
that report them; these helpers keep the name from being said twice.
"""

from __future__ import annotations

import re

__all__ = ["about_vehicle", "error_text", "without_vehicle"]


def _named(sysid: int) -> re.Pattern[str]:
    return re.compile(rf"^vehicle {int(sysid)}(?!\d)(:\s*|\s+|$)")


def about_vehicle(sysid: int, text: str) -> str:
    """`text` starting with "vehicle `sysid`", prefixed with "vehicle N: " if it did not.

    Examples
    --------
    >>> about_vehicle(2, "vehicle 2: mission upload timed out")
    'vehicle 2: mission upload timed out'
    >>> about_vehicle(2, "mission upload timed out")
    'vehicle 2: mission upload timed out'
    """
    return text if _named(sysid).match(text) else f"vehicle {sysid}: {text}"


def without_vehicle(sysid: int, text: str) -> str:
    """`text` without a leading "vehicle `sysid`" (for a line already naming it).

    Examples
    --------
    >>> without_vehicle(2, "vehicle 2 rejected the mission upload: DENIED")
    'rejected the mission upload: DENIED'
    >>> without_vehicle(2, "vehicle 12: lost")
    'vehicle 12: lost'
    """
    return _named(sysid).sub("", text, count=1) or text


def error_text(sysid: int, exc: BaseException) -> str:
    """An exception in a line that names vehicle `sysid` already: "Type: message"."""
    return f"{type(exc).__name__}: {without_vehicle(sysid, str(exc))}"
