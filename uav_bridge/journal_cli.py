"""The journal on the command line: ``--journal``, ``--no-journal`` and ``mrta report``."""

from __future__ import annotations

import argparse
import json
import sys

from uav_bridge.journal import Journal, default_journal_path

__all__ = ["add_journal_options", "add_parser", "open_journal"]


def add_journal_options(p: argparse.ArgumentParser, command: str) -> None:
    p.add_argument(
        "--journal",
        metavar="FILE",
        help="record every event of the run in this SQLite file, for 'mrta report' "
        f"(default: mrta-{command}-<UTC time>.journal in $MRTA_JOURNAL_DIR or the working folder)",
    )
    p.add_argument("--no-journal", action="store_true", help="keep no journal")


def open_journal(args: argparse.Namespace, command: str) -> Journal | None:
    """The run's journal, opened before any vehicle is touched (None with ``--no-journal``).

    Raises
    ------
    JournalError, OSError
        The file exists already or cannot be created: reported before the flight.
    """
    if getattr(args, "no_journal", False):
        return None
    path = args.journal or default_journal_path(command)
    journal = Journal(path, meta={"command": ["mrta", *sys.argv[1:]]})
    if not getattr(args, "quiet", False):
        print(f"journal: {journal.path}", file=sys.stderr)
    return journal


def _summary_text(result) -> str:
    lv = result.live
    if lv.get("ended") != "crashed":
        return result.summary()
    j = lv["journal"]
    lines = [result.result.summary(), "  live:"]
    lines.append(
        f"    ended: the run did not end (no end in the journal); its last event is "
        f"{j['last_event']}, at mission minute {lv['mission_min']:.1f}"
    )
    if lv["lost"]:
        lines.append(f"    vehicles lost: {', '.join(map(str, lv['lost']))}")
    if lv["returned"]:
        lines.append(f"    vehicles lost and back: {', '.join(map(str, lv['returned']))}")
    return "\n".join(lines)


def _cmd_report(args: argparse.Namespace) -> int:
    from uav_bridge.journal import read_journal
    from uav_bridge.journal_report import rebuild, timeline

    if args.map:
        from mission.outputs import check_output_file
        from uav_bridge.live_cli import MAP_SUFFIXES

        check_output_file(args.map, "--map", MAP_SUFFIXES)
    contents = read_journal(args.journal_file)
    if contents.damage:
        print(f"mrta report: warning: {contents.path}: {contents.damage}", file=sys.stderr)
    result = rebuild(contents)
    if args.map:
        from uav_bridge.live_view import plot_routes

        plot_routes(result, args.map)
        print(f"map of the routes: {args.map}", file=sys.stderr)
    if args.json:
        doc = result.to_dict(routes=not args.no_routes)
        if args.timeline:
            doc["timeline"] = [t.__dict__ for t in timeline(contents)]
        print(json.dumps(doc))
        return 0
    print(_summary_text(result))
    if args.timeline:
        print("timeline (mission minutes):")
        for t in timeline(contents):
            print("  " + t.line())
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report",
        help="the summary, route map and task timeline of a run, from its journal",
        description="Read a journal written by 'mrta run' or 'mrta demo' (finished or crashed) "
        "and print the run's summary as the run did; --json gives the keys of 'run --json'. "
        "A crashed run's summary is rebuilt from its events and says where the journal stops.",
    )
    p.add_argument("journal_file", metavar="FILE", help="the journal (.journal, SQLite)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-routes", action="store_true", help="leave the routes out of --json")
    p.add_argument("--timeline", action="store_true", help="add what happened to each task")
    p.add_argument("--map", metavar="FILE.png", help="write a PNG map of the routes")
    p.set_defaults(func=_cmd_report)
