"""``mrta run`` (fly a swarm live) and ``mrta demo`` (the same on software vehicles)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

from mission.argtypes import lat_lon, non_negative, positive, positive_int, seed
from mission.cli import add_fleet_options, fleet_from_args
from mission.outputs import check_output_file, print_summary, write_or_report
from mission.size_limits import DEFAULT_MAX_TASKS, check_scenario_size
from uav_bridge.fleet_link import connect_fleet, vehicle_home
from uav_bridge.journal_cli import add_journal_options, open_journal
from uav_bridge.signing import add_key_option, key_from_args
from uav_bridge.silent import SILENT_MARGIN_MIN
from uav_bridge.web_cli import add_web_options, open_web, web_hook

__all__ = ["DEMO_LEAD_MIN", "add_parser"]

#: The demo's lead time: long enough that the lead point comes before the
#: victim at the stubs' telemetry rate (a position every 0.67 mission minutes
#: at speedup 200), so the vehicles are seen flying on over the victims.
DEMO_LEAD_MIN = 1.0


def _vehicle_minutes(text: str) -> tuple[int, float, float | None]:
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        back = float(parts[2]) if len(parts) == 3 else None
        sysid, start = int(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not VEHICLE:MINUTES[:BACK] (e.g. 2:30 or 2:30:45)"
        ) from None
    if back is not None and not back > start:
        raise argparse.ArgumentTypeError(f"{text!r}: BACK must come after MINUTES")
    return sysid, start, back


def _probability(text: str) -> float:
    value = non_negative(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"{text} must be below 1")
    return value


def _add_fleet(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("vehicles")
    add_fleet_options(g)
    g.add_argument(
        "--reserve",
        type=non_negative,
        default=14.0,
        help="range kept back, never planned with, km: l^r = battery x range - reserve "
        "(default: 14)",
    )
    g.add_argument(
        "--lost-timeout",
        type=positive,
        default=5.0,
        metavar="S",
        help="seconds without heartbeat after which a vehicle is lost (see --silent-margin "
        "for its task) (default: 5)",
    )
    g.add_argument(
        "--silent-margin",
        type=non_negative,
        default=SILENT_MARGIN_MIN,
        metavar="MIN",
        help="a vehicle that goes silent while flying to its task keeps it (peers do not "
        "re-serve it) until its expected arrival there plus MIN mission minutes; then the "
        "task is handed back. A vehicle that comes back is reconciled: a kit it released "
        f"while silent counts once (default: {SILENT_MARGIN_MIN:g})",
    )
    add_key_option(g)
    g.add_argument(
        "--battery-swap",
        choices=("command", "wait", "confirm"),
        default="command",
        help="how a vehicle landed at the depot gets its battery back, after --turnaround: "
        "'command', MAV_CMD_BATTERY_RESET to 100%% (SITL and the stub; a vehicle that refuses "
        "it is treated as 'wait'); 'wait', nothing is sent and the vehicle flies with the "
        "battery it reports (a pack swapped by hand); 'confirm', as 'wait' once the operator "
        "types the vehicle's id (or 'all') on standard input. In every case l^r comes from "
        "the battery reported, so a vehicle that is not full flies what its range allows "
        "(default: command)",
    )


def _add_lead(p: argparse.ArgumentParser, default: float) -> None:
    p.add_argument(
        "--lead-time",
        type=non_negative,
        default=default,
        metavar="MIN",
        help="decide each vehicle's next task MIN mission minutes before it reaches its "
        "current one (remaining distance / planning speed; plus the time its slowest "
        "recent upload took), on the state it will have there, and upload both in one "
        "mission so it flies on over the victim without stopping; 0: decide when the "
        f"release is reached (default: {default:g})",
    )


def _add_confirm(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--confirm",
        choices=("reached", "progress"),
        default="progress",
        help="what counts as a vehicle's report that a kit was released: 'reached', "
        "MISSION_ITEM_REACHED of the release item or of a later item of the same mission "
        "(items run in order); 'progress', also MISSION_CURRENT moving past the release "
        "item, so that one lost message on a lossy link loses no delivery (default: progress)",
    )


def _add_output(p: argparse.ArgumentParser, map_default: str | None) -> None:
    p.add_argument(
        "--json", action="store_true", help="print one JSON object (the summary) on stdout"
    )
    p.add_argument("--no-routes", action="store_true", help="leave the routes out of --json")
    p.add_argument(
        "--map",
        metavar="FILE.png",
        default=map_default,
        help="write a PNG map of the routes flown"
        + (f" (default: {map_default})" if map_default else ""),
    )
    p.add_argument("--no-map", action="store_true", help="write no map")
    p.add_argument(
        "--timeout",
        type=positive,
        metavar="S",
        help="give up after S wall-clock seconds (vehicles sent home)",
    )
    p.add_argument("--quiet", action="store_true", help="no live progress on stderr")


def _closing(journal):
    return contextlib.closing(journal) if journal is not None else contextlib.nullcontext()


def _progress(args):
    from uav_bridge.live_view import ProgressTable

    if args.quiet:
        return None, 1.0
    table = ProgressTable()
    return table, (1.0 if table.tty else 5.0)


#: Image formats the route map may be written in (by the file name's extension).
MAP_SUFFIXES = (".png", ".svg", ".pdf", ".jpg", ".jpeg")


def _check_outputs(args) -> None:
    """Refuse an output that could not be written, before any vehicle is touched."""
    if args.map and not args.no_map:
        check_output_file(args.map, "--map", MAP_SUFFIXES)


def _finish(args, result) -> int:
    """The summary (always), then the map; a map that fails to write loses nothing else."""
    text = json.dumps(result.to_dict(routes=not args.no_routes)) if args.json else result.summary()
    printed = print_summary(text)
    ended = result.live["ended"]
    code = {"complete": 0, "horizon": 0, "interrupted": 130}.get(ended, 1)
    if not printed and code == 0:
        code = 2
    if args.map and not args.no_map:
        from uav_bridge.live_view import plot_routes

        if write_or_report(
            lambda: plot_routes(result, args.map), f"the map {args.map}", f"mrta {args.command}"
        ):
            print(f"map of the routes: {args.map}", file=sys.stderr)
        elif code == 0:
            code = 2
    if ended == "interrupted":
        print(f"mrta {args.command}: interrupted", file=sys.stderr)
    return code


# ----------------------------------------------------------------------------- run


def _cmd_run(args: argparse.Namespace) -> int:
    _check_outputs(args)
    key = key_from_args(args)  # a bad key file fails before any vehicle is touched
    with open_web(args) as web:
        return _run(args, key, web)


def _run(args: argparse.Namespace, key, web) -> int:
    from pathlib import Path

    from mission.domain import Scenario, TaskSet
    from mission.geodesy import LocalFrame
    from mission.geoinput import load_tasks
    from uav_bridge.live import LiveOptions, run_live

    if args.resume is not None and args.agents == "process":
        from uav_bridge.live_process import run_processes_cli

        return run_processes_cli(args, _finish, _progress)
    if args.resume is not None:
        from uav_bridge.resume_cli import run_resumed

        return run_resumed(args, on_state=web_hook(web, args))
    if args.tasks is None:
        raise ValueError("--tasks is required (or --resume JOURNAL to go on from a journal)")
    tasks_path = Path(args.tasks)
    if not tasks_path.exists():
        raise FileNotFoundError(f"{tasks_path}: no such task file or folder")
    if args.agents == "process":
        from uav_bridge.live_process import run_processes_cli

        return run_processes_cli(args, _finish, _progress)
    want = args.vehicles or len(args.connect)
    extra = {} if args.horizon is None else {"horizon": args.horizon}
    depot = args.depot
    sc = None
    if tasks_path.is_file():
        # A bad file is refused before any vehicle is touched.
        try:
            sc = load_tasks(
                tasks_path, depot_latlon=depot, fleet=fleet_from_args(args, want), **extra
            )
        except ValueError as exc:
            if depot is not None or "no depot" not in str(exc):
                raise
    journal = open_journal(args, "run")
    link = fleet_link_options(args, key)
    with _closing(journal), connect_fleet(args.connect, want, **link) as (_conn, vehicles):
        fleet = fleet_from_args(args, len(vehicles))
        if sc is None:
            if depot is None:
                depot = vehicle_home(vehicles)
            if tasks_path.is_file():
                sc = load_tasks(tasks_path, depot_latlon=depot, fleet=fleet, **extra)
            else:
                frame = LocalFrame(*depot)
                sc = Scenario(
                    TaskSet([], []), [0.0, 0.0], fleet, name=tasks_path.name, frame=frame, **extra
                )
        watch = tasks_path if (args.watch or tasks_path.is_dir()) else None
        table, every = _progress(args)
        result = run_live(
            vehicles,
            sc,
            LiveOptions(
                speedup=args.speedup,
                reserve_km=args.reserve,
                method=args.method,
                seed=args.seed,
                watch=watch,
                timeout_s=args.timeout,
                progress=table,
                progress_s=every,
                lead_min=args.lead_time,
                confirm_by_progress=args.confirm == "progress",
                battery_swap=args.battery_swap,
                swap_confirmed=_confirmations(args),
                journal=journal,
                task_source=str(tasks_path),
                silent_margin_min=args.silent_margin,
                warn=_warn,
                on_state=web_hook(web, args),
            ),
        )
    return _finish(args, result)


def fleet_link_options(args: argparse.Namespace, key: bytes | None) -> dict:
    """The keywords of :func:`~uav_bridge.fleet_link.connect_fleet` from the options."""
    return dict(
        key=key,
        range_km=args.range,
        wait_s=args.wait,
        fix_timeout_s=args.fix_timeout,
        lost_timeout_s=args.lost_timeout,
    )


def _warn(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _confirmations(args):
    if args.battery_swap != "confirm":
        return None
    from uav_bridge.turnaround import OperatorConfirmations

    return OperatorConfirmations(sys.stdin, sys.stderr).confirmed


def _add_run(sub) -> None:
    p = sub.add_parser(
        "run",
        help="fly a swarm: one Dec-MRTA agent per vehicle, telemetry-driven replanning",
        description=(
            "Connect to the vehicles, and for each start an agent that decides on board "
            "knowledge only (its telemetry: battery -> range, position, payload; its peers' "
            "shared states and the open tasks), uploads the mission and starts it, at each "
            "decision point: a lead time before reaching its task (--lead-time), release item "
            "reached, back at the depot and refilled, new tasks, a peer lost. A mission "
            "uploaded in flight takes over at once (ArduPilot: diverted in GUIDED during the "
            "upload, so that no item of either mission runs). A task counts as delivered only "
            "on the vehicle's own reports of the mission it flies: the victim's waypoint "
            "reached and the release run there (MISSION_ITEM_REACHED of the release item, "
            "ArduPilot's gripper STATUSTEXT, see --confirm). Waits for every vehicle's GPS fix "
            "and EKF origin first. Ends when every task is done or expired and the vehicles "
            "are landed at the depot, or on Ctrl-C (vehicles sent home, summary printed)."
        ),
        epilog="example: mrta run --connect udpin:127.0.0.1:14540 --connect "
        "udpin:127.0.0.1:14541 --tasks victims.geojson --watch",
    )
    p.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="URL",
        help="a vehicle link (udpin:HOST:PORT, udpout://..., tcp:HOST:PORT, /dev/ttyUSB0,57600); "
        "repeat for more; udpout sends from local port PORT+6000, or ?bind=LOCAL",
    )
    p.add_argument(
        "--tasks",
        metavar="FILE|FOLDER",
        help="tasks: GeoJSON points (deadline_min, release_min, id) or CSV "
        "id,lat,lon,deadline_min[,release_min]; a folder of such files is watched",
    )
    p.add_argument(
        "--depot",
        type=lat_lon,
        metavar="LAT,LON",
        help="depot (default: the file's depot feature, else the first vehicle's home, "
        "once its GPS has a fix)",
    )
    p.add_argument(
        "--watch",
        action="store_true",
        help="re-read the task file while running: new tasks enter the next decisions "
        "(the run then lasts until the horizon)",
    )
    p.add_argument(
        "--vehicles",
        type=positive_int,
        metavar="N",
        help="vehicles to wait for (default: one per --connect)",
    )
    p.add_argument(
        "--wait",
        type=positive,
        default=10.0,
        metavar="S",
        help="seconds to wait for their heartbeats (default: 10)",
    )
    p.add_argument(
        "--fix-timeout",
        type=positive,
        default=120.0,
        metavar="S",
        help="then seconds to wait for every vehicle's GPS fix and EKF origin, before which "
        "no position (depot, start) is taken from it (default: 120)",
    )
    p.add_argument(
        "--horizon", type=positive, metavar="MIN", help="mission length, minutes (default: 300)"
    )
    p.add_argument(
        "--speedup",
        type=positive,
        default=1.0,
        metavar="K",
        help="the vehicles' clock runs K times real time: SITL's or the stub's speedup; a "
        "vehicle clock that runs otherwise is warned about (default: 1)",
    )
    add_method_option(p)
    p.add_argument("--seed", type=seed, default=0, help="seed of random choices (default: 0)")
    _add_lead(p, 0.0)
    _add_confirm(p)
    _add_fleet(p)
    _add_output(p, None)
    p.add_argument(
        "--agents",
        choices=("thread", "process"),
        default="thread",
        help="'thread': every agent in this process, peers on an in-process bus; 'process': "
        "one 'mrta agent' process per vehicle, peers over Zenoh on loopback TCP, each with "
        "its own journal, <journal>-agentK.journal (needs a task file and --depot; no --watch; "
        "with --resume JOURNAL every agent goes on from its own) (default: thread)",
    )
    p.add_argument(
        "--peer-config",
        metavar="FILE",
        help="with --agents process: a Zenoh JSON5 configuration for every agent's session "
        "(see 'mrta agent --help') (default: none)",
    )
    add_journal_options(p, "run")
    add_web_options(p)
    p.add_argument(
        "--resume",
        metavar="JOURNAL",
        help="go on from the journal of a run that died: reconnect to its vehicles, count "
        "what they did meanwhile, keep each task in flight with its vehicle, and never "
        "serve a delivered victim again (tasks, depot, fleet and speedup come from it)",
    )
    p.set_defaults(func=_cmd_run)


# ----------------------------------------------------------------------------- demo


def _cmd_demo(args: argparse.Namespace) -> int:
    _check_outputs(args)
    check_scenario_size(args.tasks, args.vehicles, max_tasks=args.max_tasks, option="--tasks")
    table, every = _progress(args)
    with open_web(args) as web:  # a port taken fails before a journal is made
        journal = open_journal(args, "demo")
        if not args.quiet:
            print(
                f"mrta demo: {args.vehicles} stub vehicles, {args.tasks} generated tasks "
                f"(seed {args.seed}), speedup {args.speedup:g}",
                file=sys.stderr,
            )
        with _closing(journal):
            result = _demo(args, journal, table, every, web_hook(web, args))
    return _finish(args, result)


def _demo(args, journal, table, every, on_state=None):
    from uav_bridge.demo import DemoOptions, run_demo

    return run_demo(
        DemoOptions(
            vehicles=args.vehicles,
            tasks=args.tasks,
            seed=args.seed,
            speedup=args.speedup,
            autopilot=args.autopilot,
            loss=args.loss,
            drop={v: m for v, m, _ in args.drop},
            returns={v: b for v, _, b in args.drop if b is not None},
            refuse=tuple(args.refuse),
            reserve_km=args.reserve,
            lost_timeout_s=args.lost_timeout,
            timeout_s=args.timeout,
            fleet=fleet_from_args(args, args.vehicles),
            lead_min=args.lead_time,
            confirm_by_progress=args.confirm == "progress",
            battery_swap=args.battery_swap,
            swap_confirmed=_confirmations(args),
            journal=journal,
            signing_key=key_from_args(args),
            silent_margin_min=args.silent_margin,
            method=args.method,
            warn=_warn,
            on_state=on_state,
            stubs=args.stubs,
            pin_cores=not args.no_pin,
        ),
        progress=table,
        progress_s=every,
    )


def add_method_option(p: argparse.ArgumentParser) -> None:
    """``--method``: the decentralized methods an agent can fly."""
    from mission.methods import METHODS

    p.add_argument(
        "--method",
        choices=[m for m in sorted(METHODS) if m in ("dec", "dec-plus", "rnd")],
        default="dec-plus",
        help="dec: Dec-MRTA (the paper); dec-plus: Dec-MRTA with load-gated deadline urgency "
        "and whole shared sorties when the fleet is overloaded (see README); "
        "rnd: random feasible task (default: dec-plus)",
    )


def _speedup(text: str) -> float:
    value = positive(text)
    if not 1 <= value <= 1000:
        raise argparse.ArgumentTypeError(f"{text} must be in 1..1000")
    return value


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="the whole loop with no hardware: stub vehicles fly a generated flood scenario",
        description=(
            "Start N software MAVLink vehicles in this process on free loopback ports, generate "
            "the flood scenario of 'mrta simulate --generate TASKS --seed S', and fly it with the "
            "code of 'mrta run', faster than real time. Shows a live table per vehicle on "
            "stderr, ends with the summary (the keys of 'mrta simulate --json') and a PNG map "
            "of the routes flown. The defaults take about a minute."
        ),
        epilog="example: mrta demo --vehicles 10 --tasks 100 --speedup 200",
    )
    p.add_argument(
        "--vehicles", type=positive_int, default=10, metavar="N", help="stub vehicles (default: 10)"
    )
    p.add_argument(
        "--tasks",
        type=positive_int,
        default=100,
        metavar="N",
        help="generated tasks (default: 100)",
    )
    p.add_argument(
        "--max-tasks",
        type=positive_int,
        default=DEFAULT_MAX_TASKS,
        metavar="N",
        help="refuse more than N generated tasks, before any memory is taken "
        f"(default: {DEFAULT_MAX_TASKS})",
    )
    p.add_argument(
        "--speedup",
        type=_speedup,
        default=200.0,
        metavar="K",
        help="simulated time runs K times real time, 1..1000 (default: 200)",
    )
    p.add_argument(
        "--seed",
        type=seed,
        default=0,
        help="seed of the scenario generator and of the methods' random choices (default: 0)",
    )
    add_method_option(p)
    p.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot"),
        default="px4",
        help="wire flavour of the stub vehicles (default: px4)",
    )
    _add_lead(p, DEMO_LEAD_MIN)
    _add_confirm(p)
    f = p.add_argument_group("faults")
    f.add_argument(
        "--loss",
        type=_probability,
        default=0.0,
        metavar="P",
        help="packet loss on every link, each way (default: 0)",
    )
    f.add_argument(
        "--drop",
        type=_vehicle_minutes,
        action="append",
        default=[],
        metavar="VEHICLE:MIN[:BACK]",
        help="vehicle VEHICLE goes silent (lost link) after MIN mission minutes, and talks "
        "again at minute BACK if given; repeatable",
    )
    f.add_argument(
        "--refuse",
        type=positive_int,
        action="append",
        default=[],
        metavar="VEHICLE",
        help="vehicle refuses every mission upload",
    )
    p.add_argument(
        "--stubs",
        choices=("process", "thread"),
        default="process",
        help="where the stub vehicles run: 'process', a process of their own, as real "
        "vehicles do not share the ground station's CPU; 'thread', in this process "
        "(slower from tens of vehicles: the stubs and the agents share one interpreter) "
        "(default: process)",
    )
    p.add_argument(
        "--no-pin",
        action="store_true",
        help="with --stubs process, let the system place both processes on any core; "
        "without it (2 cores or more) the stubs run on one core and this program's threads "
        "on another, which at 100 vehicles brought the median decision-to-ACK time from "
        "1340 to 170-280 ms: threads of one Python program spread over several cores wait "
        "for each other's interpreter lock",
    )
    _add_fleet(p)
    _add_output(p, "mrta-demo-routes.png")
    add_journal_options(p, "demo")
    add_web_options(p)
    p.set_defaults(func=_cmd_demo)


def add_parser(sub) -> None:
    _add_run(sub)
    _add_demo(sub)
