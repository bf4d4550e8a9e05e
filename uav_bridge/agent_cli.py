"""``mrta agent`` (one vehicle, one process, peers over Zenoh) and ``mrta watch``.

``mrta agent`` is ``mrta run`` for one vehicle: the same agent and the same
books (:func:`uav_bridge.live.run_live`), but its peers are other processes
(other ground stations, or companion computers) reached over a
:class:`~uav_bridge.zenoh_bus.ZenohBus` on the endpoints given. Tasks come from
a file (every agent with the file announces them; a task is known once), or
from its peers' notices. A restarted agent asks its peers first: it gets the
swarm's mission clock, the tasks, its peers' states and its own last state
(what it claimed and delivered), and goes on from there: what its vehicle did
meanwhile is read from its MISSION_CURRENT (a release past is booked once) and
the flight it is still on is taken over (:mod:`uav_bridge.rejoin`); a vehicle
whose flight is not its own any more is brought home (RTL) and rejoins after a
refill.

``mrta watch`` only listens: a live table of any swarm it can reach (states
heard directly, and every peer's view of the others by asking it, since Zenoh
peers do not forward for each other).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time

from mission.argtypes import lat_lon, non_negative, positive, seed
from mission.cli import fleet_from_args

__all__ = ["add_parser", "add_peer_options", "open_bus", "watch_lines"]

#: Wall seconds a new session waits for its peers' answer (the swarm's state).
CATCH_UP_S = 1.5


def _endpoint(text: str) -> str:
    from uav_bridge.zenoh_bus import check_endpoint

    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_peer_options(p: argparse.ArgumentParser, *, required: bool) -> None:
    """``--peer``, ``--listen``, ``--swarm``, ``--peer-config``: the Zenoh session."""
    g = p.add_argument_group("peers (Zenoh)")
    g.add_argument(
        "--peer",
        action="append",
        default=[],
        required=required,
        type=_endpoint,
        metavar="ENDPOINT",
        help="a peer to connect to, proto/host:port (tcp/127.0.0.1:7447); repeatable. "
        "Nothing is sent beyond the endpoints given: multicast scouting and gossip are off "
        "(default: none)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        type=_endpoint,
        metavar="ENDPOINT",
        help="an endpoint to listen on for peers, e.g. tcp/127.0.0.1:7448; repeatable "
        "(default: none)",
    )
    g.add_argument(
        "--swarm",
        default="mrta",
        metavar="NAME",
        help="the swarm's name: its key prefix, so that two swarms on one network do not "
        "hear each other (default: mrta)",
    )
    g.add_argument(
        "--peer-config",
        metavar="FILE",
        help="a Zenoh JSON5 configuration file, for TLS (tls/ endpoints, certificates) or "
        "user/password authentication; --peer and --listen replace its endpoints "
        "(default: none)",
    )


def open_bus(args, agent: int | None):
    """The :class:`~uav_bridge.zenoh_bus.ZenohBus` of these options, caught up with its peers."""
    from uav_bridge.zenoh_bus import ZenohBus

    bus = ZenohBus(
        listen=args.listen,
        connect=args.peer,
        swarm=args.swarm,
        agent=agent,
        config_file=args.peer_config,
    )
    if args.peer:
        # Peers may still be starting: ask until one answers, for a moment.
        end = time.monotonic() + CATCH_UP_S
        while not bus.catch_up(0.3) and time.monotonic() < end:
            time.sleep(0.05)
    return bus


def _await_start(bus, seconds: float, stop: threading.Event | None = None) -> None:
    """Wait for a peer to tell the swarm's mission start (``mrta run --agents process``
    starts the clock once every agent has its vehicle and its session up, and hears
    every other), or for `stop` (SIGTERM: the run gave up on the start, a peer could
    not join)."""
    end = time.monotonic() + seconds
    while bus.mission_start is None:
        if stop is not None and stop.is_set():
            raise InterruptedError("stopped before the mission start: nothing flown")
        if time.monotonic() > end:
            raise TimeoutError(f"no mission start from the peers within {seconds:g} s")
        bus.catch_up(0.3)
        time.sleep(0.05)


def _restorer(bus, kept: list):
    """``before_start``: the agent goes on from its previous process's last state,
    and takes over the flight its vehicle is on (:mod:`uav_bridge.rejoin`).

    The agent is put in `kept` (for :func:`_samples`).
    """
    from uav_bridge.rejoin import take_over_flight

    def before_start(agents) -> None:
        a = agents[0]
        kept.append(a)
        own = bus.latest(a.id)
        # Larger than any seq an earlier process of this agent published, even if
        # no peer answered: peers keep only a newer state.
        a._seq = max(own.seq if own is not None else 0, int(time.time() * 1000))
        if own is not None and own.delivered:
            a.delivered = sorted(set(a.delivered) | set(own.delivered))
            a._log(
                f"rejoins the swarm: {len(own.delivered)} earlier deliveries kept "
                f"(tasks {', '.join(str(t) for t, _ in own.delivered)})"
            )
        elif own is not None:
            a._log("rejoins the swarm")
        # What its vehicle did meanwhile, and the flight it is still on.
        take_over_flight(a, own)

    return before_start


def _samples(kept: list):
    """``before_end``: the agent's raw timings and track in the summary, so that a
    ground station running agents as processes (``mrta run --agents process``)
    can merge them as a run with threads would."""

    def before_end(result) -> None:
        for a in kept:
            result.live["samples"] = {
                "vehicle": a.id,
                "decision_ms": list(a.decision_ms),
                "point_to_ack_ms": list(a.point_to_ack_ms),
                "track": list(a.track),
            }

    return before_end


def _journal_name() -> str:
    # Agents of one ground station start within the same second: the pid keeps
    # their default journals apart.
    return f"agent-{os.getpid()}"


def _stop_on_term(stop: threading.Event) -> None:
    """SIGTERM ends the run as a stop does (vehicles in the air sent home, summary printed)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())


def _cmd_agent(args: argparse.Namespace) -> int:
    from pathlib import Path

    from allocator.matching import load_solver
    from mission.domain import Scenario, TaskSet
    from mission.geodesy import LocalFrame
    from mission.geoinput import load_tasks
    from uav_bridge.fleet_link import connect_fleet, vehicle_home
    from uav_bridge.journal_cli import open_journal
    from uav_bridge.live import LiveOptions, run_live
    from uav_bridge.live_cli import _check_outputs, _closing, _finish, _progress, fleet_link_options
    from uav_bridge.signing import key_from_args

    # The solver (0.7 s) before the agent joins the swarm, as when every module
    # imported it: paid once its peers are deciding, a late agent started a race
    # for tasks that ended in take-overs in flight (test_agent_restart failed).
    load_solver()
    _check_outputs(args)
    key = key_from_args(args)
    extra = {} if args.horizon is None else {"horizon": args.horizon}
    fleet = fleet_from_args(args, 1)
    sc = None
    if args.tasks is not None:
        if not Path(args.tasks).is_file():
            raise FileNotFoundError(f"{args.tasks}: no such task file")
        try:  # a bad file is refused before the vehicle is touched
            sc = load_tasks(args.tasks, depot_latlon=args.depot, fleet=fleet, **extra)
        except ValueError as exc:
            if args.depot is not None or "no depot" not in str(exc):
                raise
    stop = threading.Event()
    _stop_on_term(stop)
    if args.append_journal and args.journal and Path(args.journal).exists():
        from uav_bridge.journal import Journal

        # Restarted by `mrta run --agents process --resume`: its journal goes on.
        journal = Journal(args.journal, append=True)
    else:
        journal = open_journal(args, _journal_name())
    link = dict(fleet_link_options(args, key), quiet=args.quiet, check_ids=False)
    with _closing(journal), connect_fleet([args.connect], 1, **link) as (_, vehicles):
        depot = args.depot
        if sc is None:
            depot = depot or vehicle_home(vehicles)
            if args.tasks is not None:
                sc = load_tasks(args.tasks, depot_latlon=depot, fleet=fleet, **extra)
            else:
                sc = Scenario(
                    TaskSet([], []), [0.0, 0.0], fleet, name=args.swarm,
                    frame=LocalFrame(*depot), **extra,
                )  # fmt: skip
        with open_bus(args, int(vehicles[0].sysid)) as bus:
            if args.mission_start is None and args.await_start:
                _await_start(bus, args.await_start, stop)
            start = args.mission_start or bus.mission_start or time.time()
            if bus.speedup is not None and abs(bus.speedup - args.speedup) > 1e-9:
                raise ValueError(
                    f"--speedup {args.speedup:g}: the swarm's mission clock runs at {bus.speedup:g}"
                )
            bus.mission_start, bus.speedup = start, args.speedup
            table, every = _progress(args)
            kept: list = []
            result = run_live(
                vehicles,
                sc,
                LiveOptions(
                    speedup=args.speedup,
                    reserve_km=args.reserve,
                    method=args.method,
                    seed=args.seed,
                    timeout_s=args.timeout,
                    progress=table,
                    progress_s=every,
                    lead_min=args.lead_time,
                    confirm_by_progress=args.confirm == "progress",
                    battery_swap=args.battery_swap,
                    task_source=args.tasks,
                    silent_margin_min=args.silent_margin,
                    clock_start=time.monotonic() - (time.time() - start),
                    tasks_from_peers=args.tasks is None,
                    before_start=_restorer(bus, kept),
                    before_end=_samples(kept),
                    journal=journal,
                ),
                bus=bus,
                stop_event=stop,
            )
            result.live["peers"] = {
                "alive_at_end": sorted(bus.alive()),
                "messages_sent": bus.messages,
                "messages_received": bus.received,
            }
    return _finish(args, result)


def _add_agent(sub) -> None:
    from uav_bridge.journal_cli import add_journal_options
    from uav_bridge.live_cli import (
        _add_confirm,
        _add_fleet,
        _add_lead,
        _add_output,
        add_method_option,
    )

    p = sub.add_parser(
        "agent",
        help="one vehicle's Dec-MRTA agent in its own process; peers over Zenoh",
        description=(
            "Connect to one vehicle and run its agent (as 'mrta run' does for each vehicle), "
            "sharing states, claims and deliveries with the agents of other processes or "
            "machines over Zenoh, on the endpoints given only. Tasks come from --tasks (every "
            "agent given the file announces them) or from the peers' notices. A restarted "
            "agent catches up from its peers (mission clock, tasks, its own claims and "
            "deliveries), "
            "books the releases its vehicle made meanwhile (MISSION_CURRENT) and takes over the "
            "flight it is still on (else brings it home). Peers see an agent's process "
            "leave at once (Zenoh liveliness) and hold its claims as a silent vehicle's "
            "(--silent-margin) before re-serving them."
        ),
        epilog="example: mrta agent --connect udpin:127.0.0.1:14540 --listen "
        "tcp/127.0.0.1:7448 --peer tcp/127.0.0.1:7447 --tasks victims.csv",
    )
    p.add_argument(
        "--connect", required=True, metavar="URL", help="the vehicle's link (as 'mrta run')"
    )
    p.add_argument(
        "--tasks",
        metavar="FILE",
        help="tasks, GeoJSON or CSV as 'mrta run' (default: none, the peers' notices; the run "
        "then lasts until the horizon)",
    )
    p.add_argument(
        "--depot",
        type=lat_lon,
        metavar="LAT,LON",
        help="depot; give every agent of a swarm the same (default: the file's, else the "
        "vehicle's home)",
    )
    p.add_argument(
        "--mission-start",
        type=non_negative,
        metavar="EPOCH",
        help="wall-clock time (Unix seconds) of mission minute 0 (default: the swarm's, from "
        "its peers; now if none answers)",
    )
    p.add_argument(
        "--await-start",
        type=non_negative,
        default=0.0,
        metavar="S",
        help="without --mission-start, wait up to S seconds for a peer to tell the mission "
        "start, once connected (a ground station starting the swarm's clock when every agent "
        "is up); 0: take the swarm's if a peer answers at once, else now (default: 0)",
    )
    p.add_argument(
        "--horizon", type=positive, metavar="MIN", help="mission length, minutes (default: 300)"
    )
    p.add_argument(
        "--speedup",
        type=positive,
        default=1.0,
        metavar="K",
        help="the vehicle's clock runs K times real time (default: 1)",
    )
    add_method_option(p)
    p.add_argument("--seed", type=seed, default=0, help="seed of random choices (default: 0)")
    p.add_argument(
        "--wait",
        type=positive,
        default=10.0,
        metavar="S",
        help="seconds to wait for its heartbeat (default: 10)",
    )
    p.add_argument(
        "--fix-timeout",
        type=positive,
        default=120.0,
        metavar="S",
        help="then seconds to wait for its GPS fix and EKF origin (default: 120)",
    )
    _add_lead(p, 0.0)
    _add_confirm(p)
    _add_fleet(p)
    _add_output(p, None)
    add_journal_options(p, "agent-<pid>")
    p.add_argument(
        "--append-journal",
        action="store_true",
        help="if the --journal file exists, append to it (an agent restarted by 'mrta run "
        "--agents process --resume'); without it an existing file is refused",
    )
    add_peer_options(p, required=False)
    p.set_defaults(func=_cmd_agent)


# ----------------------------------------------------------------------------- watch


def watch_lines(bus, view) -> list[str]:
    """The watch table: one line per agent heard of, from `view` (a PeerView) and `bus`."""
    alive = bus.swarm_alive()
    now = None
    if bus.mission_start is not None and bus.speedup:
        now = (time.time() - bus.mission_start) * bus.speedup / 60.0
    _, _, tasks = view.snapshot()
    delivered = view.delivered()
    head = (
        "mission   ?   min" if now is None else f"mission {now:6.1f} min"
    ) + f"   tasks known {len(tasks)}, delivered {len(delivered)}; agents alive {len(alive)}"
    lines = [head, f"{'agent':>5}  {'status':<7} {'alive':<5} {'task':>9} {'kits':>4} {'done':>4}"]
    for agent, s in sorted(view.states.items()):
        task = "-" if s.claim is None else str(s.claim)
        if s.next_claim is not None:
            task += f">{s.next_claim}"
        # Its process gone, not yet said by a state: its token is what tells.
        status = "gone" if s.status == "active" and agent not in alive else s.status
        lines.append(
            f"{agent:>5}  {status:<7} {'yes' if agent in alive else 'no':<5} {task:>9} "
            f"{s.payload:>4} {len(s.delivered):>4}"
        )
    return lines


def _cmd_watch(args: argparse.Namespace) -> int:
    import math

    from uav_bridge.peers import PeerView
    from uav_bridge.web_cli import open_web

    if args.web is not None and args.depot is None:
        raise ValueError(
            "--web needs --depot LAT,LON: positions on the swarm's bus are km from its depot"
        )
    with open_web(args) as server, open_bus(args, None) as bus:
        view = PeerView(0, peer_timeout_s=math.inf)
        bus.subscribe(view.receive, heard=view.heard)
        bus.on_peer_lost(lambda agent: view.lose(agent, 0.0))
        bus.catch_up(CATCH_UP_S)
        if server is not None:
            _serve_view(server, bus, view, args)
        end = None if args.duration is None else time.monotonic() + args.duration
        tty = sys.stdout.isatty()
        shown = 0
        while True:
            lines = watch_lines(bus, view)
            up = f"\x1b[{shown}F" if tty and shown else ""
            sys.stdout.write(up + "".join(f"\x1b[2K{x}\n" if tty else f"{x}\n" for x in lines))
            sys.stdout.flush()
            shown = len(lines)
            if end is not None and time.monotonic() >= end:
                return 0
            time.sleep(args.interval)
            # Peers do not forward each other's messages: ask them what they know.
            bus.catch_up(min(1.0, args.interval))


def _serve_view(server, bus, view, args: argparse.Namespace) -> None:
    """The live map of a swarm this process does not fly, from its peer view alone."""
    from mission.geodesy import LocalFrame
    from uav_bridge.web_state import state_from_view

    frame = LocalFrame(*args.depot)

    def source() -> dict:  # on the server's broadcaster thread
        now = 0.0
        if bus.mission_start is not None and bus.speedup:
            now = (time.time() - bus.mission_start) * bus.speedup / 60.0
        return state_from_view(view, frame, now, args.horizon, tiles=args.tiles)

    view.on_change(server.wake)  # a delivery or a vehicle lost: at once
    server.attach(source)


def _add_watch(sub) -> None:
    p = sub.add_parser(
        "watch",
        help="read-only live table of a swarm's agents, over Zenoh",
        description=(
            "Join a swarm's Zenoh peers without speaking for any vehicle and print a table of "
            "its agents (status, alive, task and next task, kits, deliveries) every --interval "
            "seconds; it never publishes anything on the swarm."
        ),
        epilog="example: mrta watch --peer tcp/127.0.0.1:7447",
    )
    add_peer_options(p, required=True)
    p.add_argument(
        "--interval",
        type=positive,
        default=1.0,
        metavar="S",
        help="seconds between tables (default: 1)",
    )
    p.add_argument(
        "--duration",
        type=non_negative,
        metavar="S",
        help="stop after S seconds (0: one table) (default: until Ctrl-C)",
    )
    from uav_bridge.web_cli import add_web_options

    add_web_options(p)
    p.add_argument(
        "--depot",
        type=lat_lon,
        metavar="LAT,LON",
        help="the swarm's depot, for the live map (positions on the bus are km from it) "
        "(default: none; needed with --web)",
    )
    p.add_argument(
        "--horizon",
        type=positive,
        default=300.0,
        metavar="MIN",
        help="mission minutes the live map's timeline spans (default: 300)",
    )
    p.set_defaults(func=_cmd_watch)


def add_parser(sub) -> None:
    _add_agent(sub)
    _add_watch(sub)
