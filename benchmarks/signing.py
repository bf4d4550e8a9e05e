"""Cost of MAVLink 2 signing (prints JSON): the same mission uploads to one ArduPilot-flavour
stub vehicle, unsigned and signed (uav_bridge.signing), taking turns, median of `--rounds`;
and the CPU time to pack and to parse one signed message against an unsigned one.

Run: python benchmarks/signing.py [--rounds 15] [--items 100]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import DEFAULT_HOME, Swarm
from uav_bridge.connection import Connection
from uav_bridge.mission_items import MissionItem
from uav_bridge.signing import make_codec, start_signing

KEY = bytes(range(32))


def _items(n: int) -> list[MissionItem]:
    lat, lon = DEFAULT_HOME
    first = [MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0)]
    return first + [
        MissionItem(
            k, 3, 16, 0, 1, 0.0, 0.0, 0.0, 0.0,
            round((lat + 1e-4 * k) * 1e7), round((lon + 1e-4 * (k % 7)) * 1e7), 20.0,
        )
        for k in range(1, n)
    ]  # fmt: skip


def _uploads(items, rounds: int) -> dict[str, list[float]]:
    """Upload times (ms) to two vehicles at once, one unsigned and one signed, taking
    turns, so that both see the same load on the machine."""
    out: dict[str, list[float]] = {"unsigned": [], "signed": []}
    with (
        Swarm(1, autopilot="ardupilot", speedup=50) as plain_swarm,
        Swarm(1, autopilot="ardupilot", speedup=50) as signed_swarm,
        Connection(plain_swarm.endpoints[0][1], stream_rates={}) as plain,
        Connection(signed_swarm.endpoints[0][1], stream_rates={}, signing_key=KEY) as signed,
    ):
        vehicles = {"unsigned": plain.wait_vehicle(1, 10), "signed": signed.wait_vehicle(1, 10)}
        start_signing([vehicles["signed"]], KEY)
        for _ in range(rounds):
            for name, vehicle in vehicles.items():
                t = time.perf_counter()
                vehicle.upload_mission(items, verify=False)
                out[name].append((time.perf_counter() - t) * 1e3)
    return out


def _codec_us(key: bytes | None, n: int = 20000) -> tuple[float, float]:
    enc = make_codec(key, 255, 190)
    dec = make_codec(key, 1, 1)
    if key is not None:
        dec.signing = mavlink.MAVLinkSigning()
        dec.signing.secret_key = key
        dec.signing.timestamp = enc.signing.timestamp
        dec.signing.allow_unsigned_callback = lambda *_: False
    msg = mavlink.MAVLink_mission_item_int_message(1, 1, 5, 3, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3.0)
    t = time.perf_counter()
    frames = [msg.pack(enc) for _ in range(n)]
    pack = (time.perf_counter() - t) / n * 1e6
    t = time.perf_counter()
    for f in frames:
        dec.parse_buffer(f)
    parse = (time.perf_counter() - t) / n * 1e6
    return pack, parse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--items", type=int, default=100)
    args = ap.parse_args()
    items = _items(args.items)
    times = _uploads(items, args.rounds)
    plain, signed = times["unsigned"], times["signed"]
    pack0, parse0 = _codec_us(None)
    pack1, parse1 = _codec_us(KEY)
    print(json.dumps({
        "items": args.items,
        "rounds": args.rounds,
        "upload_ms_median": {"unsigned": statistics.median(plain),
                             "signed": statistics.median(signed)},
        "ratio_signed_over_unsigned": statistics.median(signed) / statistics.median(plain),
        "per_message_us": {"pack_unsigned": pack0, "pack_signed": pack1,
                           "parse_unsigned": parse0, "parse_signed": parse1},
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
