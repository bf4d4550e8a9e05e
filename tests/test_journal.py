"""The mission journal: one SQLite transaction per event, read back after a finish or a crash."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from uav_bridge.cli import main
from uav_bridge.journal import SCHEMA_VERSION, Journal, JournalError, read_journal
from uav_bridge.journal_bus import BusRecorder
from uav_bridge.journal_report import rebuild, timeline
from uav_bridge.peers import ACTIVE, LOST, InProcessBus, PeerState

DEMO = ["demo", "--vehicles", "3", "--tasks", "12", "--speedup", "500", "--quiet"]


def _state(agent, seq, claim=None, stamp=0, status=ACTIVE, delivered=(), nxt=None, nstamp=0):
    return PeerState(
        agent, seq, status, 1.0, 2.0, 3.0, 100.0, 4, claim, stamp, delivered, nxt, nstamp
    )


def test_events_round_trip_in_order_with_schema_and_no_nan(tmp_path):
    path = tmp_path / "a.journal"
    with Journal(path, meta={"command": ["mrta", "run"]}) as j:
        assert j.record("task_accepted", mission_min=0.0, task=7, lat=1.5, deadline_min=60.0) == 1
        assert j.record("delivered", mission_min=3.25, vehicle=2, task=7, at=float("nan")) == 2
        with pytest.raises(ValueError, match="unknown journal event kind 'landed'"):
            j.record("landed")
    with pytest.raises(ValueError, match="closed"):
        j.record("note", text="late")
    c = read_journal(path)
    assert c.meta["schema_version"] == SCHEMA_VERSION
    assert c.meta["command"] == ["mrta", "run"]
    assert c.damage is None
    assert [(e.seq, e.kind, e.vehicle, e.task) for e in c.events] == [
        (1, "task_accepted", None, 7),
        (2, "delivered", 2, 7),
    ]
    assert c.events[0].data == {"lat": 1.5, "deadline_min": 60.0}
    assert c.events[1].data == {"at": None}  # JSON has no NaN: a journal loads anywhere
    # WAL mode, so a reader never blocks the run that writes.
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    db.close()


def test_a_journal_is_never_overwritten_and_appending_continues_it(tmp_path):
    path = tmp_path / "a.journal"
    with Journal(path) as j:
        j.record("note", text="one")
    with pytest.raises(JournalError, match="already exists"):
        Journal(path)
    with Journal(path, append=True) as j:
        assert j.record("note", text="two") == 2
    assert [e.data["text"] for e in read_journal(path).events] == ["one", "two"]
    with pytest.raises(JournalError, match="no such journal"):
        Journal(tmp_path / "none.journal", append=True)
    with pytest.raises(JournalError, match="does not exist"):
        Journal(tmp_path / "no" / "such" / "folder.journal")


def test_not_a_journal_and_a_newer_schema_are_refused_by_name(tmp_path):
    text = tmp_path / "victims.csv"
    text.write_text("id,lat,lon,deadline_min\n1,2,3,4\n")
    with pytest.raises(JournalError, match=r"victims.csv: not an mrta journal"):
        read_journal(text)
    other = tmp_path / "other.sqlite"
    db = sqlite3.connect(other)
    db.execute("CREATE TABLE t(x)")
    db.commit()
    db.close()
    with pytest.raises(JournalError, match="not an mrta journal"):
        read_journal(other)
    path = tmp_path / "new.journal"
    Journal(path).close()
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    db.commit()
    db.close()
    with pytest.raises(JournalError, match=f"schema {SCHEMA_VERSION + 1} is newer"):
        read_journal(path)


def test_a_damaged_event_is_skipped_and_named_with_the_last_good_one(tmp_path):
    path = tmp_path / "a.journal"
    with Journal(path) as j:
        for k in range(5):
            j.record("note", text=f"event {k}")
    db = sqlite3.connect(path)
    db.execute("UPDATE events SET data = '{not json' WHERE seq = 4")
    db.commit()
    db.close()
    c = read_journal(path)
    assert [e.seq for e in c.events] == [1, 2, 3, 5]  # the bad one skipped, the rest read
    assert "event 4 is unreadable" in c.damage and "last good event 3 (note)" in c.damage
    assert main(["report", str(path)]) == 0  # still reported, with the warning


def test_a_truncated_file_is_refused_or_read_to_its_last_good_event(tmp_path):
    path = tmp_path / "a.journal"
    with Journal(path) as j:
        for k in range(400):
            j.record("note", text=f"event {k} " + "x" * 200)
    whole = path.read_bytes()
    for cut in (100, len(whole) // 3, len(whole) // 2, len(whole) - 1000):
        part = tmp_path / f"cut{cut}.journal"
        part.write_bytes(whole[:cut])
        try:
            c = read_journal(part)
        except JournalError as exc:
            assert "not an mrta journal" in str(exc)
            continue
        seqs = [e.seq for e in c.events]
        assert seqs == sorted(set(seqs)) and seqs[0] == 1  # in order, each once
        assert all(e.data["text"].startswith(f"event {e.seq - 1} ") for e in c.events)
        assert c.damage is not None and "last good event" in c.damage


def test_the_bus_recorder_writes_claims_deliveries_and_vehicles_lost_and_back(tmp_path):
    path = tmp_path / "bus.journal"
    bus = InProcessBus()
    minute = [0.0]
    with Journal(path) as j:
        bus.subscribe(BusRecorder(j, lambda: minute[0], {7: (1.0, 2.0)}.get).receive)
        bus.publish(_state(2, 1, claim=7))  # the bus stamps it 1
        minute[0] = 1.5
        bus.publish(_state(2, 2, claim=7, stamp=1, nxt=8))  # a next claim, stamped 2
        bus.publish(_state(2, 2, claim=7, stamp=1, nxt=8))  # an old seq: nothing new
        minute[0] = 3.0
        # 7 delivered, 8 becomes the current claim: the same claim, no new event.
        bus.publish(_state(2, 3, claim=8, stamp=2, delivered=((7, 2.9),)))
        bus.publish(_state(2, 4, claim=None, status=LOST, delivered=((7, 2.9),)))
        bus.publish(_state(2, 5, claim=None, delivered=((7, 2.9),)))
    kinds = [(e.kind, e.task, e.mission_min) for e in read_journal(path).events]
    assert kinds == [
        ("claim", 7, 0.0),
        ("claim", 8, 1.5),
        ("delivered", 7, 2.9),
        ("claim_dropped", 8, 3.0),
        ("vehicle_lost", None, 3.0),
        ("vehicle_back", None, 3.0),
    ]
    delivered = next(read_journal(path).of_kind("delivered"))
    assert delivered.vehicle == 2 and (delivered.data["x_km"], delivered.data["y_km"]) == (1.0, 2.0)


def test_demo_journal_gives_back_the_run_summary_and_a_timeline(tmp_path, capsys):
    path = tmp_path / "demo.journal"
    assert main([*DEMO, "--json", "--no-map", "--journal", str(path)]) == 0
    run = json.loads(capsys.readouterr().out)
    assert (
        main(["report", str(path), "--json", "--timeline", "--map", str(tmp_path / "m.png")]) == 0
    )
    rep = json.loads(capsys.readouterr().out)
    assert rep["live"].pop("journal")["damage"] is None
    timeline_rows = rep.pop("timeline")
    assert rep == run
    assert (tmp_path / "m.png").read_bytes()[:4] == b"\x89PNG"
    c = read_journal(path)
    accepted = [e.task for e in c.of_kind("task_accepted")]
    assert sorted(accepted) == sorted(set(accepted)) and len(accepted) == run["tasks_total"]
    # Every task was accepted before anything else happened to it.
    first = {}
    for e in c.events:
        if e.task is not None:
            first.setdefault(e.task, e.kind)
    assert set(first.values()) == {"task_accepted"}
    # Each delivery: its mission was journalled before it went up, and its release confirmed.
    uploading = list(c.of_kind("mission_uploading"))
    uploaded = {(e.vehicle, e.task) for e in c.of_kind("mission_uploaded") if e.data["ok"]}
    confirmed = {e.task: e for e in c.of_kind("release_confirmed")}
    for e in c.of_kind("delivered"):
        assert e.task in confirmed and confirmed[e.task].vehicle == e.vehicle
        assert confirmed[e.task].data["duplicate_of"] is None
        up = [
            u for u in uploading if u.vehicle == e.vehicle and e.task in u.data["releases"].values()
        ]
        assert up and up[0].seq < confirmed[e.task].seq
    assert {(e.vehicle, e.task) for e in uploading} >= uploaded
    assert any(c.of_kind("item_reached")) and any(c.of_kind("battery_swap"))
    # Every claim of a vehicle follows a decision of that vehicle for that task.
    decided = [(e.vehicle, e.task, e.seq) for e in c.of_kind("decision") if e.task is not None]
    for e in c.of_kind("claim"):
        assert any(v == e.vehicle and t == e.task and s < e.seq for v, t, s in decided), e
    done = [t for t in timeline_rows if t["status"] == "done"]
    assert len(done) == run["tasks_done"]
    assert all(t["delivered_by"] in {r["vehicle"] for r in run["live"]["vehicles"]} for t in done)
    assert main(["report", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"tasks done          {run['tasks_done']:>2} / 12" in text


def test_a_killed_run_leaves_a_journal_that_reports_what_was_done(tmp_path):
    path = tmp_path / "killed.journal"
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    cmd = [sys.executable, "-m", "uav_bridge.cli", *DEMO, "--speedup", "200", "--no-map"]
    proc = subprocess.Popen([*cmd, "--journal", str(path)], env=env, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # kill it once something was delivered
            time.sleep(0.5)
            try:
                if path.exists() and any(read_journal(path).of_kind("delivered")):
                    break
            except JournalError:
                pass  # the run is creating it this instant
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    c = read_journal(path)
    assert not any(c.of_kind("run_ended"))
    delivered = [e.task for e in c.of_kind("delivered")]
    assert delivered and len(delivered) == len(set(delivered))
    result = rebuild(c)
    assert result.live["ended"] == "crashed"
    assert result.result.tasks_done == len(delivered)
    assert result.result.tasks_total == 12
    assert {t.task for t in timeline(c) if t.status == "done"} == set(delivered)
    out = subprocess.run(
        [sys.executable, "-m", "uav_bridge.cli", "report", str(path)],
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert "the run did not end" in out.stdout and "Traceback" not in out.stderr


def test_a_journal_that_cannot_be_written_stops_the_run_before_any_vehicle(tmp_path, capsys):
    taken = tmp_path / "taken.journal"
    Journal(taken).close()
    assert main([*DEMO, "--journal", str(taken)]) == 2
    err = capsys.readouterr().err
    assert "taken.journal: journal already exists" in err and "Traceback" not in err
    assert main(["report", str(tmp_path / "none.journal")]) == 2
    assert "no such journal" in capsys.readouterr().err


def test_default_journal_goes_to_mrta_journal_dir_and_no_journal_writes_none(tmp_path, monkeypatch):
    from uav_bridge.cli import build_parser
    from uav_bridge.journal_cli import open_journal

    monkeypatch.setenv("MRTA_JOURNAL_DIR", str(tmp_path))
    args = build_parser().parse_args(["demo", "--no-journal", "--quiet"])
    assert open_journal(args, "demo") is None
    assert list(tmp_path.glob("*.journal")) == []
    args = build_parser().parse_args(["demo", "--quiet"])
    journal = open_journal(args, "demo")
    journal.close()
    (made,) = tmp_path.glob("mrta-demo-*.journal")
    assert made == journal.path and read_journal(made).meta["schema_version"] == SCHEMA_VERSION
    again = open_journal(args, "demo")  # the same second: a suffix, never the same file
    again.close()
    assert again.path != journal.path and again.path.parent == tmp_path
