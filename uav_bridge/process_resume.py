"""``mrta run --agents process --resume JOURNAL``: the whole swarm restarted from its journals.

With threads, ``--resume`` reads one journal (:mod:`uav_bridge.resume`). With
agent processes there is one journal per agent (``<journal>-agentK.journal``,
:func:`uav_bridge.live_process.agent_journals`), and a restarted agent already
knows how to go on from its *last shared state* as its peers tell it
(:func:`uav_bridge.agent_cli._restorer`, :mod:`uav_bridge.rejoin`). When the
ground station and every agent died together (kill -9 of the process group, a
power cut) no peer remembers that state, so the ground station rebuilds it
from the journals before it starts the agents again and answers their
catch-up with it:

- each agent's last state: its deliveries (every journal's, the earliest
  booking of a task kept), its claims still open with their stamps (so the
  flight its vehicle is on is adopted with the same claim keys: no double
  claim), and its kits (capacity less its deliveries since its last battery
  swap, less its open claims);
- the swarm's mission clock: minute 0 at the same wall time as before, so
  deadlines keep their meaning and the time nobody listened counts;
- the Lamport clock past every stamp in the journals, so a claim made after
  the restart is ordered after every claim made before.

Every agent then reconciles its own vehicle (``MISSION_CURRENT``: a release
made while no agent listened is booked once) as an agent restarted alone
does, and appends to its own journal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from uav_bridge.journal import JournalContents, JournalError, read_journal
from uav_bridge.peers import ACTIVE, PeerState

__all__ = ["SwarmResume", "fill_args", "find_agent_journals", "plan_swarm_resume"]


@dataclass
class SwarmResume:
    """What a resumed ``mrta run --agents process`` starts its agents from."""

    journals: list[Path]
    #: wall-clock time (``time.time()``) of mission minute 0 of the first run
    mission_start: float
    speedup: float
    #: agent -> its last state, rebuilt from the journals
    states: dict[int, PeerState]
    #: every claim stamp in the journals is below this
    stamp: int
    settings: dict = field(default_factory=dict)  # the first journal's run_started data
    task_file: str | None = None
    notes: list[str] = field(default_factory=list)


def find_agent_journals(path: str | Path) -> list[Path]:
    """The agent journals of run journal `path` (``<stem>-agentK.journal``, K = 1, 2, ...)
    that exist, in K order.

    Raises
    ------
    JournalError
        None exists.
    """
    base = Path(path)
    found = []
    k = 1
    while (p := base.with_name(f"{base.stem}-agent{k}.journal")).exists():
        found.append(p)
        k += 1
    if not found:
        raise JournalError(
            f"{base}: no agent journal beside it ({base.stem}-agent1.journal): nothing to "
            "resume with --agents process"
        )
    return found


def plan_swarm_resume(journals: list[Path], capacity: int | None = None) -> SwarmResume:
    """Every agent's last state and the swarm's clock from the agent `journals`.

    `capacity`: kits per sortie (default: the journal's fleet).

    Raises
    ------
    JournalError
        A journal has no ``run_started``, or every agent's run ended.
    """
    contents = [read_journal(p) for p in journals]
    starts = []
    for c in contents:
        start = next(c.of_kind("run_started"), None)
        if start is None:
            raise JournalError(f"{c.path}: no run_started event: nothing to resume")
        starts.append(start)
    if all(_ended(c) for c in contents):
        raise JournalError(
            f"{contents[0].path}: every agent's run ended: nothing to resume (see 'mrta report')"
        )
    sd = dict(starts[0].data)
    speedup = float(sd["speedup"])
    cap = int(capacity if capacity is not None else sd.get("fleet", {}).get("capacity", 1))
    # Minute 0 in wall time, from the newest event with a minute: the clock ran
    # on while the journal was silent, as thread-mode resume assumes.
    timed = [e for c in contents for e in c.events if e.mission_min is not None]
    last = max(timed, key=lambda e: e.wall)
    mission_start = last.wall - float(last.mission_min) * 60.0 / speedup
    own: dict[int, JournalContents] = {}
    for c, s in zip(contents, starts, strict=True):
        for v in s.data.get("vehicles") or []:
            if v is not None:
                own[int(v)] = c
    delivered: dict[int, tuple[int, float]] = {}  # task -> (vehicle, minute), earliest
    for c in contents:
        for e in c.of_kind("delivered"):
            at = float(e.data.get("at") or e.mission_min or 0.0)
            if e.vehicle is not None and (e.task not in delivered or at < delivered[e.task][1]):
                delivered[e.task] = (e.vehicle, at)
    vehicles = set(own) | {v for v, _ in delivered.values()}
    stamp = max(
        (int(e.data.get("stamp") or 0) for c in contents for e in c.of_kind("claim")), default=0
    )
    x, y = (sd.get("depot_km") or (0.0, 0.0))[:2]
    now = (max(e.wall for c in contents for e in c.events) - mission_start) * speedup / 60.0
    states: dict[int, PeerState] = {}
    notes = []
    for v in sorted(vehicles):
        events = own[v].events if v in own else [e for c in contents for e in c.events]
        claims = _open_claims(v, events, delivered)
        done = tuple(sorted(((t, at) for t, (w, at) in delivered.items() if w == v),
                            key=lambda d: d[1]))  # fmt: skip
        kits = cap - _since_swap(v, events, delivered) - len(claims)
        first = claims[0] if claims else (None, 0)
        second = claims[1] if len(claims) > 1 else (None, 0)
        states[v] = PeerState(
            v, 1, ACTIVE, float(x), float(y), now, float(sd.get("fleet", {}).get("range_km", 0.0)),
            max(0, kits), claim=first[0], claim_stamp=first[1], next_claim=second[0],
            next_claim_stamp=second[1], delivered=done,
        )  # fmt: skip
        notes.append(
            f"agent {v}: {len(done)} deliveries and claims "
            f"{[t for t, _ in claims]} from the journals"
        )
    src = next((e.data.get("source") for c in contents for e in c.of_kind("task_accepted")
                if e.data.get("source") not in (None, "peers")), None)  # fmt: skip
    return SwarmResume(journals, mission_start, speedup, states, stamp, sd, src, notes)


def fill_args(args, plan: SwarmResume) -> None:
    """The first run's settings (task file, depot, clock, fleet, method) into `args`,
    as thread-mode ``--resume`` takes them from its journal."""
    sd = plan.settings
    fleet = sd.get("fleet", {})
    if plan.task_file is None:
        raise JournalError(f"{plan.journals[0]}: no task file named in it: nothing to resume")
    if not Path(plan.task_file).is_file():
        raise FileNotFoundError(f"{plan.task_file}: the journal's task file is gone")
    args.tasks = plan.task_file
    args.depot = tuple(float(v) for v in sd["depot"])
    args.speedup = plan.speedup
    args.horizon = float(sd["horizon_min"])
    args.method = str(sd.get("method", args.method))
    args.lead_time = float(sd.get("lead_min", args.lead_time))
    if "speed_km_min" in fleet:
        args.speed = float(fleet["speed_km_min"]) * 60.0
    if "range_km" in fleet:
        args.range = float(fleet["range_km"])
    if "capacity" in fleet:
        args.payload = int(fleet["capacity"])


def _ended(c: JournalContents) -> bool:
    # An agent restarted by a resume appends a new run_started: only an end after
    # the last start counts.
    last_start = max(e.seq for e in c.of_kind("run_started"))
    return any(e.seq > last_start for e in c.of_kind("run_ended"))


def _open_claims(v: int, events, delivered: dict) -> list[tuple[int, int]]:
    """(task, stamp) of `v`'s claims neither dropped nor delivered, the current one first."""
    open_: dict[int, tuple[int, str, int]] = {}  # task -> (stamp, slot, seq)
    for e in events:
        if e.vehicle != v or e.task is None:
            continue
        if e.kind == "claim":
            open_[e.task] = (int(e.data.get("stamp") or 0), str(e.data.get("slot")), e.seq)
        elif e.kind in ("claim_dropped", "delivered"):
            open_.pop(e.task, None)
    left = [(t, s) for t, s in open_.items() if t not in delivered]
    # A "next" claim becomes the current one when the first is delivered, with
    # the same stamp (no new event): order by slot, then by when it was made.
    left.sort(key=lambda ts: (ts[1][1] != "claim", ts[1][2]))
    return [(t, s[0]) for t, s in left]


def _since_swap(v: int, events, delivered: dict) -> int:
    """Kits `v` released since its last battery swap (each delivery of its books)."""
    last_swap = max((e.seq for e in events if e.vehicle == v and e.kind == "battery_swap"),
                    default=-1)  # fmt: skip
    kits = {e.task for e in events if e.vehicle == v and e.kind == "delivered"
            and e.seq > last_swap}  # fmt: skip
    return len({t for t in kits if delivered.get(t, (None,))[0] == v})
