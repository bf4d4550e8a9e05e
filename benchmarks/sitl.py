"""SITL against the stub: uploads, decision -> new target, a whole run (prints JSON).

Real autopilots (ArduCopter SITL at speedup 10, PX4 SIH at PX4_SIM_SPEED_FACTOR 5,
which runs ~4.7x on 2 cores; tests/sitl.py) against sim_stub vehicles of the same
flavour and speedup, measured in the same run; every ratio is SITL / stub.

1. Upload round trip: `--uploads` uploads of the same 6-item mission
   (``build_mission``, targets near home), verified by read-back, to one vehicle
   on the ground; median / p95 of ``UploadReport.seconds``. The first upload
   (ArduCopter answers MAV_MISSION_NO_SPACE for ~0.2 s after the first client
   connects) is retried and not counted.
2. Decision -> new target: take off with a mission to victim A (300 m north);
   ~200 m from A, ``take_over`` with a mission to B (250 m east). Wall seconds
   from the call to (a) ``take_over`` returning (start acknowledged,
   MISSION_CURRENT showing it) and (b) the track (position polled at 20 Hz,
   heading from the last point >= 8 m back) pointing at B within 45 degrees;
   also in mission seconds (wall x nominal speedup). `--repeats` times, a fresh
   vehicle each (the first one also serves part 1).
3. A whole run: ``mrta run --json --quiet`` (a subprocess, the options of
   tests/test_sitl_run.py) with 2 vehicles over `--victims` victims: wall time,
   tasks done, uploads, decision point -> MISSION_ACK (ms, median / p95).

Skipped (a "skipped" reason in the JSON) when the SITL binaries are absent.

    python benchmarks/sitl.py [--autopilot ardupilot|px4|both] [--uploads 20]
                              [--repeats 2] [--victims 6] [--skip-run]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The repository root, not benchmarks/ (whose allocator.py would shadow the package).
sys.path[0] = str(Path(__file__).resolve().parents[1])

from sim_stub import Swarm  # noqa: E402
from tests.sitl import ARDUCOPTER, HOME, PX4_DIR, sitl  # noqa: E402
from tests.sitl_observer import metres  # noqa: E402
from uav_bridge import Connection, build_mission  # noqa: E402
from uav_bridge.mission_protocol import MissionNoSpaceError  # noqa: E402
from uav_bridge.takeover import take_over  # noqa: E402

SPEEDUP = {"ardupilot": 10.0, "px4": 5.0}
#: Victims of the whole run around home: (north m, east m), as tests/test_sitl_run.py.
OFFSETS = [(180, 0), (0, 200), (-160, 60), (120, -150), (-90, -180), (220, 160)]


def _log(msg: str) -> None:
    print(f"[sitl] {msg}", file=sys.stderr, flush=True)


def _offset(north_m: float, east_m: float) -> tuple[float, float]:
    return (
        HOME[0] + north_m / 111_320.0,
        HOME[1] + east_m / (111_320.0 * math.cos(math.radians(HOME[0]))),
    )


A = _offset(300.0, 0.0)
B = _offset(0.0, 250.0)


def _missing(autopilot: str) -> str | None:
    exe = ARDUCOPTER if autopilot == "ardupilot" else PX4_DIR / "bin" / "px4"
    return None if os.access(exe, os.X_OK) else f"{autopilot} SITL not found at {exe}"


def _p95(values: list[float]) -> float:
    """Nearest rank: the 19th of 20, the larger of 2."""
    ordered = sorted(values)
    return ordered[math.ceil(0.95 * len(ordered)) - 1]


def _stats(values: list[float], digits: int = 4) -> dict:
    if not values:
        return {"count": 0}
    return {
        "count": len(values),
        "median": round(statistics.median(values), digits),
        "p95": round(_p95(values), digits),
        "min": round(min(values), digits),
        "max": round(max(values), digits),
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 3) if a is not None and b else None


@contextlib.contextmanager
def _vehicles(where: str, autopilot: str, n: int):
    """URLs of `n` vehicles: SITL instances or stub vehicles, same flavour and speedup."""
    if where == "sitl":
        with sitl(autopilot, n, speedup=SPEEDUP[autopilot]) as vs:
            yield [v.url for v in vs]
    else:
        with Swarm(n, autopilot=autopilot, speedup=SPEEDUP[autopilot], home=HOME[:2]) as swarm:
            yield [url for _, url in swarm.endpoints]


def _wait(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _bearing(lat1, lon1, lat2, lon2) -> float:
    dn = (lat2 - lat1) * 111_320.0
    de = (lon2 - lon1) * 111_320.0 * math.cos(math.radians(lat1))
    return math.degrees(math.atan2(de, dn))


# ------------------------------------------------------------------ 1. upload round trip


def _upload_mission(autopilot: str):
    """6 items: ArduPilot one target from the ground (home, take-off, ...); PX4 two, in flight."""
    if autopilot == "ardupilot":
        targets, on_ground = [_offset(60, 0)], True
    else:
        targets, on_ground = [_offset(60, 0), _offset(0, 60)], False
    m = build_mission(
        targets,
        autopilot=autopilot,
        depot=HOME[:2],
        task_ids=list(range(1, len(targets) + 1)),
        on_ground=on_ground,
    )
    assert len(m) == 6, len(m)
    return m


def _uploads(v, autopilot: str, n: int) -> list[float]:
    mission = _upload_mission(autopilot)
    deadline = time.monotonic() + 20.0
    while True:  # not counted: ArduCopter's NO_SPACE right after the first connect
        try:
            v.upload_mission(mission, verify=True)
            break
        except MissionNoSpaceError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    seconds = []
    for _ in range(n):
        report = v.upload_mission(mission, verify=True)
        assert report.verified
        seconds.append(report.seconds)
    return seconds


# ------------------------------------------------------------- 2. decision -> new target


def _takeover(v, autopilot: str) -> dict:
    _wait(lambda: v.telemetry.home is not None and v.telemetry.lat, 60, "a position")
    first = 1 if autopilot == "ardupilot" else 0
    to_a = build_mission([A], autopilot=autopilot, depot=HOME[:2], task_ids=[1])
    take_over(v, to_a, start_seq=first, arm_timeout=60)
    a_wp = to_a.release_of(1) - 1
    _wait(
        lambda: (
            v.telemetry.mission_current == a_wp
            and metres(*A, v.telemetry.lat, v.telemetry.lon) < 200
            and (v.telemetry.relative_alt_m or 0) > 5
        ),
        120,
        "the flight to A",
    )
    to_b = build_mission([B], autopilot=autopilot, depot=HOME[:2], task_ids=[2], on_ground=False)
    from_a = metres(*A, v.telemetry.lat, v.telemetry.lon)
    t0 = time.perf_counter()
    report = take_over(v, to_b, start_seq=first)
    returned = time.perf_counter() - t0
    t = v.telemetry
    track = [(t.lat, t.lon)]
    turned = None
    deadline = time.monotonic() + 60
    while turned is None and time.monotonic() < deadline:
        time.sleep(0.05)
        t = v.telemetry
        track.append((t.lat, t.lon))
        old = next((p for p in reversed(track) if metres(*p, t.lat, t.lon) >= 8), None)
        if old is not None:
            heading = _bearing(*old, t.lat, t.lon)
            to_target = _bearing(t.lat, t.lon, *B)
            if abs((heading - to_target + 180) % 360 - 180) < 45:
                turned = time.perf_counter() - t0
    return {
        "from_a_m": round(from_a, 1),
        "returned_s": returned,
        "started_s": report.started - t0,
        "upload_s": report.upload_s,
        "turned_s": turned,
    }


def _vehicle_part(where: str, autopilot: str, uploads: int, repeats: int) -> dict:
    """Part 1 on the first vehicle, part 2 on it and `repeats` - 1 fresh ones."""
    upload_s: list[float] = []
    runs: list[dict] = []
    for k in range(max(1, repeats)):
        with _vehicles(where, autopilot, 1) as (url,), Connection([url]) as conn:
            v = conn.wait_vehicles(1, timeout=30)[0]
            if k == 0 and uploads:
                upload_s = _uploads(v, autopilot, uploads)
                med = statistics.median(upload_s)
                _log(f"{autopilot} {where}: {uploads} uploads, median {med:.4f} s")
            if k < repeats:
                runs.append(_takeover(v, autopilot))
                _log(f"{autopilot} {where}: take-over {k + 1}/{repeats}: {runs[-1]}")
    speedup = SPEEDUP[autopilot]
    returned = [r["returned_s"] for r in runs]
    turned = [r["turned_s"] for r in runs if r["turned_s"] is not None]
    return {
        "upload_s": _stats(upload_s),
        "takeover": {
            "repeats": len(runs),
            "from_a_m": [r["from_a_m"] for r in runs],
            "returned_wall_s": _stats(returned, 3),
            "turned_wall_s": _stats(turned, 3),
            "turned_missed": len(runs) - len(turned),
            "returned_mission_s": _stats([s * speedup for s in returned], 2),
            "turned_mission_s": _stats([s * speedup for s in turned], 2),
            "upload_in_takeover_s": _stats([r["upload_s"] for r in runs], 3),
        },
    }


# --------------------------------------------------------------------- 3. a whole run


def _victims_csv(path: Path, n: int) -> None:
    rows = []
    for k, (north, east) in enumerate(OFFSETS[:n]):
        lat, lon = _offset(north, east)
        rows.append(f"{k + 1},{lat:.7f},{lon:.7f},90\n")
    path.write_text("id,lat,lon,deadline_min\n" + "".join(rows))


def _run(where: str, autopilot: str, victims: int) -> dict:
    speedup = SPEEDUP[autopilot]
    with tempfile.TemporaryDirectory(prefix="mrta-bench-sitl-") as tmp:
        tasks = Path(tmp) / "victims.csv"
        _victims_csv(tasks, victims)
        with _vehicles(where, autopilot, 2) as urls:
            cmd = [sys.executable, "-m", "uav_bridge.cli", "run"]
            for url in urls:
                cmd += ["--connect", url]
            cmd += [
                "--tasks", str(tasks),
                "--speedup", f"{speedup:g}",
                "--speed", "36",
                "--range", "3",
                "--reserve", "0.5",
                "--payload", "2",
                "--wait", "30",
                "--timeout", "420",
                "--json", "--quiet",
            ]  # fmt: skip
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=480)
            wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"wall_s": round(wall, 2), "error": proc.stderr[-1500:]}
    out = json.loads(proc.stdout)
    live = out["live"]
    ack = live["point_to_ack_ms"]
    return {
        "wall_s": round(wall, 2),
        "ended": live["ended"],
        "mission_min": round(live["mission_min"], 2),
        "tasks_done": out["tasks_done"],
        "tasks_total": out["tasks_total"],
        "uploads": sum(v["uploads"] for v in live["vehicles"]),
        "point_to_ack_ms_median": round(ack["median"], 1),
        "point_to_ack_ms_p95": round(ack["p95"], 1),
    }


# ----------------------------------------------------------------------------- main


def bench(autopilot: str, args) -> dict:
    reason = _missing(autopilot)
    if reason:
        return {"skipped": reason}
    out: dict = {"speedup": SPEEDUP[autopilot]}
    parts = {w: _vehicle_part(w, autopilot, args.uploads, args.repeats) for w in ("sitl", "stub")}
    up = {w: parts[w]["upload_s"] for w in parts}
    out["upload"] = {
        "items": 6,
        "verified": True,
        "sitl_s": up["sitl"],
        "stub_s": up["stub"],
        "ratio_median": _ratio(up["sitl"].get("median"), up["stub"].get("median")),
        "ratio_p95": _ratio(up["sitl"].get("p95"), up["stub"].get("p95")),
    }
    tk = {w: parts[w]["takeover"] for w in parts}
    out["decision_to_new_target"] = {
        "sitl": tk["sitl"],
        "stub": tk["stub"],
        "ratio_returned_median": _ratio(
            tk["sitl"]["returned_wall_s"].get("median"), tk["stub"]["returned_wall_s"].get("median")
        ),
        "ratio_turned_median": _ratio(
            tk["sitl"]["turned_wall_s"].get("median"), tk["stub"]["turned_wall_s"].get("median")
        ),
    }
    if not args.skip_run:
        run = {}
        for where in ("sitl", "stub"):
            run[where] = _run(where, autopilot, args.victims)
            _log(f"{autopilot} {where}: run {run[where]}")
        run["victims"] = args.victims
        run["ratio_wall"] = _ratio(run["sitl"]["wall_s"], run["stub"]["wall_s"])
        out["run"] = run
    return out


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], epilog="Run: python benchmarks/sitl.py"
    )
    p.add_argument("--autopilot", choices=("ardupilot", "px4", "both"), default="ardupilot")
    p.add_argument("--uploads", type=int, default=20, help="measured uploads (default 20)")
    p.add_argument("--repeats", type=int, default=2, help="take-overs each (default 2)")
    p.add_argument("--victims", type=int, default=6, choices=range(1, 7), metavar="1..6")
    p.add_argument("--skip-run", action="store_true", help="no whole `mrta run`")
    args = p.parse_args()
    t0 = time.perf_counter()
    autopilots = ("ardupilot", "px4") if args.autopilot == "both" else (args.autopilot,)
    results = {a: bench(a, args) for a in autopilots}
    print(
        json.dumps(
            {
                "benchmark": "sitl",
                "ratios": "SITL / stub, same flavour and speedup, same run",
                "results": results,
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
