"""The ``mrta`` command line.

Each subcommand lives in the module of the concept it serves and registers itself
through ``add_parser(subparsers)``; this module only assembles them and turns the
errors a user can cause into one line and a non-zero exit.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

# Only these at module level: the `mrta` script imports this module before
# main() runs, and a Ctrl-C during an import up here would be a traceback. The
# rest is imported inside main's try (see there).

# Modules that provide subcommands (each has ``add_parser(subparsers)``), in the
# order `mrta --help` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "mission.cli",
    "sim_stub.cli",
    "uav_bridge.commands",
    "uav_bridge.live_cli",
    "uav_bridge.agent_cli",
    "uav_bridge.journal_cli",
)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dec-mrta")
    except PackageNotFoundError:
        return "0+unknown"


def build_parser():
    """The ``mrta`` parser with every subcommand (an ``argparse.ArgumentParser``)."""
    import argparse
    import importlib

    parser = argparse.ArgumentParser(
        prog="mrta",
        description=(
            "Decentralized task allocation (Dec-MRTA) for UAV swarms in disaster response: "
            "allocate, simulate, and fly missions over MAVLink."
        ),
        epilog="Run 'mrta COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"mrta {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def _settle_interrupt() -> None:
    """After Ctrl-C was handled, a second one ends the process at once, quietly
    (the default action), instead of a traceback from wherever the exit is."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_DFL)


def _from_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was raised because of a Ctrl-C: an extension module whose
    initialisation is interrupted (scipy's HiGHS, for one) re-raises the
    KeyboardInterrupt as ``ImportError: initialization failed`` chained to it."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


class _CtrlC:
    """Whether a Ctrl-C (SIGINT) came during :func:`main`, even when its
    KeyboardInterrupt never reached a handler: CPython drops an exception raised
    inside a weakref callback (importlib's module-lock clean-up, seen here during
    the subcommands' imports) and a library may take one for a failed optional
    import. The command then ran to its end and exited 0, as if no Ctrl-C came.

    Python's own handler is replaced only while main() runs, and only when it is
    the one in place (in the main thread): a caller's handler is left alone.
    """

    def __init__(self) -> None:
        self.seen = False
        self._previous = None

    def _handler(self, signum, frame) -> None:
        self.seen = True
        raise KeyboardInterrupt

    def __enter__(self) -> _CtrlC:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        import signal

        # After an interruption _settle_interrupt() may have put the default action
        # in place (a second Ctrl-C ends the process): that one stays.
        if self._previous is not None and signal.getsignal(signal.SIGINT) == self._handler:
            signal.signal(signal.SIGINT, self._previous)


def _interrupted() -> int:
    _settle_interrupt()
    print("mrta: interrupted", file=sys.stderr)
    return 130


def main(argv: Sequence[str] | None = None) -> int:
    with _CtrlC() as ctrl_c:
        return _main(argv, ctrl_c)


def _main(argv: Sequence[str] | None, ctrl_c: _CtrlC) -> int:
    args = None
    try:
        # Inside the try: the subcommands import numpy, scipy, pymavlink... and a
        # Ctrl-C during that is an interruption like any other, not a traceback.
        from mission.argtypes import join_negative_values

        parser = build_parser()
        # "--depot -35.36,149.16" as well as "--depot=-35.36,149.16" (see there).
        args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
        if ctrl_c.seen:  # during the imports, and dropped on its way
            return _interrupted()
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        code = int(args.func(args) or 0)
        # A command that handles Ctrl-C itself (run, demo) exits 130 after it; one
        # that exits 0 after a Ctrl-C never saw it.
        return _interrupted() if ctrl_c.seen and code == 0 else code
    except KeyboardInterrupt:
        return _interrupted()
    except BrokenPipeError:
        # The reader (``| head``) has gone: it had what it wanted. Silence the flush at exit.
        sys.stdout = open(os.devnull, "w")
        return 0
    except ImportError as exc:
        if _from_interrupt(exc):
            return _interrupted()
        raise
    except (ValueError, OSError, TimeoutError) as exc:
        # Bad input, unreachable vehicles, missing files: one line, no traceback.
        command = f"mrta {args.command}" if args is not None else "mrta"
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
