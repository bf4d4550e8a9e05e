"""What every ``mrta`` subcommand does the same way: help defaults and seeds.

Every --help writes its defaults one way, "(default: X)": the walk covers every
option of every subcommand (and sub-subcommand), so a new option written
another way ("(5)", "(default 5)", "; default 5") fails here. Every --seed
refuses what numpy cannot take with a usage error naming the option.
"""

from __future__ import annotations

import argparse
import re

import pytest

from uav_bridge.cli import build_parser


def _options(parser: argparse.ArgumentParser, name: str = "mrta"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, p in action.choices.items():
                yield from _options(p, f"{name} {sub}")
        elif action.help not in (None, argparse.SUPPRESS) and not isinstance(
            action, argparse._HelpAction | argparse._VersionAction
        ):
            yield name, action


def _shown(default) -> str | None:
    """How a default reads in the help, or None if it is not shown by value."""
    if isinstance(default, bool) or default is None or default == []:
        return None
    if isinstance(default, int | float):
        return f"{default:g}"
    if isinstance(default, str):
        return default
    return None


OPTIONS = list(_options(build_parser()))


def test_the_walk_sees_every_subcommand():
    names = {name for name, _ in OPTIONS}
    for sub in (
        "simulate",
        "allocate",
        "experiment",
        "stub",
        "run",
        "demo",
        "upload",
        "status",
        "agent",
        "watch",
    ):
        assert f"mrta {sub}" in names


@pytest.mark.parametrize(
    "name, action", OPTIONS, ids=[f"{n} {(a.option_strings or [a.dest])[-1]}" for n, a in OPTIONS]
)
def test_every_default_reads_default_colon_value_at_the_end(name, action):
    text = " ".join(action.help.split())
    # Any other way of writing a default: "(default 5)", "; default 5", "(5)" alone.
    assert not re.search(r"\bdefault [^:]|\bdefault$", text.replace("(default: ", "")), text
    shown = _shown(action.default)
    if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
        assert "default" not in text, text
        return
    if shown is not None:
        assert re.search(r"\(default: [^()]*\)$", text), text
        value = text[text.rindex("(default: ") + len("(default: ") : -1]
        assert value.startswith(shown) or shown.replace(".", ",") in value, (shown, text)
        assert not text[: text.rindex("(default: ")].rstrip().endswith(f"({shown})"), text
    else:
        assert text.count("(default: ") <= 1 and not re.search(r"\((\d+(\.\d+)?)\)$", text), text


# What else each subcommand with a --seed needs to parse.
_REQUIRED = {
    "simulate": ["--generate", "3", "--robots", "1"],
    "allocate": [],
    "run": ["--connect", "udpin:127.0.0.1:14550", "--tasks", "t.csv"],
    "agent": ["--connect", "udpin:127.0.0.1:14550"],
    "demo": [],
    "stub": ["--duration", "0"],
}


def test_every_seed_option_is_walked():
    with_seed = {name.split()[1] for name, a in OPTIONS if "--seed" in a.option_strings}
    assert with_seed == set(_REQUIRED)


@pytest.mark.parametrize("command", sorted(_REQUIRED))
@pytest.mark.parametrize("value", ["-1", "4294967296", "x"])
def test_a_bad_seed_is_a_usage_error_naming_the_option(command, value, capsys):
    from uav_bridge.cli import main

    with pytest.raises(SystemExit) as exc:
        main([command, *_REQUIRED[command], "--seed", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"mrta {command}: error: argument --seed: {value!r} is not a seed")
    assert not any("Traceback" in x for x in err)
