"""``mrta demo``: the whole loop on this machine, no hardware.

Starts N software vehicles (:class:`sim_stub.Swarm`, on free loopback ports, in a
process of their own unless asked to share this one) at the depot of a generated
flood scenario, exactly the one ``mrta simulate --generate N --seed S`` uses
(:func:`mission.generator.generate`), connects to them with the bridge like any
MAVLink vehicle and runs the code of ``mrta run`` (:func:`uav_bridge.live.run_live`)
against them. The stubs fly `speedup` times faster than real time, and so does the
mission clock.

The stubs are set up like the simulator's robots: the fleet's cruise speed,
full range (battery), payload and turnaround. Faults can be injected to see
the loop cope: packet loss, a vehicle going silent, a vehicle refusing missions.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from allocator.matching import load_solver
from mission.domain import Fleet
from mission.generator import generate
from uav_bridge.cpu_pinning import pinned, two_cores
from uav_bridge.live import LiveOptions, LiveResult, run_live
from uav_bridge.signing import start_signing
from uav_bridge.silent import SILENT_MARGIN_MIN

__all__ = ["DemoOptions", "run_demo"]


@dataclass(frozen=True)
class DemoOptions:
    """Settings of ``mrta demo`` (see its ``--help``).

    Parameters
    ----------
    vehicles, tasks, seed : int
        Swarm size, generated tasks and the generator's (and methods') seed.
    speedup : float
        Simulated seconds per wall-clock second (1..1000).
    autopilot : {"px4", "ardupilot"}
    loss : float
        Packet loss on every vehicle link, each way.
    drop : dict sysid -> mission minutes
        Vehicles that go silent (lost link) after that many mission minutes.
    returns : dict sysid -> mission minute
        Dropped vehicles whose link comes back then.
    refuse : tuple of sysid
        Vehicles that refuse every mission upload.
    reserve_km : float
        Range kept back by the battery model.
    lost_timeout_s : float
        Wall seconds without heartbeat before a vehicle counts as lost.
    timeout_s : float or None
        Wall-clock limit of the run.
    lead_min : float
        Mission minutes before reaching its task at which an agent decides and
        uploads its next one (0: at the release item).
    confirm_by_progress : bool
        Also count MISSION_CURRENT moving past a release item as its report
        (``mrta demo --confirm progress``); False: MISSION_ITEM_REACHED only.
    signing_key : bytes or None
        MAVLink 2 signing (:mod:`uav_bridge.signing`): the stubs boot unsigned and
        are keyed with SETUP_SIGNING (ArduPilot flavour only).
    silent_margin_min : float
        Mission minutes a silent vehicle keeps its task after its expected
        arrival there (:mod:`uav_bridge.silent`).
    method : str
        The agents' decentralized method (``dec``, ``dec-plus`` or ``rnd``).
    stubs : {"thread", "process"}
        Where the stub vehicles run: ``thread``, a thread of this process (the
        default here, for callers that look inside the stubs or run several
        demos side by side); ``process``, a child process of their own
        (:class:`sim_stub.process.SwarmProcess`), as real vehicles do not share
        the ground station's CPU, which ``mrta demo`` chooses unless told
        ``--stubs thread``: the stubs no longer hold the agents' interpreter
        lock, and take a core of their own.
    pin_cores : bool
        With ``stubs="process"`` on two cores or more: the stubs' process on one
        core and this run's threads on another (:mod:`uav_bridge.cpu_pinning`),
        while the demo runs. ``mrta demo`` pins unless told ``--no-pin``.
    """

    vehicles: int = 10
    tasks: int = 100
    seed: int = 0
    speedup: float = 200.0
    autopilot: str = "px4"
    loss: float = 0.0
    drop: dict | None = None
    returns: dict | None = None
    refuse: tuple[int, ...] = ()
    reserve_km: float = 14.0
    method: str = "dec"
    lost_timeout_s: float = 5.0
    peer_latency_s: float = 0.0
    timeout_s: float | None = None
    fleet: Fleet | None = None
    lead_min: float = 0.0
    confirm_by_progress: bool = True
    battery_swap: str = "command"
    swap_confirmed: object = None  # callable(vehicle_id) -> bool, for "confirm"
    journal: object = None  # an open uav_bridge.journal.Journal, or None
    signing_key: bytes | None = None
    silent_margin_min: float = SILENT_MARGIN_MIN
    warn: object = None  # callable(line), as LiveOptions.warn
    on_state: object = None  # callable(source), as LiveOptions.on_state (the live map)
    stubs: str = "thread"
    pin_cores: bool = False


def run_demo(
    options: DemoOptions | None = None,
    *,
    progress=None,
    progress_s: float = 1.0,
    stop_event: threading.Event | None = None,
) -> LiveResult:
    """Generate the scenario, start the stubs, fly it with ``run_live``; return its result."""
    import sim_stub
    from sim_stub import BatteryPack, VehicleConfig
    from sim_stub.process import SwarmProcess
    from uav_bridge.connection import Connection

    o = options or DemoOptions()
    if o.stubs not in ("process", "thread"):
        raise ValueError(f"demo: stubs must be 'process' or 'thread', got {o.stubs!r}")
    if o.vehicles < 1 or o.tasks < 1:
        raise ValueError("demo: --vehicles and --tasks must be at least 1")
    if not (math.isfinite(o.lead_min) and o.lead_min >= 0):
        raise ValueError(f"demo: lead time must be a number of minutes >= 0, got {o.lead_min}")
    if o.signing_key is not None and o.autopilot == "px4":
        raise ValueError(
            "demo: --signing-key needs --autopilot ardupilot (PX4 SITL has no MAVLink signing)"
        )
    fleet = replace(o.fleet or Fleet(), size=o.vehicles)
    scenario = generate(o.tasks, o.seed, fleet=fleet)
    frame = scenario.frame
    speed_ms = fleet.speed * 1000.0 / 60.0
    config = VehicleConfig(
        cruise_speed_ms=speed_ms,
        payload_capacity=fleet.capacity,
        battery=BatteryPack(
            full_range_m=fleet.full_range * 1000.0,
            hover_endurance_s=fleet.full_range * 1000.0 / speed_ms,
        ),
        turnaround_s=fleet.turnaround * 60.0,
        position_delay_s=0.5,
    )
    for sysid in [*(o.drop or {}), *o.refuse]:
        if not 1 <= int(sysid) <= o.vehicles:
            raise ValueError(f"demo: vehicle {sysid} is not in 1..{o.vehicles}")
    # Silences are armed when the mission clock starts (_arm_silences), not when the
    # stubs boot: at speedup 500 the seconds between the two are many mission
    # minutes, and `--drop 1:5` silenced vehicle 1 before its first flight.
    silences = _silences(o)
    cores = two_cores() if o.pin_cores and o.stubs == "process" else None
    extra = {} if o.stubs == "thread" else {"cpu": None if cores is None else cores[1]}
    swarm = (SwarmProcess if o.stubs == "process" else sim_stub.Swarm)(
        o.vehicles,
        **extra,
        autopilot=o.autopilot,
        speedup=o.speedup,
        home=(frame.lat, frame.lon),
        loss=o.loss,
        config=config,
        seed=o.seed,
    )
    # Pinned before the links' and agents' threads start: they take this thread's cores.
    with swarm, pinned(None if cores is None else cores[0]):
        for sysid in o.refuse:
            if o.stubs == "process":
                swarm.refuse_uploads(int(sysid))
            else:
                swarm.vehicle(int(sysid)).refuse_uploads()
        urls = [url for _, url in swarm.endpoints]
        with Connection(urls, lost_timeout=o.lost_timeout_s, signing_key=o.signing_key) as conn:
            vehicles = conn.wait_vehicles(o.vehicles, timeout=15.0)
            start_signing(vehicles, o.signing_key)
            # Wait for every vehicle's position and battery, as an operator would.
            deadline = threading.Event()
            for _ in range(300):
                ready = all(
                    v.telemetry.lat is not None and v.telemetry.battery_fraction is not None
                    for v in vehicles
                )
                if ready or deadline.wait(0.05):
                    break
            load_solver()  # before the mission clock starts (run_live would, after it)
            start = time.monotonic()
            _arm_silences(swarm, silences, in_process=o.stubs == "process")
            return run_live(
                vehicles,
                scenario,
                LiveOptions(
                    clock_start=start,
                    speedup=o.speedup,
                    reserve_km=o.reserve_km,
                    method=o.method,
                    seed=o.seed,
                    peer_latency_s=o.peer_latency_s,
                    timeout_s=o.timeout_s,
                    progress=progress,
                    progress_s=progress_s,
                    lead_min=o.lead_min,
                    confirm_by_progress=o.confirm_by_progress,
                    battery_swap=o.battery_swap,
                    swap_confirmed=o.swap_confirmed,
                    journal=o.journal,
                    silent_margin_min=o.silent_margin_min,
                    warn=o.warn,
                    on_state=o.on_state,
                    # The stubs' own count of kits, in the summary and so in the journal.
                    before_end=lambda r: r.live.__setitem__(
                        "stub_kits", stub_kits(swarm.states(), frame, r)
                    ),
                ),
                stop_event=stop_event,
            )


def _silences(o: DemoOptions) -> dict[int, tuple[float, float | None]]:
    """sysid -> (mission seconds to its silence, to its return or None), checked."""
    drop = {int(k): float(m) * 60.0 for k, m in (o.drop or {}).items()}
    back = {int(k): float(m) * 60.0 for k, m in (o.returns or {}).items()}
    for sysid, at in drop.items():
        if not (math.isfinite(at) and at >= 0):
            raise ValueError(f"demo: vehicle {sysid}'s drop minute must be >= 0, got {at / 60:g}")
    for sysid, at in back.items():
        if sysid not in drop:
            raise ValueError(f"demo: vehicle {sysid} comes back but was never dropped")
        if not (math.isfinite(at) and at > drop[sysid]):
            raise ValueError(
                f"demo: vehicle {sysid} must come back after its drop (minute "
                f"{drop[sysid] / 60:g}), got minute {at / 60:g}"
            )
    return {sysid: (at, back.get(sysid)) for sysid, at in drop.items()}


def _arm_silences(
    swarm, silences: dict[int, tuple[float, float | None]], *, in_process: bool
) -> None:
    """Each vehicle's silence from now, in its simulated seconds (mission time: the
    stubs run at the run's speedup); `in_process`: the stubs run in their own process."""
    for sysid, (at, back) in silences.items():
        if in_process:
            swarm.go_silent(sysid, at, back_after_s=back)
        else:
            swarm.vehicle(sysid).go_silent(at, back_after_s=back)


def stub_kits(states, frame, r, radius_km: float = 0.05) -> dict:
    """What the stubs did, not what the agents booked, reconciled with the books.

    Every kit a stub released is one of: the first over a victim whose task is
    booked done (``booked``), the first over a victim whose release was confirmed
    after the deadline (``late``), another over a victim that had had one
    (``wasted``: double releases whose report was lost are counted too), away
    from every victim (``off_target``), or the first over a victim with neither
    a booking nor a late report (``unbooked``: a delivery lost from the books,
    listed by task id with the vehicle and its simulated second).
    """
    task_xy = r.task_xy
    status = dict(zip(r.task_ids, r.task_status, strict=True))
    late = set(r.live.get("late_releases", ()))
    out = {"released": 0, "booked": 0, "late": 0, "wasted": 0, "off_target": 0}
    unbooked: list[dict] = []
    served: set[int] = set()
    for st in states:
        for rel in st.releases:
            out["released"] += 1
            if len(task_xy) == 0:
                out["off_target"] += 1
                continue
            x, y = frame.to_local(rel.lat, rel.lon)
            d = np.hypot(task_xy[:, 0] - float(x), task_xy[:, 1] - float(y))
            k = int(np.argmin(d))
            if d[k] > radius_km:
                out["off_target"] += 1
                continue
            if k in served:
                out["wasted"] += 1
                continue
            served.add(k)
            tid = r.task_ids[k]
            if status[tid] == "done":
                out["booked"] += 1
            elif tid in late:
                out["late"] += 1
            else:
                unbooked.append({"task": tid, "vehicle": st.sysid, "sim_s": rel.sim_time_s})
    out["unbooked"] = unbooked
    return out
