"""``mrta experiment``: the command line of :mod:`mission.experiments`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .argtypes import float_list, int_list, positive, positive_int
from .datasets import dataset_dir
from .experiments import COMPARE_ROBOTS, SWEEP, compare, latency, scalability
from .progress import ProgressBar
from .sweep import CasesFailed, SweepInterrupted, default_workers, scheduler_address

__all__ = ["add_parser"]


def _sizes(text: str) -> dict[int, int]:
    try:
        pairs = [p.split(":") for p in text.split(",") if p.strip()]
        sizes = {int(n): int(m) for n, m in pairs}
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not TASKS:ROBOTS[,TASKS:ROBOTS...]"
        ) from None
    if not sizes or min(min(sizes), min(sizes.values())) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give whole numbers >= 1")
    return sizes


def _cmd(args: argparse.Namespace) -> int:
    from .outputs import check_output_dir

    check_output_dir(args.out, "--out")  # before hours of simulation, not after
    bar = ProgressBar(f"experiment {args.experiment}")
    common = dict(
        generated=args.generate,
        time_step=args.time_step,
        progress=bar.update,
        workers=args.workers,
        scheduler=args.scheduler,
    )
    try:
        files = _run_experiment(args, common)
    except SweepInterrupted as exc:
        # then "mrta: interrupted", exit 130, as for any Ctrl-C
        done = f"{len(exc.outcomes)} of {exc.total} cases"
        print(f"mrta experiment: {done} finished, written to {exc.files[0]}", file=sys.stderr)
        raise
    except CasesFailed as exc:
        # the rest of the sweep is written: list it, then one line per failed case
        for f in exc.files:
            print(f)
        # a cluster-wide fault fails every case the same way: the CSV has them all
        for o in exc.failures[:_SHOWN_FAILURES]:
            print(
                f"mrta experiment: error: case {o.case.describe()} failed: {o.error}",
                file=sys.stderr,
            )
        print(
            f"mrta experiment: {len(exc.failures)} of {exc.total} cases failed "
            f"(rows with an error in {exc.files[0]})",
            file=sys.stderr,
        )
        return 1
    for f in files:
        print(f)
    return 0


_SHOWN_FAILURES = 10
# The paper's methods, with dec-plus beside them (latency: the paper ran dec alone).
_DEFAULT_METHODS = {
    "compare": ["dec", "dec-plus", "rnd", "ilp"],
    "scalability": ["dec", "dec-plus", "rnd"],
    "dynamic": ["dec", "dec-plus", "rnd"],
    "latency": ["dec", "dec-plus"],
}


def _run_experiment(args: argparse.Namespace, common: dict[str, Any]) -> list[Path]:
    if args.experiment == "compare":
        files = compare(
            args.out,
            folder=args.dataset,
            sizes=args.sizes,
            runs=args.runs,
            methods=args.methods,
            seeds=args.seeds,
            **common,
        )
    elif args.experiment == "latency":
        files = latency(
            args.out,
            dataset=args.dataset,
            robots=args.robots,
            latencies=args.latencies,
            methods=args.methods,
            **common,
        )
    else:
        files = scalability(
            args.out,
            dataset=args.dataset,
            robots=args.robots,
            methods=args.methods,
            seeds=args.seeds,
            release=args.experiment == "dynamic",
            **common,
        )
    return files


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``mrta experiment``."""
    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments; write CSV and PNG plots",
        description=(
            "compare: the methods on the ten 10-, 50- and 100-task flood sets; "
            "scalability: the 1000-task set with 1 to 100 robots, dec against rnd; "
            "dynamic: the same with tasks released during the mission (500 known, 13 more "
            "every 13 minutes); latency: dec with 0 and 1 minute of communication latency. "
            "Each adds dec-plus (beyond the paper) beside the paper's methods. "
            "Writes EXPERIMENT.csv (one row per mission) and EXPERIMENT.png into --out, "
            "with a progress bar on stderr. The missions run over every core (--workers) or "
            "on a Dask cluster (--scheduler), with the same results; a failed mission keeps "
            "its row, with the error, and the command then exits 1 naming it."
        ),
        epilog="example: mrta experiment scalability --out results/",
    )
    p.add_argument("experiment", choices=("compare", "scalability", "dynamic", "latency"))
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the CSV and PNG files")
    p.add_argument(
        "--dataset",
        metavar="PATH",
        help="compare: folder of the FloodSim .mat sets; others: the scenario file "
        f"(default: the paper's sets in {dataset_dir()})",
    )
    p.add_argument(
        "--generate",
        action="store_true",
        help="use seeded generated flood scenarios of the same sizes instead of the paper's",
    )
    p.add_argument(
        "--robots",
        type=int_list,
        default=list(SWEEP),
        metavar="LIST",
        help="swarm sizes of the sweeps (default: " + ",".join(map(str, SWEEP)) + ")",
    )
    p.add_argument(
        "--sizes",
        type=_sizes,
        default=dict(COMPARE_ROBOTS),
        metavar="N:M,...",
        help="compare: tasks:robots per set size (default: 10:4,50:10,100:20)",
    )
    p.add_argument(
        "--runs", type=positive_int, default=10, help="compare: sets per size (default: 10)"
    )
    p.add_argument(
        "--methods",
        type=lambda s: [m for m in s.split(",") if m],
        default=None,
        metavar="LIST",
        help="methods to run (default: dec,dec-plus,rnd,ilp for compare, the ILP on the "
        "10-task sets only; dec,dec-plus for latency; dec,dec-plus,rnd otherwise)",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=None,
        help="runs of the random method per case, seeds 0.. (default: 5 for compare, 1 else)",
    )
    p.add_argument(
        "--latencies",
        type=float_list,
        default=[0.0, 1.0],
        metavar="LIST",
        help="latency: minutes of latency to compare (default: 0,1)",
    )
    p.add_argument(
        "--time-step",
        type=positive,
        default=None,
        metavar="MIN",
        help="decide only every MIN minutes like the reference code (default: event-driven)",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"run the missions over N processes (default: every core, {default_workers()} "
        "here; 1: in this process)",
    )
    where.add_argument(
        "--scheduler",
        type=_scheduler,
        default=None,
        metavar="tcp://HOST:PORT",
        help="run the missions on the workers of a running Dask distributed scheduler "
        "(they must be able to import mission); the same CSV and plots",
    )
    p.set_defaults(func=_with_defaults)


def _scheduler(text: str) -> str:
    try:
        return scheduler_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--scheduler ")) from None


def _with_defaults(args: argparse.Namespace) -> int:
    if args.seeds is None:
        args.seeds = 5 if args.experiment == "compare" else 1
    if args.methods is None:
        args.methods = _DEFAULT_METHODS[args.experiment]
    from .methods import METHODS

    for m in args.methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; choose from {', '.join(METHODS)}")
    return _cmd(args)
