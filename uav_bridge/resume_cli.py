"""``mrta run --resume JOURNAL``: the command-line side of :mod:`uav_bridge.resume`."""

from __future__ import annotations

import argparse
import contextlib
import sys

__all__ = ["run_resumed"]


def run_resumed(args: argparse.Namespace, on_state=None) -> int:
    """Reconnect to the vehicles, reconcile them with the journal and fly on.

    The journal's tasks, depot, fleet, speedup, method and lead time are the
    run's; the options name the links and everything about this session
    (timeouts, output). Events are appended to the same journal. `on_state`
    is ``LiveOptions.on_state`` (the live map).
    """
    from mission.domain import Fleet
    from uav_bridge.fleet_link import connect_fleet
    from uav_bridge.journal import Journal, JournalError, read_journal
    from uav_bridge.live import LiveOptions, run_live
    from uav_bridge.live_cli import _confirmations, _finish, _progress, _warn, fleet_link_options
    from uav_bridge.resume import plan_resume, reconcile
    from uav_bridge.signing import key_from_args

    contents = read_journal(args.resume)
    if contents.damage:
        print(f"mrta run: warning: {contents.path}: {contents.damage}", file=sys.stderr)
    start = next(contents.of_kind("run_started"), None)
    if start is None:
        raise JournalError(f"{contents.path}: no run_started event: nothing to resume")
    fd = start.data.get("fleet", {})

    def fleet(n: int) -> Fleet:
        return Fleet(
            size=n,
            speed=float(fd.get("speed_km_min", args.speed / 60.0)),
            full_range=float(fd.get("range_km", args.range)),
            capacity=int(fd.get("capacity", args.payload)),
            turnaround=args.turnaround,
        )

    plan_resume(contents, fleet(1))  # a journal that cannot be resumed is said now
    key = key_from_args(args)
    want = args.vehicles or len(args.connect)
    journal = Journal(args.resume, append=True)
    link = fleet_link_options(args, key)
    # The journal's range bounds the missions it planned, as the first run's did.
    link["range_km"] = max(link["range_km"], float(fd.get("range_km", 0.0)))
    # With a key, incoming frames are checked too (signing_key of the Connection):
    # the resumed run is as closed to forged reports as the first.
    with contextlib.closing(journal), connect_fleet(args.connect, want, **link) as (_, vehicles):
        plan = plan_resume(contents, fleet(len(vehicles)))  # the clock as of now
        reconcile(plan, vehicles)
        if not args.quiet:
            for note in plan.notes:
                print(f"resume: {note}", file=sys.stderr)
        table, every = _progress(args)
        sd = start.data
        result = run_live(
            vehicles,
            plan.scenario,
            LiveOptions(
                speedup=plan.speedup,
                reserve_km=args.reserve,
                method=str(sd.get("method", args.method)),
                seed=args.seed,
                timeout_s=args.timeout,
                progress=table,
                progress_s=every,
                lead_min=float(sd.get("lead_min", args.lead_time)),
                confirm_by_progress=args.confirm == "progress",
                battery_swap=args.battery_swap,
                swap_confirmed=_confirmations(args),
                journal=journal,
                resume=plan,
                silent_margin_min=args.silent_margin,
                warn=_warn,
                on_state=on_state,
            ),
        )
    result.live["notes"] = plan.notes + result.live.get("notes", [])
    return _finish(args, result)
