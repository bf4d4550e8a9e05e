"""Argument types of the ``mrta`` command line: parse one option, or say why not.

Each raises :class:`argparse.ArgumentTypeError`, which argparse turns into a
one-line usage error naming the option.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Sequence

__all__ = [
    "float_list",
    "int_list",
    "join_negative_values",
    "key_value",
    "lat_lon",
    "non_negative",
    "positive",
    "positive_int",
    "seed",
]

#: Seeds numpy and random both take: 0 .. 2**32 - 1.
MAX_SEED = 2**32 - 1


def seed(text: str) -> int:
    """A seed of random choices: a whole number from 0 to 2**32 - 1."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a seed: a whole number from 0 to {MAX_SEED}"
        )
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text} must be a number >= 0")
    return value


def positive(text: str) -> float:
    value = non_negative(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text} must be positive")
    return value


def lat_lon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON (decimal degrees)") from None
    return lat, lon


# A comma-separated list whose first item is a negative number: "-35.36,149.16"
# (or meant to be: "-35.36,east" then gets the option's own error, not argparse's
# "expected one argument").
_NEGATIVE_LIST = re.compile(r"^-\.?\d.*,")
_OPTION = re.compile(r"^--?[A-Za-z][-\w]*$")


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--depot -35.36,149.16`` -> ``--depot=-35.36,149.16``, for argparse.

    argparse takes a word after an option for its value only when it does not
    start with ``-``, or looks like one negative number ("-35.36"). A southern
    latitude or a western longitude first in LAT,LON does neither, so argparse
    reads it as an unknown option ("expected one argument"); the documented way
    around is the ``--option=value`` form. This does that for the user: an
    option word (``--name`` or ``-x``, without ``=``) followed by a
    comma-separated list starting with a negative number is joined with ``=``
    (single negative numbers argparse reads by itself). Nothing after ``--`` is
    touched.

    Examples
    --------
    >>> join_negative_values(["run", "--depot", "-35.36,149.16", "--seed", "-1"])
    ['run', '--depot=-35.36,149.16', '--seed', '-1']
    """
    out: list[str] = []
    words = list(argv)
    k = 0
    while k < len(words):
        word = words[k]
        if word == "--":
            out += words[k:]
            break
        nxt = words[k + 1] if k + 1 < len(words) else None
        if nxt is not None and _OPTION.match(word) and _NEGATIVE_LIST.match(nxt):
            out.append(f"{word}={nxt}")
            k += 2
            continue
        out.append(word)
        k += 1
    return out


def key_value(text: str) -> tuple[str, object]:
    """KEY=VALUE, the value read as JSON when it is JSON (numbers, true, null), and
    ``inf`` as infinity (which JSON spells Infinity: options take it for "never")."""
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE")
    if value.strip().lower() in ("inf", "+inf"):
        return key, float("inf")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _number_list(text: str, kind: type, what: str, low: float) -> list:
    try:
        values = [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of {what}"
        ) from None
    if not values or min(values) < low:
        raise argparse.ArgumentTypeError(f"{text!r}: give {what} >= {low:g}")
    return values


def int_list(text: str) -> list[int]:
    """Comma-separated whole numbers >= 1."""
    return _number_list(text, int, "whole numbers", 1)


def float_list(text: str) -> list[float]:
    """Comma-separated numbers >= 0."""
    return _number_list(text, float, "numbers", 0)
