"""Group commit of the mission journal: the events recorded while one transaction
is written go into the next, and a durable record still returns only once its event
is on disk."""

from __future__ import annotations

import sqlite3
import threading
import time

import pytest

from uav_bridge.journal import Journal, JournalError, read_journal


def _held_writer(journal: Journal):
    """Make the journal's first write wait until released; return (started, release)."""
    inner = journal._insert
    started, release = threading.Event(), threading.Event()
    first = [True]

    def insert(rows):
        if first[0]:
            first[0] = False
            started.set()
            assert release.wait(10)
        return inner(rows)

    journal._insert = insert
    return started, release


def test_events_recorded_during_a_write_share_the_next_transaction(tmp_path):
    j = Journal(tmp_path / "a.journal")
    started, release = _held_writer(j)
    seqs: dict[int, int] = {}

    def rec(v: int) -> None:
        seqs[v] = j.record("claim", vehicle=v, task=100 + v, stamp=v)

    first = threading.Thread(target=rec, args=(0,))
    first.start()
    assert started.wait(10)
    rest = [threading.Thread(target=rec, args=(v,)) for v in range(1, 21)]
    for t in rest:
        t.start()
    deadline = time.monotonic() + 10
    while len(j._gathering.rows) < 20 and time.monotonic() < deadline:
        time.sleep(0.005)
    # nothing returns before its event is written
    assert seqs == {}
    release.set()
    for t in [first, *rest]:
        t.join(10)
    j.close()
    assert j.transactions == 2 and j.count == 21
    events = read_journal(tmp_path / "a.journal").events
    assert sorted(seqs.values()) == [e.seq for e in events] == list(range(1, 22))
    # each caller got the seq of its own event
    by_seq = {e.seq: e for e in events}
    for v, seq in seqs.items():
        assert (by_seq[seq].vehicle, by_seq[seq].task) == (v, 100 + v)


def test_a_durable_record_is_on_disk_when_it_returns(tmp_path):
    path = tmp_path / "b.journal"
    with Journal(path) as j:
        for k in range(5):
            seq = j.record("decision", vehicle=1, task=k, ms=0.5)
            # another connection, as `mrta report` of a crashed run would read it
            assert read_journal(path).events[-1].seq == seq


def test_many_threads_lose_no_event_and_get_distinct_seqs(tmp_path):
    path = tmp_path / "c.journal"
    j = Journal(path)
    got: list[int] = []
    lock = threading.Lock()

    def rec(v: int) -> None:
        for k in range(30):
            seq = j.record("claim", vehicle=v, task=k, stamp=k)
            with lock:
                got.append(seq)

    threads = [threading.Thread(target=rec, args=(v,)) for v in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    j.close()
    events = read_journal(path).events
    assert sorted(got) == [e.seq for e in events] == list(range(1, 16 * 30 + 1))
    assert sorted((e.vehicle, e.task) for e in events) == [
        (v, k) for v in range(16) for k in range(30)
    ]


def test_an_event_not_waited_for_is_written_soon_and_before_close(tmp_path):
    path = tmp_path / "d.journal"
    j = Journal(path)
    assert j.record("decision", vehicle=2, task=7, durable=False, ms=1.0) is None
    deadline = time.monotonic() + 5
    while not read_journal(path).events and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [(e.kind, e.task) for e in read_journal(path).events] == [("decision", 7)]
    for k in range(50):
        j.record("claim", vehicle=2, task=k, durable=False, stamp=k)
    # a durable event returns only once every event recorded before it is written
    j.record("mission_uploading", vehicle=2, task=49, items=3)
    assert [e.task for e in read_journal(path).events] == [7, *range(50), 49]
    for k in range(20):
        j.record("claim", vehicle=3, task=k, durable=False, stamp=k)
    j.close()
    assert len(read_journal(path).events) == 72


def test_a_failed_write_raises_for_its_callers_and_later_events_are_written(tmp_path):
    path = tmp_path / "e.journal"
    j = Journal(path)
    inner, fail = j._insert, [1]

    def insert(rows):
        if fail[0]:
            fail[0] -= 1
            raise sqlite3.OperationalError("database or disk is full")
        return inner(rows)

    j._insert = insert
    with pytest.raises(JournalError, match=r"e\.journal: event not written \(database or disk"):
        j.record("claim", vehicle=1, task=1, stamp=1)
    assert j.record("claim", vehicle=1, task=2, stamp=2) >= 1
    # a lost event that nobody waited for is told to the next caller
    fail[0] = 1
    j.record("decision", vehicle=1, task=3, durable=False, ms=1.0)
    deadline = time.monotonic() + 5
    while j._deferred is None and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(JournalError, match="earlier events not written"):
        j.record("claim", vehicle=1, task=4, stamp=4)  # its own event is written
    j.record("claim", vehicle=1, task=5, stamp=5)
    j.close()
    assert [e.task for e in read_journal(path).events] == [2, 4, 5]


def test_a_failed_batch_tells_its_waiter_and_the_next_caller_of_its_other_events(tmp_path):
    path = tmp_path / "f.journal"
    j = Journal(path)
    started, release = _held_writer(j)
    held_insert, calls = j._insert, [0]

    def insert(rows):
        calls[0] += 1
        if calls[0] == 2:
            raise sqlite3.OperationalError("disk I/O error")
        return held_insert(rows)

    j._insert = insert
    errors: list[Exception] = []

    def durable(task: int) -> None:
        try:
            j.record("mission_uploading", vehicle=1, task=task, items=2)
        except JournalError as exc:
            errors.append(exc)

    first = threading.Thread(target=durable, args=(1,))
    first.start()
    assert started.wait(10)
    j.record("decision", vehicle=1, task=2, durable=False, ms=1.0)
    second = threading.Thread(target=durable, args=(3,))
    second.start()
    deadline = time.monotonic() + 10
    while len(j._gathering.rows) < 2 and time.monotonic() < deadline:
        time.sleep(0.005)
    release.set()
    first.join(10)
    second.join(10)
    assert [str(e) for e in errors] == [f"{path}: event not written (disk I/O error)"]
    with pytest.raises(JournalError, match="earlier events not written"):
        j.record("claim", vehicle=1, task=4, stamp=4)
    j.close()
    assert [e.task for e in read_journal(path).events] == [1, 4]
