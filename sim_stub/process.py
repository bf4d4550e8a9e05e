"""A :class:`~sim_stub.swarm.Swarm` in a process of its own.

Real vehicles do not run on the ground station's CPU. Stubs in the ground
station's process do: at 100 vehicles, the swarm's thread (flight, telemetry
packed by pymavlink) held most of the interpreter lock that the agents need for
their decisions and uploads, and a decision waited seconds for its mission's
ACK. In a child process the stubs have an interpreter of their own, and the
link between them and the bridge is what it is for real vehicles: UDP on
127.0.0.1.

The child is started with ``spawn`` (a fork of a process that runs threads can
inherit a lock held by one of them), and is told what to do over a pipe: the
few calls that a caller of an in-process swarm makes after the start.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from .vehicle import VehicleState

__all__ = ["SwarmProcess"]

#: Wall seconds allowed for the child to start (imports, sockets bound).
START_TIMEOUT_S = 60.0


def _serve(conn: Connection, n: int, kwargs: dict[str, Any], cpu: int | None) -> None:
    """The child: build the swarm, report its endpoints, then answer calls."""
    # Ctrl-C reaches the whole process group: the parent decides what it means
    # (vehicles sent home, the summary written) and then stops us over the pipe.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if cpu is not None:
        # Before the swarm's thread starts, which takes this thread's affinity.
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(0, {cpu})
    from .swarm import Swarm

    try:
        swarm = Swarm(n, **kwargs)
    except Exception as exc:  # bad arguments: raised in the parent
        conn.send(("error", exc))
        return
    calls: dict[str, Callable[..., Any]] = {
        "states": swarm.states,
        "refuse_uploads": lambda sysid: swarm.vehicle(sysid).refuse_uploads(),
        "go_silent": lambda sysid, after_s, back_after_s: swarm.vehicle(sysid).go_silent(
            after_s, back_after_s=back_after_s
        ),
    }
    with swarm:
        conn.send(("ok", (swarm.endpoints, swarm.mavsdk_endpoints)))
        while True:
            try:
                name, args = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone: so are we
            if name == "stop":
                break
            try:
                conn.send(("ok", calls[name](*args)))
            except Exception as exc:
                conn.send(("error", exc))
    conn.send(("ok", None))


class SwarmProcess:
    """:class:`~sim_stub.swarm.Swarm` ``(n, **kwargs)`` run in a child process.

    Use it as a context manager, as the swarm itself; the child ends with the
    ``with`` block (or with this process). Errors in the swarm's arguments are
    raised by ``__enter__``, as the swarm raises them. With `cpu`, the child runs
    on that core alone (where the system allows).
    """

    def __init__(self, n: int = 1, *, cpu: int | None = None, **kwargs: Any) -> None:
        self.n = n
        self.cpu = cpu
        self._kwargs = kwargs
        self._conn: Connection | None = None
        self._proc: mp.process.BaseProcess | None = None
        self._endpoints: list[tuple[int, str]] = []
        self._mavsdk: list[tuple[int, str]] = []

    def __enter__(self) -> SwarmProcess:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, self.n, self._kwargs, self.cpu),
            name="sim-stub-swarm",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._conn = parent
        try:
            self._endpoints, self._mavsdk = self._answer(START_TIMEOUT_S, "start")
        except BaseException:
            self._end()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._conn is not None:
            try:
                self._conn.send(("stop", ()))
                self._answer(10.0, "stop")
            except (OSError, EOFError, RuntimeError):
                pass
        self._end()

    def _end(self) -> None:
        if self._proc is not None:
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
        if self._conn is not None:
            self._conn.close()
        self._proc = self._conn = None

    def _answer(self, timeout_s: float, what: str) -> Any:
        assert self._conn is not None
        if not self._conn.poll(timeout_s):
            raise RuntimeError(f"stub swarm process: no answer to {what} in {timeout_s:g} s")
        try:
            kind, value = self._conn.recv()
        except EOFError:
            code = None if self._proc is None else self._proc.exitcode
            raise RuntimeError(
                f"stub swarm process ended during {what} (exit code {code})"
            ) from None
        if kind == "error":
            raise value
        return value

    def _call(self, name: str, *args: Any) -> Any:
        if self._conn is None:
            raise RuntimeError("stub swarm process is not running (use it in a with block)")
        self._conn.send((name, args))
        return self._answer(30.0, name)

    @property
    def pid(self) -> int | None:
        """The child's process id (None outside the with block)."""
        return None if self._proc is None else self._proc.pid

    @property
    def endpoints(self) -> list[tuple[int, str]]:
        """(sysid, ``"udpin:127.0.0.1:PORT"``) per vehicle, as :attr:`Swarm.endpoints`."""
        return list(self._endpoints)

    @property
    def mavsdk_endpoints(self) -> list[tuple[int, str]]:
        """(sysid, ``"udpin://127.0.0.1:PORT"``) per vehicle, for MAVSDK."""
        return list(self._mavsdk)

    def states(self) -> list[VehicleState]:
        """:meth:`Swarm.states`, from the child."""
        return self._call("states")

    def refuse_uploads(self, sysid: int) -> None:
        """``swarm.vehicle(sysid).refuse_uploads()`` in the child."""
        self._call("refuse_uploads", sysid)

    def go_silent(
        self, sysid: int, after_s: float | None = None, *, back_after_s: float | None = None
    ) -> None:
        """``swarm.vehicle(sysid).go_silent(after_s, back_after_s=...)`` in the child."""
        self._call("go_silent", sysid, after_s, back_after_s)
