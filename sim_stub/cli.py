"""``mrta stub`` (and ``python -m sim_stub``): N flyable MAVLink vehicles on loopback.

Prints each vehicle's endpoint, then serves until interrupted (Ctrl-C or
SIGTERM, both a clean shutdown with exit status 0) or until ``--duration``
wall seconds have passed. A status line goes to stderr every ``--status-every``
seconds.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from sim_stub.signing import load_key
from sim_stub.swarm import DEFAULT_HOME, Swarm

__all__ = ["add_parser", "build_parser", "main", "run"]


def _lat_lon(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON")
    try:
        lat, lon = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON in degrees") from None
    if not -90 <= lat <= 90:
        raise argparse.ArgumentTypeError(f"latitude {lat} in {text!r} is outside [-90, 90]")
    if not -180 <= lon <= 180:
        raise argparse.ArgumentTypeError(f"longitude {lon} in {text!r} is outside [-180, 180]")
    return lat, lon


def _vehicle_time(unit: str):
    def parse(text: str) -> tuple[int, float]:
        parts = text.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            sysid, value = int(parts[0]), float(parts[1])
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not VEHICLE:{unit}") from None
        if sysid < 1 or not value >= 0:
            raise argparse.ArgumentTypeError(
                f"{text!r}: vehicle must be >= 1 and {unit.lower()} >= 0"
            )
        return sysid, value

    return parse


def _drop(text: str) -> tuple[int, float, float | None]:
    """VEHICLE:MIN[:BACK]: silent from simulated minute MIN, back at minute BACK."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        sysid, start = int(parts[0]), float(parts[1])
        back = float(parts[2]) if len(parts) == 3 else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not VEHICLE:MINUTES[:BACK]") from None
    if sysid < 1 or not start >= 0 or (back is not None and not back > start):
        raise argparse.ArgumentTypeError(
            f"{text!r}: vehicle must be >= 1, minutes >= 0 and BACK after them"
        )
    return sysid, start, back


# The old spelling, kept hidden with its old meaning: simulated seconds.
_dropout = _vehicle_time("SECONDS")


def _seed(text: str) -> int:
    # As mission.argtypes.seed (the stub imports nothing of the bridge).
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 2**32 - 1:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a seed: a whole number from 0 to {2**32 - 1}"
        )
    return value


def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= p <= 1:
        raise argparse.ArgumentTypeError(f"{p} is not a probability in [0, 1]")
    return p


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="N",
        help="number of vehicles, system ids 1..N (default: 1)",
    )
    p.add_argument(
        "--base-port",
        type=int,
        default=14540,
        metavar="PORT",
        help="vehicle k sends to 127.0.0.1:PORT+k-1, where a client listens with "
        "udpin (PX4 SITL convention; 0 picks free ports) (default: 14540)",
    )
    p.add_argument(
        "--autopilot",
        choices=("px4", "ardupilot"),
        default="px4",
        help="wire flavour: PX4 (streams at once, PX4 modes) or ArduPilot "
        "(home at mission seq 0, streams on request) (default: px4)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="K",
        help="simulated seconds per wall second, 1 to 1000 (default: 1)",
    )
    p.add_argument(
        "--home",
        type=_lat_lon,
        default=DEFAULT_HOME,
        metavar="LAT,LON",
        help=f"home (depot) of every vehicle in degrees (default: "
        f"{DEFAULT_HOME[0]},{DEFAULT_HOME[1]})",
    )
    p.add_argument(
        "--spacing",
        type=float,
        default=0.0,
        metavar="M",
        help="place vehicles M metres apart east-west around home (default: 0)",
    )
    p.add_argument(
        "--loss",
        type=_probability,
        default=0.0,
        metavar="P",
        help="packet loss probability in each direction (default: 0)",
    )
    p.add_argument(
        "--loss-in",
        type=_probability,
        default=None,
        metavar="P",
        help="packet loss towards the vehicles only (overrides --loss)",
    )
    p.add_argument(
        "--loss-out",
        type=_probability,
        default=None,
        metavar="P",
        help="packet loss from the vehicles only (overrides --loss)",
    )
    p.add_argument(
        "--latency",
        type=float,
        default=0.0,
        metavar="MS",
        help="added one-way latency in milliseconds (default: 0)",
    )
    p.add_argument(
        "--garbage",
        type=_probability,
        default=0.0,
        metavar="P",
        help="probability that a datagram sent by a vehicle is corrupted (default: 0)",
    )
    p.add_argument(
        "--drop",
        type=_drop,
        action="append",
        default=[],
        metavar="VEHICLE:MIN[:BACK]",
        help="vehicle VEHICLE goes silent (lost link) after MIN minutes of simulated time, "
        "and talks again at minute BACK if given, as in 'mrta demo --drop'; repeatable",
    )
    p.add_argument(
        "--dropout", type=_dropout, action="append", default=[], help=argparse.SUPPRESS
    )  # the old spelling: VEHICLE:SECONDS of simulated time
    p.add_argument("--seed", type=_seed, default=0, help="seed of loss and corruption (default: 0)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S wall seconds (default: run until interrupted)",
    )
    p.add_argument(
        "--status-every",
        type=float,
        default=10.0,
        metavar="S",
        help="print a status line on stderr every S seconds, 0: never (default: 10)",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="ArduPilot flavour: the vehicles hold this MAVLink 2 signing key from boot "
        "(64 hex digits), as if keyed before; they sign, and take only signed messages",
    )
    p.add_argument("--json", action="store_true",
                   help="print the endpoints as one JSON object on stdout")  # fmt: skip


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``mrta stub``."""
    p = subparsers.add_parser(
        "stub",
        help="run software PX4/ArduPilot vehicles on loopback",
        description=(
            "Run N software MAVLink vehicles (PX4 or ArduPilot flavour) on 127.0.0.1 that fly "
            "missions kinematically, with battery and payload. Connect with "
            "udpin:127.0.0.1:PORT (pymavlink) or udpin://127.0.0.1:PORT (MAVSDK). "
            "Stops cleanly on Ctrl-C or SIGTERM."
        ),
    )
    _configure(p)
    p.set_defaults(func=run)
    return p


def _status(swarm: Swarm) -> str:
    states = swarm.states()
    flying = sum(not s.landed for s in states)
    done = sum(len(s.releases) for s in states)
    sim = max(s.sim_time_s for s in states)
    return (
        f"stub: sim {sim / 60:.1f} min, {flying}/{len(states)} airborne, "
        f"{done} kits released, min battery {min(s.battery_percent for s in states)}%"
    )


def run(args: argparse.Namespace) -> int:
    """Start the swarm described by `args` and serve until stopped."""
    if args.duration is not None and not args.duration >= 0:
        raise ValueError(f"--duration must be >= 0, got {args.duration}")
    key = load_key(args.signing_key) if args.signing_key else None
    swarm = Swarm(
        args.vehicles,
        base_port=args.base_port,
        autopilot=args.autopilot,
        speedup=args.speedup,
        home=args.home,
        spacing_m=args.spacing,
        loss=args.loss,
        loss_in=args.loss_in,
        loss_out=args.loss_out,
        latency_ms=args.latency,
        garbage=args.garbage,
        dropouts={**dict(args.dropout), **{v: m * 60.0 for v, m, _ in args.drop}},
        returns={v: b * 60.0 for v, _, b in args.drop if b is not None},
        seed=args.seed,
        signing_key=key,
    )
    stop = threading.Event()
    previous = {}

    def on_signal(signum, frame) -> None:
        stop.set()

    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        swarm.start()
        if args.json:
            print(json.dumps({
                "autopilot": swarm.autopilot,
                "speedup": swarm.speedup,
                "vehicles": [
                    {"sysid": h.sysid, "port": h.port, "pymavlink": h.url, "mavsdk": h.mavsdk_url}
                    for h in swarm
                ],
            }), flush=True)  # fmt: skip
        else:
            for h in swarm:
                print(f"vehicle {h.sysid}: {h.url}  ({h.mavsdk_url})", flush=True)
        print(
            f"stub: {swarm.n} {swarm.autopilot} vehicle(s) at speedup {swarm.speedup:g}; "
            "Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        start = time.monotonic()
        next_status = start + args.status_every if args.status_every > 0 else float("inf")
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - start >= args.duration:
                break
            if now >= next_status:
                print(_status(swarm), file=sys.stderr, flush=True)
                next_status += args.status_every
            stop.wait(0.2)
    finally:
        swarm.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("stub: stopped", file=sys.stderr, flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim_stub",
        description="Software PX4/ArduPilot MAVLink vehicles on loopback (same as 'mrta stub').",
    )
    _configure(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m sim_stub`` (errors as one line, exit 2)."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        return 0
    except (ValueError, OSError) as exc:
        print(f"python -m sim_stub: error: {exc}", file=sys.stderr)
        return 2
