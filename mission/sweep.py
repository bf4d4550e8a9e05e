"""Run the simulated missions of an experiment in parallel.

A sweep is a list of :class:`Case` (one simulated mission each: scenario, method,
robots, seed, latency). :func:`run_cases` runs them in this process
(``workers=1``), over a local process pool (``workers=N``) or on an existing Dask
distributed cluster (``scheduler="tcp://HOST:PORT"``), and gives back one
:class:`Outcome` per case, in the order of the cases whatever order they finish
in. Each case is deterministic on its own (its seed, its scenario), so the
metrics are the same however the cases are spread; only the timing columns
(:data:`TIMING_COLUMNS`) differ.

A case that raises does not stop the sweep: its :class:`Outcome` carries the
error, and the others still run.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import socket
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from numbers import Integral
from typing import Any

from .domain import Scenario
from .simulator import simulate

__all__ = [
    "TIMING_COLUMNS",
    "Case",
    "CasesFailed",
    "Outcome",
    "SweepInterrupted",
    "default_workers",
    "run_cases",
    "scheduler_address",
]

#: Columns measured with a clock: the only ones that differ between two runs of a case.
TIMING_COLUMNS = (
    "decision_time_ms_median",
    "compute_time_s_per_robot",
    "compute_time_s_total",
    "wall_time_s",
)

Progress = Callable[[float, str], None]

_ADDRESS = re.compile(r"^(tcp|tls|ucx|inproc)://[^\s/:]+(:\d{1,5})?/?$")


@dataclass(frozen=True)
class Case:
    """One simulated mission of a sweep.

    `scenario` is a key of the scenarios given to :func:`run_cases`; the other
    fields are :func:`mission.simulator.simulate`'s options.
    """

    scenario: str
    method: str
    robots: int
    seed: int = 0
    latency: float = 0.0
    time_step: float | None = None

    def describe(self) -> str:
        """``dec robots=20 seed=0 latency=0 scenario=...``: enough to run the case again."""
        step = "" if self.time_step is None else f" time_step={self.time_step:g}"
        return (
            f"{self.method} robots={self.robots} seed={self.seed} "
            f"latency={self.latency:g}{step} scenario={self.scenario!r}"
        )


@dataclass(frozen=True)
class Outcome:
    """What one case gave: the metrics (``Result.to_dict(routes=False)``) or the error."""

    case: Case
    metrics: dict[str, Any] | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


class CasesFailed(RuntimeError):
    """Some cases of a sweep failed; the others' results were written.

    Attributes
    ----------
    failures : list of Outcome
        The failed cases, with their parameters and errors.
    files : list of Path
        What was written all the same.
    """

    def __init__(self, failures: Sequence[Outcome], files: Sequence[Any], total: int) -> None:
        self.failures, self.files, self.total = list(failures), list(files), total
        first = self.failures[0]
        more = f" (and {len(self.failures) - 1} more)" if len(self.failures) > 1 else ""
        super().__init__(
            f"{len(self.failures)} of {total} cases failed; first: case "
            f"{first.case.describe()}: {first.error}{more}"
        )


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep; `outcomes` holds the cases finished by then, in case order."""

    def __init__(self, outcomes: Sequence[Outcome], total: int) -> None:
        self.outcomes, self.total = list(outcomes), total
        self.files: list[Any] = []  # what the caller wrote of them
        super().__init__(f"interrupted after {len(self.outcomes)} of {total} cases")


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def scheduler_address(text: str) -> str:
    """Check a Dask scheduler address (``tcp://HOST:PORT``) early, with one clear message."""
    text = text.strip()
    if not _ADDRESS.match(text):
        raise ValueError(
            f"--scheduler {text!r} is not a Dask scheduler address like tcp://127.0.0.1:8786"
        )
    return text


# ---------------------------------------------------------------- one case
# A worker process keeps the scenarios it was given once, not once per case.
_WORKER_SCENARIOS: Mapping[str, Scenario] = {}


def _keep_scenarios(scenarios: Mapping[str, Scenario]) -> None:
    global _WORKER_SCENARIOS
    _WORKER_SCENARIOS = scenarios


def _run_case(case: Case, scenarios: Mapping[str, Scenario] | None = None) -> Outcome:
    sc = (scenarios if scenarios is not None else _WORKER_SCENARIOS)[case.scenario]
    try:
        res = simulate(
            sc,
            case.method,
            robots=case.robots,
            seed=case.seed,
            latency=case.latency,
            time_step=case.time_step,
        )
    except Exception as exc:  # the sweep goes on; the error is reported with the case
        return Outcome(case, error=_error_text(exc))
    return Outcome(case, metrics=res.to_dict(routes=False))


def _error_text(exc: BaseException) -> str:
    text = " ".join(str(exc).split())  # one line, whatever the message
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# ---------------------------------------------------------------- executors
def _in_process(scenarios, cases) -> Iterator[tuple[int, Outcome]]:
    for i, case in enumerate(cases):
        yield i, _run_case(case, scenarios)


def _only_thread() -> bool:
    return threading.active_count() == 1


def _pool_context():
    methods = multiprocessing.get_all_start_methods()
    # fork starts a worker at once (0.6 s sooner than a forkserver here), but only a
    # process with no other thread is safe to fork: a thread's lock (the bridge's, a
    # test runner's, a Dask client's) would be copied held. Otherwise a forkserver
    # that has the simulator imported already; spawn where neither exists.
    if "fork" in methods and _only_thread():
        return multiprocessing.get_context("fork")
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["mission.sweep"])
        return ctx
    return multiprocessing.get_context("spawn")


def _pool(ctx, scenarios, workers: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_keep_scenarios,
        initargs=(dict(scenarios),),
    )


def _process_pool(scenarios, cases, workers: int) -> Iterator[tuple[int, Outcome]]:
    ctx = _pool_context()
    broken: list[int] = []
    with _pool(ctx, scenarios, workers) as pool:
        pending = {pool.submit(_run_case, cases[i]): i for i in _largest_first(cases)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    exc = fut.exception()
                    if isinstance(exc, KeyboardInterrupt):
                        # Ctrl-C reached a worker (same process group) before this process
                        raise KeyboardInterrupt
                    if isinstance(exc, BrokenProcessPool):
                        broken.append(i)
                    elif exc is not None:  # could not be sent or sent back
                        yield i, Outcome(cases[i], error=_error_text(exc))
                    else:
                        yield i, fut.result()
        finally:
            for fut in pending:
                fut.cancel()
    # A worker died (killed, out of memory, a crash in C): the pool takes every case
    # not yet finished down with it, and which one killed it is unknown. Each of them
    # runs again alone, so only a case that kills its own process fails.
    for i in sorted(broken):
        with _pool(ctx, scenarios, 1) as alone:
            fut = alone.submit(_run_case, cases[i])
            try:
                yield i, fut.result()
            except BrokenProcessPool:
                yield i, Outcome(cases[i], error=_DIED)
            except Exception as exc:
                yield i, Outcome(cases[i], error=_error_text(exc))


_DIED = "the worker process running it died (killed, out of memory or crashed)"


def _ready() -> bool:
    # run on each Dask worker: getting here means it could unpickle (import) this module
    return True


def _check_workers(client, address: str, timeout: float) -> None:
    # a scheduler without workers would hold the cases for ever; a worker that cannot
    # import mission would fail every case with the same error: say it once, up front
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise TimeoutError(
            f"the Dask scheduler at {address} has no workers (waited {timeout:g} s)"
        ) from None
    for worker, answer in sorted(client.run(_ready, on_error="return").items()):
        if answer is not True:
            raise ValueError(
                f"Dask worker {worker} cannot run the missions ({_error_text(answer)}); "
                "install dec-mrta (or put it on PYTHONPATH) where the workers run"
            )


def _largest_first(cases: Sequence[Case]) -> list[int]:
    # The largest swarms take longest: started first, they do not end the sweep on one
    # busy worker while the others idle. Only the order of starting changes, no result.
    return sorted(range(len(cases)), key=lambda i: (-cases[i].robots, i))


def _knock(address: str, timeout: float) -> None:
    # Dask retries a refused connection until its timeout: a port with nobody on it
    # is known at once
    scheme, _, rest = address.partition("://")
    host, _, port = rest.rstrip("/").rpartition(":")
    if scheme != "tcp" or not port:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OSError(f"no Dask scheduler at {address}: {reason}") from None


def _dask(scenarios, cases, address: str, timeout: float) -> Iterator[tuple[int, Outcome]]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError(
            '--scheduler needs Dask distributed: pip install "dask[distributed]"'
        ) from None
    _knock(address, timeout)
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise OSError(f"no Dask scheduler at {address}: {_error_text(exc)}") from None
    with client:
        _check_workers(client, address, timeout)
        # sent once to every worker, not once per case
        (shared,) = client.scatter([dict(scenarios)], broadcast=True, hash=False)
        order = _largest_first(cases)
        futures = [client.submit(_run_case, cases[i], shared, pure=False) for i in order]
        index = {f.key: i for f, i in zip(futures, order, strict=True)}
        try:
            for fut in as_completed(futures, loop=client.loop):
                i = index[fut.key]
                try:
                    outcome = fut.result()
                except Exception as exc:  # a worker lost (KilledWorker), a case cancelled
                    outcome = Outcome(cases[i], error=_error_text(exc))
                yield i, outcome
        finally:
            client.cancel([f for f in futures if not f.done()])


def run_cases(
    scenarios: Mapping[str, Scenario],
    cases: Sequence[Case],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Progress | None = None,
    timeout: float = 10.0,
) -> list[Outcome]:
    """Run every case, in parallel, and give back their outcomes in case order.

    Parameters
    ----------
    scenarios : mapping of str to Scenario
        The scenarios the cases name.
    cases : sequence of Case
    workers : int, optional
        Processes on this machine (default: every core; 1 runs in this process).
        Ignored with `scheduler`.
    scheduler : str, optional
        Address of a running Dask distributed scheduler (``tcp://HOST:PORT``): the
        cases run on its workers, which must be able to import ``mission``.
    progress : callable, optional
        ``progress(fraction, note)``, called as each case finishes.
    timeout : float
        Seconds to wait for the scheduler to answer, and for it to have a worker.

    Returns
    -------
    list of Outcome
        ``outcomes[k]`` is the outcome of ``cases[k]``.

    Raises
    ------
    ValueError
        On a bad `workers` or `scheduler`, or a case naming an unknown scenario.
    OSError
        If the scheduler cannot be reached.
    TimeoutError
        If it has no worker.
    SweepInterrupted
        On Ctrl-C (a KeyboardInterrupt), with the outcomes of the cases finished.
    """
    cases = list(cases)
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, Integral) or workers < 1
    ):
        raise ValueError(f"workers is {workers!r}; it must be a whole number >= 1")
    missing = sorted({c.scenario for c in cases} - set(scenarios))
    if missing:
        raise ValueError(f"cases name unknown scenarios: {', '.join(map(repr, missing))}")
    if scheduler is not None:
        runs = _dask(scenarios, cases, scheduler_address(scheduler), timeout)
    else:
        n = min(default_workers() if workers is None else int(workers), len(cases))
        runs = _in_process(scenarios, cases) if n <= 1 else _process_pool(scenarios, cases, n)
    outcomes: list[Outcome | None] = [None] * len(cases)
    try:
        if progress and cases:
            progress(0.0, f"{len(cases)} cases")
        for done, (i, outcome) in enumerate(runs, 1):
            outcomes[i] = outcome
            if progress:
                c = outcome.case
                failed = "" if outcome.ok else " FAILED"
                progress(done / len(cases), f"{c.method} m={c.robots} L={c.latency:g}{failed}")
    except KeyboardInterrupt:
        # what finished is kept: the caller writes it before giving up
        raise SweepInterrupted([o for o in outcomes if o is not None], len(cases)) from None
    if progress:
        progress(1.0, "done")
    return outcomes  # type: ignore[return-value]
