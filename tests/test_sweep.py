"""Experiments in parallel: a process pool, a Dask LocalCluster, and a Dask scheduler with
two workers started as their own processes, all on 127.0.0.1.

The same small sweep everywhere: the CSV must be the same byte for byte once the
timing columns are blanked, a failed case must keep its row (with its parameters and
the error) while the others complete, and the progress bar must be fed by finished
cases.
"""

from __future__ import annotations

import csv
import io
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from mission import sweep as sweep_mod
from mission.experiments import COLUMNS, scalability
from mission.generator import generate
from mission.sweep import TIMING_COLUMNS, Case, CasesFailed, SweepInterrupted, run_cases
from uav_bridge.cli import main

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = [1, 2, 4]
PNG = b"\x89PNG\r\n\x1a\n"


def _untimed(path: Path) -> str:
    """The CSV text with the clock-measured columns blanked (everything else compared)."""
    rows = list(csv.DictReader(path.open(newline="")))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS)
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if k in TIMING_COLUMNS else v) for k, v in r.items()})
    return buf.getvalue()


def _metrics(outcomes):
    return [
        {k: v for k, v in o.metrics.items() if k not in TIMING_COLUMNS} if o.ok else o.error
        for o in outcomes
    ]


@pytest.fixture(scope="module")
def sequential(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("seq")
    scalability(out, generated=True, robots=ROBOTS, workers=1)
    return _untimed(out / "scalability.csv")


@pytest.fixture(scope="module")
def small():
    sc = generate(120, 5)
    cases = [
        Case(sc.name, m, r, seed) for r in (1, 3, 6) for m in ("dec", "rnd") for seed in (0, 1)
    ]
    return {sc.name: sc}, cases


# ---------------------------------------------------------------- on this machine
@pytest.mark.parametrize("threads", [1, 2], ids=["fork", "forkserver"])
def test_a_process_pool_gives_the_sequential_csv(tmp_path, sequential, monkeypatch, threads):
    # a process with other threads is not forked: its workers come from a forkserver
    monkeypatch.setattr(sweep_mod, "_only_thread", lambda: threads == 1)
    scalability(tmp_path, generated=True, robots=ROBOTS, workers=2)
    text = _untimed(tmp_path / "scalability.csv")
    assert text == sequential
    # the timing columns were really filled, by the workers
    rows = list(csv.DictReader((tmp_path / "scalability.csv").open()))
    assert all(float(r["wall_time_s"]) > 0 for r in rows)
    assert (tmp_path / "scalability.png").read_bytes()[:8] == PNG


def test_each_case_is_the_same_whatever_the_order_and_progress_counts_finished_cases(small):
    scenarios, cases = small
    seen = []
    forward = run_cases(scenarios, cases, workers=2, progress=lambda f, note: seen.append(f))
    backward = run_cases(scenarios, cases[::-1], workers=1)
    assert [o.case for o in forward] == cases  # case order, whatever finished first
    assert _metrics(forward) == _metrics(backward)[::-1]
    # seeds of the random method matter: the cases are really different missions
    rnd = [o.metrics["total_distance_km"] for o in forward if o.case.method == "rnd"]
    assert len(set(rnd)) > 1
    # 0 at the start, then one step per finished case, then "done"
    assert seen[0] == 0.0 and seen[-1] == 1.0
    steps = seen[1:-1]
    assert steps == [k / len(cases) for k in range(1, len(cases) + 1)]


def test_a_failed_case_keeps_its_row_and_the_sweep_completes(tmp_path):
    with pytest.raises(CasesFailed) as info:
        scalability(tmp_path, generated=True, robots=[1, 0, 2], methods=["dec"], workers=2)
    rows = list(csv.DictReader((tmp_path / "scalability.csv").open()))
    assert [r["robots"] for r in rows] == ["1", "0", "2"]
    bad = rows[1]
    assert (bad["method"], bad["seed"], bad["tasks"], bad["completion_rate"]) == (
        "dec",
        "0",
        "1000",
        "",
    )
    assert bad["error"] == "ValueError: robots is 0; it must be a whole number >= 1"
    assert all(r["error"] == "" and float(r["completion_rate"]) > 0 for r in (rows[0], rows[2]))
    exc = info.value
    assert [o.case.robots for o in exc.failures] == [0] and exc.total == 3
    assert [p.name for p in exc.files] == ["scalability.csv", "scalability.png"]
    assert "case dec robots=0 seed=0" in str(exc)


def test_a_worker_that_dies_fails_its_case_only(small, monkeypatch):
    scenarios, cases = small
    cases = cases[:6]  # dec and rnd, one and three robots
    # os._exit in the worker breaks the pool and every case still in it: those run
    # again one by one, and only the case that kills its own process fails
    monkeypatch.setattr(sweep_mod, "_run_case", _die_on_rnd)
    outcomes = run_cases(scenarios, cases, workers=2)
    assert [o.case for o in outcomes] == cases
    for o in outcomes:
        if o.case.method == "rnd":
            assert o.error.startswith("the worker process running it died (killed")
        else:
            assert o.ok and o.metrics == {"robots": o.case.robots}


def _die_on_rnd(case, scenarios=None):
    if case.method == "rnd":
        os._exit(3)
    return sweep_mod.Outcome(case, metrics={"robots": case.robots})


def test_the_command_names_a_failed_case_and_exits_non_zero(tmp_path, capsys, monkeypatch):
    real = sweep_mod.simulate

    def simulate(sc, method, *, robots, **kw):
        if robots == 2:
            raise RuntimeError("injected failure\nover two lines")
        return real(sc, method, robots=robots, **kw)

    monkeypatch.setattr(sweep_mod, "simulate", simulate)  # in this process: --workers 1
    argv = ["experiment", "scalability", "--generate", "--robots", "1,2", "--methods", "dec"]
    assert main([*argv, "--workers", "1", "--out", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    assert out.split() == [str(tmp_path / "scalability.csv"), str(tmp_path / "scalability.png")]
    lines = [ln for ln in err.splitlines() if ln.startswith("mrta experiment:")]
    assert lines[0] == (
        "mrta experiment: error: case dec robots=2 seed=0 latency=0 scenario="
        f"{_scenario_name()!r} failed: RuntimeError: injected failure over two lines"
    )
    assert lines[1].startswith("mrta experiment: 1 of 2 cases failed")
    assert "Traceback" not in err and "100%" in err
    # many failures: the first ten named, all of them in the CSV
    monkeypatch.setattr(sweep_mod, "simulate", lambda *a, **k: 1 / 0)
    robots = ",".join(map(str, range(1, 13)))
    argv = ["experiment", "latency", "--generate", "--robots", robots, "--latencies", "0"]
    argv += ["--methods", "dec"]
    assert main([*argv, "--workers", "1", "--out", str(tmp_path)]) == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("mrta experiment")]
    assert len(lines) == 11 and lines[0].endswith("failed: ZeroDivisionError: division by zero")
    assert lines[-1].startswith("mrta experiment: 12 of 12 cases failed")
    assert len(list(csv.DictReader((tmp_path / "latency.csv").open()))) == 12


def _scenario_name() -> str:
    return generate(1000, 0).name


def test_ctrl_c_keeps_the_cases_finished(tmp_path, capsys, monkeypatch):
    def progress(fraction, note):
        if fraction >= 2 / 3:  # Ctrl-C as the second of three cases finishes
            raise KeyboardInterrupt

    with pytest.raises(SweepInterrupted) as info:
        scalability(
            tmp_path,
            generated=True,
            robots=[1, 2, 3],
            methods=["dec"],
            progress=progress,
            workers=1,
        )
    assert len(info.value.outcomes) == 2 and info.value.total == 3
    rows = list(csv.DictReader((tmp_path / "scalability.csv").open()))
    assert [r["robots"] for r in rows] == ["1", "2"] and all(not r["error"] for r in rows)
    # the command: what was written, then the usual interruption
    monkeypatch.setattr(
        "mission.experiment_cli.ProgressBar.update", lambda self, f, n="": progress(f, n)
    )
    argv = ["experiment", "scalability", "--generate", "--robots", "1,2,3", "--methods", "dec"]
    assert main([*argv, "--workers", "2", "--out", str(tmp_path / "cli")]) == 130
    err = capsys.readouterr().err.splitlines()
    assert err[-2] == (
        f"mrta experiment: 2 of 3 cases finished, written to {tmp_path / 'cli' / 'scalability.csv'}"
    )
    assert err[-1] == "mrta: interrupted"
    rows = list(csv.DictReader((tmp_path / "cli" / "scalability.csv").open()))
    robots = [int(r["robots"]) for r in rows]
    assert len(robots) == 2 and robots == sorted(robots)  # in case order


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--workers", "0"], "--workers: 0 must be at least 1"),
        (["--scheduler", "127.0.0.1:8786"], "is not a Dask scheduler address"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "not allowed with"),
    ],
)
def test_bad_parallel_options(tmp_path, capsys, extra, message):
    with pytest.raises(SystemExit) as info:
        main(["experiment", "scalability", "--robots", "1", "--out", str(tmp_path), *extra])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())  # refused before anything ran


def test_no_scheduler_there_is_one_clear_error(small):
    scenarios, cases = small
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(OSError, match=rf"^no Dask scheduler at {address}: Connection refused$"):
        run_cases(scenarios, cases[:1], scheduler=address)
    assert time.monotonic() - t0 < 2  # not Dask's 10 s of retries
    with pytest.raises(ValueError, match="workers is 0"):
        run_cases(scenarios, cases, workers=0)
    with pytest.raises(ValueError, match="unknown scenarios: 'elsewhere'"):
        run_cases(scenarios, [Case("elsewhere", "dec", 1)], workers=1)


# ---------------------------------------------------------------- on Dask
distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def local_cluster():
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        # without an address the scheduler's HTTP routes (served even with no dashboard)
        # would take port 8787, shared with whoever else runs a scheduler here
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
    ) as cluster:
        yield cluster


def _listening(pids) -> set[str]:
    """The addresses the processes listen on (TCP)."""
    import psutil

    found = set()
    for pid in pids:
        for c in psutil.Process(pid).net_connections(kind="tcp"):
            if c.status == psutil.CONN_LISTEN:
                found.add(c.laddr.ip)
    return found


def test_a_local_cluster_gives_the_sequential_csv(tmp_path, sequential, local_cluster):
    import psutil

    address = local_cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    assert local_cluster.scheduler.http_server.address == "127.0.0.1"
    assert _listening(p.pid for p in psutil.Process().children(recursive=True)) == {"127.0.0.1"}
    scalability(tmp_path, generated=True, robots=ROBOTS, scheduler=address)
    assert _untimed(tmp_path / "scalability.csv") == sequential


@dataclass(frozen=True)
class _KillerCase(Case):
    """A case that kills the Dask worker process that reads it (not the test's process)."""

    home: int = os.getpid()

    def __getattribute__(self, name):
        if name == "method" and os.getpid() != object.__getattribute__(self, "home"):
            os._exit(7)
        return super().__getattribute__(name)


def test_a_case_that_kills_its_dask_worker_is_reported_and_the_rest_run(small, local_cluster):
    scenarios, cases = small
    sched = local_cluster.scheduler
    # Both workers up before the cases go out: with one (still starting on a loaded
    # machine, or brought back by its nanny) every case is queued on the worker that
    # dies. A clean-clone run saw none of the three run; the cause was not proven.
    with distributed.Client(local_cluster) as client:
        client.wait_for_workers(2, timeout=60)
    # no retry on another worker (Dask's allowed-failures, 3 by default, would kill
    # four workers first): the case fails as the worker dies
    before, sched.allowed_failures = sched.allowed_failures, 0
    try:
        killer = _KillerCase(cases[0].scenario, "dec", 2)
        outcomes = run_cases(
            scenarios, [*cases[:3], killer], scheduler=local_cluster.scheduler_address
        )
    finally:
        sched.allowed_failures = before
    assert [o.case for o in outcomes] == [*cases[:3], killer]
    assert outcomes[-1].error.startswith("KilledWorker: Attempted to run task")
    # a case queued on the same worker may die with it; the others ran, as they do alone
    assert all(o.error.startswith("KilledWorker") for o in outcomes if not o.ok)
    alone = run_cases(scenarios, cases[:3], workers=1)
    assert any(o.ok for o in outcomes[:3])
    assert all(
        m == a
        for m, a in zip(_metrics(outcomes[:3]), _metrics(alone), strict=True)
        if isinstance(m, dict)
    )
    local_cluster.wait_for_workers(2, timeout=60)  # the nanny starts a new one


def test_a_scheduler_without_workers_is_one_clear_error(small):
    scenarios, cases = small
    with distributed.LocalCluster(
        n_workers=0,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
    ) as empty:
        with pytest.raises(TimeoutError, match=r"has no workers \(waited 0\.5 s\)"):
            run_cases(scenarios, cases[:1], scheduler=empty.scheduler_address, timeout=0.5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def separate_cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes, on loopback only.

    ``--no-dashboard`` alone still serves HTTP routes on 0.0.0.0 (scheduler: port
    8787, workers: a free port): ``--dashboard-address 127.0.0.1:0`` keeps them on
    loopback too.
    """
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    logs = tmp_path_factory.mktemp("dask")
    dask = [sys.executable, "-m", "dask"]
    http = ["--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    commands = [
        [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), *http],
        *(
            [*dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
             "--no-nanny", *http, "--name", f"w{k}"]
            for k in (1, 2)
        ),
    ]  # fmt: skip
    procs = []
    try:
        for k, cmd in enumerate(commands):
            log = (logs / f"{k}.log").open("w")
            procs.append(subprocess.Popen(cmd, env=env, cwd=logs, stdout=log, stderr=log))
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
            workers = client.scheduler_info()["workers"]
        yield address, workers, [p.pid for p in procs]
    finally:
        # workers first: a worker whose scheduler went first waits for it to come back
        for group in (procs[1:], procs[:1]):
            for p in group:
                p.terminate()
            for p in group:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def test_a_scheduler_and_two_worker_processes_give_the_sequential_csv(
    tmp_path, sequential, separate_cluster
):
    address, workers, pids = separate_cluster
    assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers)
    assert _listening(pids) == {"127.0.0.1"}
    argv = ["experiment", "scalability", "--generate", "--robots", ",".join(map(str, ROBOTS))]
    assert main([*argv, "--scheduler", address, "--out", str(tmp_path)]) == 0
    assert _untimed(tmp_path / "scalability.csv") == sequential


def test_a_failed_case_on_the_cluster_is_reported_with_its_parameters(small, separate_cluster):
    scenarios, cases = small
    address, _, _ = separate_cluster
    bad = Case(cases[0].scenario, "dec", 3, latency=-1.0)
    outcomes = run_cases(scenarios, [*cases[:4], bad], scheduler=address)
    assert [o.ok for o in outcomes] == [True] * 4 + [False]
    assert outcomes[-1].case == bad
    assert outcomes[-1].error == "ValueError: latency is -1.0; it must be >= 0 minutes"
    assert _metrics(outcomes[:4]) == _metrics(run_cases(scenarios, cases[:4], workers=1))
