"""The paper's experiments, one function (and one ``mrta experiment`` subcommand) each.

- compare: the methods on the 10-, 50- and 100-task flood sets (ten runs each):
  completion rate, and compute time on a log axis.
- scalability: the 1000-task set with 1 to 100 robots, Dec-MRTA against RND-Feas.
- dynamic: the same with tasks released during the mission (:func:`dynamic_release`).
- latency: Dec-MRTA with 0 and 1 minute of communication latency, 1 to 100 robots.

Each keeps the paper's methods and adds dec-plus (:mod:`allocator.decision_plus`,
beyond the paper) beside them, so that a plot shows both.

Each writes a CSV (one row per simulated mission) and PNG plots into a folder. The
missions run in parallel (:mod:`mission.sweep`: processes or a Dask cluster); a failed
one keeps its row, with its parameters and the error in the ``error`` column.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .datasets import dataset_dir, flood_set, load_mat
from .domain import Scenario
from .generator import generate
from .scenario import dynamic_release
from .sweep import (
    Case,
    CasesFailed,
    Outcome,
    SweepInterrupted,
    run_cases,
)

__all__ = ["compare", "dynamic", "latency", "scalability"]

SWEEP = (1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
COMPARE_ROBOTS = {10: 4, 50: 10, 100: 20}
COLUMNS = (
    "experiment",
    "scenario",
    "tasks",
    "method",
    "robots",
    "seed",
    "latency_min",
    "tasks_done",
    "tasks_released",
    "completion_rate",
    "total_distance_km",
    "decisions",
    "decision_time_ms_median",
    "compute_time_s_per_robot",
    "compute_time_s_total",
    "conflicts",
    "wall_time_s",
    "error",
)
# The columns a failed case still has: what it was asked to run.
CASE_COLUMNS = ("experiment", "scenario", "tasks", "method", "robots", "seed", "latency_min")

Progress = Callable[[float, str], None]


def _row(experiment: str, out: Outcome, sc: Scenario, n: int) -> dict[str, Any]:
    if out.metrics is not None:
        d = dict(out.metrics, experiment=experiment, tasks=n, error="")
        return {k: d[k] for k in COLUMNS}
    # a failed case keeps its row, with what it was asked to run and why it failed
    c = out.case
    row = dict.fromkeys(COLUMNS, "")
    asked = (experiment, sc.name, n, c.method, c.robots, c.seed, c.latency)
    row.update(zip(CASE_COLUMNS, asked, strict=True), error=out.error)
    return row


def _ok(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if not r["error"]]


def _finish(outcomes: Sequence[Outcome], files: list[Path]) -> list[Path]:
    """The files written, or :class:`CasesFailed` naming the failed cases once they are."""
    failed = [o for o in outcomes if not o.ok]
    if failed:
        raise CasesFailed(failed, files, len(outcomes))
    return files


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mean_by(rows, keys: Sequence[str], value: str) -> dict[tuple, float]:
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(float(r[value]))
    return {k: float(np.mean(v)) for k, v in groups.items()}


def _big_scenario(source: str | os.PathLike | None, generated: bool, n: int = 1000) -> Scenario:
    if generated:
        return generate(n, 0)
    path = source if source is not None else flood_set(n, 1)
    if source is None and not Path(path).exists():
        raise FileNotFoundError(
            f"{path}: the paper's {n}-task set is not there; give --dataset PATH or --generate"
        )
    return load_mat(path)


def _sweep(
    experiment: str,
    sc: Scenario,
    runs: list[tuple[str, int, float]],
    robots: Sequence[int],
    seeds: int,
    progress: Progress | None,
    time_step: float | None,
    parallel: dict[str, Any],
    csv_path: Path,
) -> tuple[list[Outcome], list[dict[str, Any]]]:
    cases = [
        Case(sc.name, method, m, seed, lat, time_step)
        for m in robots
        for method, base_seed, lat in runs
        for seed in (range(base_seed, base_seed + seeds) if method == "rnd" else [base_seed])
    ]
    jobs = [(len(sc.tasks), c) for c in cases]
    return _run_and_write(experiment, {sc.name: sc}, jobs, csv_path, progress, parallel)


def _run_and_write(
    experiment: str,
    scenarios: dict[str, Scenario],
    jobs: list[tuple[int, Case]],
    csv_path: Path,
    progress: Progress | None,
    parallel: dict[str, Any],
) -> tuple[list[Outcome], list[dict[str, Any]]]:
    """Run the cases (``(tasks, case)``), write the CSV; on Ctrl-C, what had finished."""
    tasks = {c: n for n, c in jobs}

    def rows(outcomes):
        return [_row(experiment, o, scenarios[o.case.scenario], tasks[o.case]) for o in outcomes]

    try:
        outcomes = run_cases(scenarios, [c for _, c in jobs], progress=progress, **parallel)
    except SweepInterrupted as exc:
        _write_csv(rows(exc.outcomes), csv_path)
        exc.files = [csv_path]
        raise
    done = rows(outcomes)
    _write_csv(done, csv_path)
    return outcomes, done


def _label(keys: Sequence[str], values: tuple) -> str:
    return ", ".join(
        f"L = {float(v):g} min" if k == "latency_min" else str(v)
        for k, v in zip(keys, values, strict=True)
    )


def _plot_sweep(
    rows, out: Path, name: str, title: str, series_keys: Sequence[str], conflicts: bool = False
) -> list[Path]:
    """Completion and a second figure against robots, one line per value of
    `series_keys` (a method, a latency, or both)."""
    plt = _plt()
    keys = tuple(series_keys)
    rate = _mean_by(rows, (*keys, "robots"), "completion_rate")
    second = "conflicts" if conflicts else "compute_time_s_per_robot"
    other = _mean_by(rows, (*keys, "robots"), second)
    # in the order the rows came (methods as asked, then latencies), not sorted
    series = list(dict.fromkeys(k[:-1] for k in rate))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for s in series:
        xs = sorted(k[-1] for k in rate if k[:-1] == s)
        label = _label(keys, s)
        ax1.plot(xs, [100 * rate[(*s, m)] for m in xs], marker="o", label=label)
        ys = [other[(*s, m)] if conflicts else max(other[(*s, m)], 1e-6) for m in xs]
        ax2.plot(xs, ys, marker="o", label=label)
    ax1.set(xlabel="robots", ylabel="tasks done (%)", title=title, ylim=(0, 102))
    if conflicts:
        ax2.set(
            xlabel="robots",
            ylabel="conflicts (second arrivals)",
            title="robots that found their task already done",
        )
    else:
        ax2.set(
            xlabel="robots",
            ylabel="compute time per robot (s)",
            yscale="log",
            title="decision time, summed per robot",
        )
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        if series:  # none when every case failed: the axes stay, empty
            ax.legend()
    fig.tight_layout()
    path = out / f"{name}.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def scalability(
    out: str | os.PathLike,
    *,
    dataset: str | os.PathLike | None = None,
    generated: bool = False,
    robots: Sequence[int] = SWEEP,
    methods: Sequence[str] = ("dec", "dec-plus", "rnd"),
    seeds: int = 1,
    release: bool = False,
    time_step: float | None = None,
    progress: Progress | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
) -> list[Path]:
    """Completion and compute time on the 1000-task set as robots are added.

    Parameters
    ----------
    out : path-like
        Folder for ``scalability.csv`` and ``scalability.png`` (``dynamic.*``
        with `release`).
    dataset : path-like, optional
        Scenario file (default: the paper's 1000-task set).
    generated : bool
        Use the seeded generator's 1000-task scenario (seed 0) instead.
    robots : sequence of int
        Swarm sizes.
    methods : sequence of str
    seeds : int
        Runs per size of the random method (seeds 0..seeds-1), averaged in the plot.
    release : bool
        The dynamic case: 500 tasks known at the start, 13 more every 13 minutes.
    time_step : float, optional
        Fixed-step decisions (see :func:`simulate`).
    progress : callable, optional
        ``progress(fraction, note)`` as each mission finishes.
    workers, scheduler
        Where the missions run: see :func:`mission.sweep.run_cases` (default every
        core of this machine). The results are the same but for the timing columns.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    CasesFailed
        After writing the files, if some missions failed (their rows carry the error).
    SweepInterrupted
        On Ctrl-C, after writing the CSV of the missions finished.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = _big_scenario(dataset, generated)
    name = "dynamic" if release else "scalability"
    if release:
        sc = dynamic_release(sc)
    parallel = dict(workers=workers, scheduler=scheduler)
    runs = [(m, 0, 0.0) for m in methods]
    csv_path = out / f"{name}.csv"
    outcomes, rows = _sweep(name, sc, runs, robots, seeds, progress, time_step, parallel, csv_path)
    title = f"{len(sc.tasks)} tasks" + (", dynamic release" if release else ", static")
    plots = _plot_sweep(_ok(rows), out, name, title, ("method",))
    return _finish(outcomes, [csv_path, *plots])


def dynamic(out: str | os.PathLike, **kwargs: Any) -> list[Path]:
    """:func:`scalability` with tasks released during the mission (the paper's dynamic case)."""
    return scalability(out, release=True, **kwargs)


def latency(
    out: str | os.PathLike,
    *,
    dataset: str | os.PathLike | None = None,
    generated: bool = False,
    robots: Sequence[int] = SWEEP,
    latencies: Sequence[float] = (0.0, 1.0),
    methods: Sequence[str] = ("dec", "dec-plus"),
    time_step: float | None = None,
    progress: Progress | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
) -> list[Path]:
    """Dec-MRTA (and dec-plus) on the 1000-task set with and without communication latency.

    Writes ``latency.csv`` and ``latency.png`` (completion against robots, one
    line per method and latency, and the conflicts it caused). Runs its missions, and fails, as
    :func:`scalability` does.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = _big_scenario(dataset, generated)
    runs = [(method, 0, float(v)) for method in methods for v in latencies]
    parallel = dict(workers=workers, scheduler=scheduler)
    csv_path = out / "latency.csv"
    outcomes, rows = _sweep("latency", sc, runs, robots, 1, progress, time_step, parallel, csv_path)
    title = "communication latency"
    keys = ("method", "latency_min")
    plots = _plot_sweep(_ok(rows), out, "latency", title, keys, conflicts=True)
    return _finish(outcomes, [csv_path, *plots])


def compare(
    out: str | os.PathLike,
    *,
    folder: str | os.PathLike | None = None,
    generated: bool = False,
    sizes: dict[int, int] | None = None,
    runs: int = 10,
    methods: Sequence[str] = ("dec", "dec-plus", "rnd", "ilp"),
    seeds: int = 5,
    time_step: float | None = None,
    progress: Progress | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    centralized_max_tasks: int = 10,
) -> list[Path]:
    """The methods side by side on the small flood sets.

    Parameters
    ----------
    out : path-like
        Folder for ``compare.csv`` and ``compare.png``.
    folder : path-like, optional
        Where the ``FloodSim_DataSet_n{N}_run_{K}.mat`` files are (default
        :func:`dataset_dir`).
    generated : bool
        Use generated scenarios (sizes N, seeds 1..runs) instead of the files.
    sizes : dict of int to int
        Tasks -> robots; default 10 -> 4, 50 -> 10, 100 -> 20.
    runs : int
        Scenarios per size (the paper has ten).
    methods : sequence of str
    seeds : int
        Seeds of the random method per scenario.
    centralized_max_tasks : int
        Centralized planners (ilp, vrp) run only on sets of at most this many
        tasks: the ILP does not finish on the 50-task sets in reasonable time.
    progress : callable, optional
        ``progress(fraction, note)`` as each mission finishes.
    workers, scheduler
        Where the missions run: see :func:`mission.sweep.run_cases` (default every
        core of this machine). The results are the same but for the timing columns.

    Raises
    ------
    CasesFailed
        After writing the files, if some missions failed (their rows carry the error).
    SweepInterrupted
        On Ctrl-C, after writing the CSV of the missions finished.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = dict(COMPARE_ROBOTS if sizes is None else sizes)
    base = Path(folder) if folder is not None else dataset_dir()
    scenarios: list[tuple[int, int, str, Scenario]] = []
    for n, m in sizes.items():
        for k in range(1, runs + 1):
            if generated:
                sc = generate(n, k)
            else:
                path = base / f"FloodSim_DataSet_n{n}_run_{k}.mat"
                if not path.exists():
                    raise FileNotFoundError(
                        f"{path}: data set missing; give --dataset DIR or --generate"
                    )
                sc = load_mat(path)
            # the key a case names its scenario by (and a failed case is reported with)
            key = sc.name if all(sc.name != s[2] for s in scenarios) else f"{sc.name} #{k}"
            scenarios.append((n, m, key, sc))
    from .methods import make_method

    central = {meth for meth in methods if make_method(meth).centralized}
    jobs = [
        (n, Case(key, method, m, seed, 0.0, time_step))
        for n, m, key, sc in scenarios
        for method in methods
        for seed in (range(seeds) if method == "rnd" else [0])
        if method not in central or n <= centralized_max_tasks
    ]
    by_key = {key: sc for _, _, key, sc in scenarios}
    csv_path = out / "compare.csv"
    parallel = dict(workers=workers, scheduler=scheduler)
    outcomes, rows = _run_and_write("compare", by_key, jobs, csv_path, progress, parallel)
    rows = _ok(rows)  # the plots show what ran
    plt = _plt()
    rate = _mean_by(rows, ("method", "tasks"), "completion_rate")
    low = {}
    for r in rows:
        key = (r["method"], r["tasks"])
        low[key] = min(low.get(key, 1.0), float(r["completion_rate"]))
    comp = _mean_by(rows, ("method", "tasks"), "compute_time_s_total")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    width = 0.8 / len(methods)
    ns = list(sizes)
    nan = float("nan")
    for i, method in enumerate(methods):
        xs = np.arange(len(ns)) + (i - (len(methods) - 1) / 2) * width
        # a planner left out of the larger sets has no bar there
        mean = [100 * rate.get((method, n), nan) for n in ns]
        worst = [100 * low.get((method, n), nan) for n in ns]
        ax1.bar(xs, mean, width, label=method)
        ax1.errorbar(
            xs,
            mean,
            yerr=[[a - b for a, b in zip(mean, worst, strict=True)], [0] * len(ns)],
            fmt="none",
            ecolor="k",
            capsize=3,
        )
        ax2.bar(xs, [max(comp.get((method, n), nan), 1e-6) for n in ns], width, label=method)
    labels = [f"{n} tasks\n{sizes[n]} robots" for n in ns]
    ax1.set(
        ylabel="tasks done (%, mean and worst run)",
        ylim=(0, 105),
        title="completion on the small flood sets",
    )
    ax2.set(ylabel="compute time, whole mission (s)", yscale="log", title="compute time")
    for ax in (ax1, ax2):
        ax.set_xticks(np.arange(len(ns)), labels)
        ax.grid(alpha=0.3, axis="y")
        ax.legend()
    fig.tight_layout()
    png = out / "compare.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return _finish(outcomes, [csv_path, png])
