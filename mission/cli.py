"""Mission subcommands of ``mrta``: ``allocate`` (one Dec-MRTA decision round),
``simulate`` (one mission in simulation) and ``experiment`` (the paper's experiments)."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from .argtypes import key_value, lat_lon, non_negative, positive, positive_int, seed
from .domain import AREA_KM, DEPOT_KM, HORIZON_MIN, PAYLOAD, RANGE_KM, SPEED_KM_PER_MIN, Fleet
from .outputs import print_summary
from .shapes import SHAPES
from .size_limits import DEFAULT_MAX_TASKS, check_scenario_size


def _cmd_allocate(args: argparse.Namespace) -> int:
    # here, not at the top: every `mrta` command builds this parser, and scipy.optimize
    # alone takes 0.7 s to import (`mrta status` needs none of it)
    from allocator import IncentiveParams, Robots, Tasks, allocate

    rng = np.random.default_rng(args.seed)
    m, n = args.robots, args.tasks
    tasks = Tasks(
        rng.uniform((0, 0), AREA_KM, size=(n, 2)),
        np.where(rng.random(n) < 1 / 3, rng.uniform(11, HORIZON_MIN, n), HORIZON_MIN),
    )
    robots = Robots(
        position=np.broadcast_to(DEPOT_KM, (m, 2)),
        free_time=np.zeros(m),
        range_left=np.full(m, RANGE_KM),
        payload=np.full(m, PAYLOAD),
        speed=SPEED_KM_PER_MIN,
        depot=DEPOT_KM,
    )
    params = IncentiveParams(epsilon=args.epsilon, alpha=args.alpha)
    t0 = time.perf_counter()
    result = allocate(robots, tasks, params)
    elapsed_ms = (time.perf_counter() - t0) * 1e3
    rows = []
    for r, i in enumerate(result.task_index.tolist()):
        rows.append(
            {
                "robot": r + 1,  # from 1, as vehicles are numbered
                "task": None if i < 0 else int(tasks.ids[i]),
                "finish_min": None if i < 0 else round(float(result.graph.finish_time[r, i]), 3),
                "incentive": None if i < 0 else round(float(result.graph.weights[r, i]), 6),
            }
        )
    summary = {
        "robots": m,
        "tasks": n,
        "seed": args.seed,
        "edges": int(result.graph.feasible.sum()),
        "total_incentive": result.total_weight,
        "assigned": sum(row["task"] is not None for row in rows),
        "compute_ms": elapsed_ms,
        "assignments": rows,
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(
        f"Dec-MRTA allocation: {m} robots at the depot, {n} tasks (seed {args.seed}), "
        f"{summary['edges']} feasible robot-task edges"
    )
    print(f"{'robot':>5}  {'task':>5}  {'finish (min)':>12}  {'incentive':>10}")
    for row in rows:
        if row["task"] is None:
            print(f"{row['robot']:>5}  {'-':>5}  {'(returns to depot)':>24}")
        else:
            print(
                f"{row['robot']:>5}  {row['task']:>5}  {row['finish_min']:>12.2f}  "
                f"{row['incentive']:>10.3f}"
            )
    print(
        f"assigned {summary['assigned']}/{m}, total incentive {summary['total_incentive']:.3f}, "
        f"computed in {elapsed_ms:.2f} ms"
    )
    return 0


def add_fleet_options(group) -> None:
    """Add ``--speed``, ``--range``, ``--payload`` and ``--turnaround``, the options
    :func:`fleet_from_args` reads, to an argparse parser or group."""
    group.add_argument(
        "--speed", type=positive, default=40.0, help="cruise speed, km/h (default: 40)"
    )
    group.add_argument(
        "--range",
        type=positive,
        default=RANGE_KM,
        help="range on a full battery, km (default: 140)",
    )
    group.add_argument(
        "--payload", type=positive_int, default=PAYLOAD, help="kits per sortie, Q (default: 5)"
    )
    group.add_argument(
        "--turnaround",
        type=non_negative,
        default=0.0,
        help="minutes on the ground at the depot to reload and swap the battery, before the "
        "payload counts as refilled (default: 0)",
    )


def fleet_from_args(args: argparse.Namespace, size: int) -> Fleet:
    """The fleet of the options ``--speed`` (km/h), ``--range``, ``--payload`` and
    ``--turnaround``, shared by ``simulate``, ``run`` and ``demo``."""
    return Fleet(
        size=size,
        speed=args.speed / 60.0,
        full_range=args.range,
        capacity=args.payload,
        turnaround=args.turnaround,
    )


def _scenario_from(args: argparse.Namespace):
    from .scenario import dynamic_release, load_scenario

    fleet = fleet_from_args(args, args.robots)
    if args.generate is not None:
        check_scenario_size(args.generate, args.robots, max_tasks=args.max_tasks)
    if args.shape != "flood" and args.generate is None:
        raise ValueError("--shape goes with --generate")
    if args.depot is not None and args.tasks is None:
        raise ValueError(
            "--depot goes with --tasks; a data set or a generated scenario has its own depot"
        )
    sc = load_scenario(
        dataset=args.dataset,
        generate=args.generate,
        tasks_file=args.tasks,
        depot_latlon=args.depot,
        seed=args.seed,
        fleet=fleet,
        horizon=args.horizon,
        shape=args.shape,
    )
    if args.dynamic:
        sc = dynamic_release(sc, initial=args.initial_tasks, batch=args.batch, every=args.every)
    return sc


def _cmd_simulate(args: argparse.Namespace) -> int:
    import sys

    from .progress import ProgressBar
    from .simulator import simulate

    sc = _scenario_from(args)
    bar = ProgressBar(f"simulate {args.method}") if sys.stderr.isatty() and not args.json else None
    from .methods import make_method

    result = simulate(
        sc,
        make_method(args.method, **dict(args.method_option)),
        robots=args.robots,
        seed=args.seed,
        latency=args.latency,
        lead_time=args.lead_time,
        time_step=args.time_step,
        progress=bar.update if bar else None,
    )
    if bar:
        bar.close()
    text = json.dumps(result.to_dict(routes=not args.no_routes)) if args.json else result.summary()
    return 0 if print_summary(text) else 2


def _add_scenario_options(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("scenario (one source)")
    one = src.add_mutually_exclusive_group(required=True)
    one.add_argument(
        "--dataset",
        metavar="PATH",
        help="one of the paper's .mat files: a path, a file name in $MRTA_DATASETS "
        "(default: ../shared/datasets/bigmrta), or a short name such as n100_run_3",
    )
    one.add_argument(
        "--generate",
        type=positive_int,
        metavar="N",
        help="generate a flood scenario of N tasks (seeded by --seed; at most --max-tasks)",
    )
    one.add_argument(
        "--tasks",
        metavar="FILE",
        help="real-world tasks: GeoJSON points or CSV id,lat,lon,deadline_min[,release_min]",
    )
    src.add_argument(
        "--shape",
        choices=sorted(SHAPES),
        default="flood",
        help="shape of a --generate scenario: flood (the paper's flood model), villages "
        "(clustered, one deadline per village), edge (flood model, depot on the area's edge), "
        "urgent (late deadlines with a share of very urgent victims) (default: flood)",
    )
    src.add_argument(
        "--depot",
        type=lat_lon,
        metavar="LAT,LON",
        help="depot in WGS84 degrees (for --tasks, unless the file has a depot feature)",
    )
    src.add_argument(
        "--horizon", type=positive, help=f"mission length, minutes (default: {HORIZON_MIN:g})"
    )
    src.add_argument(
        "--max-tasks",
        type=positive_int,
        default=DEFAULT_MAX_TASKS,
        metavar="N",
        help="refuse to generate more than N tasks, before any memory is taken (about "
        f"0.5 kB per task and 48 B per task and robot) (default: {DEFAULT_MAX_TASKS})",
    )
    dyn = p.add_argument_group("dynamic case")
    dyn.add_argument(
        "--dynamic",
        action="store_true",
        help="release tasks during the mission: the --initial-tasks earliest deadlines known "
        "at the start, the others in deadline order, --batch every --every minutes",
    )
    dyn.add_argument(
        "--initial-tasks", type=int, default=500, help="tasks known at the start (default: 500)"
    )
    dyn.add_argument(
        "--batch", type=positive_int, default=13, help="tasks per release (default: 13)"
    )
    dyn.add_argument(
        "--every", type=positive, default=13.0, help="minutes between releases (default: 13)"
    )
    uav = p.add_argument_group("robots")
    uav.add_argument(
        "--robots", type=positive_int, required=True, metavar="M", help="number of robots"
    )
    add_fleet_options(uav)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from .experiment_cli import add_parser as add_experiment

    _add_allocate(sub)
    _add_simulate(sub)
    add_experiment(sub)


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    from .methods import METHODS

    p = sub.add_parser(
        "simulate",
        help="fly one flood-response mission in simulation and report what it achieved",
        description=(
            "Simulate a mission, event by event: each robot decides with METHOD when it "
            "reaches its task, flies home to refill when it has nothing to do, and tasks "
            "count as done only when reached by their deadline. Prints a summary, or with "
            "--json one object with the metrics and every robot's route."
        ),
        epilog="example: mrta simulate --generate 200 --robots 20 --seed 1",
    )
    _add_scenario_options(p)
    p.add_argument(
        "--method",
        choices=sorted(METHODS),
        default="dec-plus",
        help="dec: Dec-MRTA (maximum weight matching), the paper's method; "
        "dec-plus: Dec-MRTA's matching with sortie-aware incentives and deadline urgency "
        "gated by the fleet's load, and whole "
        "shared sorties when the fleet is overloaded (options: --method-option urgency=4, "
        "sortie_load=inf (no sorties) etc., allocator.decision_plus.PlusParams); "
        "rnd: RND-Feas (random feasible task); "
        "ilp: the paper's centralized ILP (HiGHS; small cases; --method-option time_limit=S); "
        "vrp: OR-Tools multi-trip routing (--method-option time_limit=S, 60 if not given) "
        "(default: dec-plus)",
    )
    p.add_argument(
        "--method-option",
        type=key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the method's constructor (e.g. time_limit=30 for a planner); repeatable",
    )
    p.add_argument(
        "--seed",
        type=seed,
        default=0,
        help="seed of the generator and of random choices (default: 0)",
    )
    p.add_argument(
        "--latency",
        type=non_negative,
        default=0.0,
        metavar="MIN",
        help="communication latency: peers' states and the task list are MIN minutes old "
        "(default: 0)",
    )
    p.add_argument(
        "--lead-time",
        type=non_negative,
        default=0.0,
        metavar="MIN",
        help="decide MIN minutes before reaching the current task (default: 0)",
    )
    p.add_argument(
        "--time-step",
        type=positive,
        metavar="MIN",
        help="decide only every MIN minutes, like the reference implementation's 1-minute "
        "loop (default: event-driven)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-routes", action="store_true", help="leave the routes out of --json")
    p.set_defaults(func=_cmd_simulate)


def _add_allocate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "allocate",
        help="one Dec-MRTA allocation round on a random flood instance",
        description=(
            "Place ROBOTS UAVs at the depot of the paper's 30 x 20 km flood area, draw TASKS "
            "victims with deadlines (seeded), and print the maximum weight matching of "
            "Eq. (1) incentives that every robot would compute at mission start."
        ),
    )
    p.add_argument("--robots", type=positive_int, default=5, help="number of robots (default: 5)")
    p.add_argument("--tasks", type=positive_int, default=20, help="number of tasks (default: 20)")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default: 0)")
    p.add_argument("--epsilon", type=float, default=0.0, help="range margin ε in km (default: 0)")
    p.add_argument(
        "--alpha", type=float, default=300.0, help="time scale α in minutes (default: 300)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=_cmd_allocate)
