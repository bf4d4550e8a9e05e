"""The mission journal: everything a run promised and did, in a SQLite file that survives a crash.

``mrta run`` and ``mrta demo`` keep a journal by default. Each event is
committed in WAL mode with ``synchronous=FULL`` before :meth:`Journal.record`
returns (in one transaction with the events other threads record meanwhile), so
the event is on disk even if the ground station loses power the next instant; an
event that must precede an action (a task accepted before it is announced to the
agents, a mission before it is uploaded) is recorded first. Events that only tell
what happened (a decision, a claim seen on the bus) are not waited for
(``durable=False``) and follow a few milliseconds later.
``mrta report FILE`` rebuilds the summary, a per-task
timeline and the route map from the file alone (:mod:`uav_bridge.journal_report`).

Schema (version :data:`SCHEMA_VERSION`)::

    meta(key TEXT PRIMARY KEY, value TEXT)        -- schema_version, created, command, ...
    events(seq INTEGER PRIMARY KEY,               -- 1, 2, 3 ... in the order recorded
           wall REAL,                             -- Unix time of the record
           mission_min REAL,                      -- mission minute, NULL when not known
           kind TEXT,                             -- one of EVENT_KINDS
           vehicle INTEGER, task INTEGER,         -- MAVLink system id / task id, or NULL
           data TEXT)                             -- the rest, a JSON object

Why SQLite and not a log file: a transaction is atomic (a crash mid-write leaves
the previous event as the last one, never half of one), the file is one
portable artefact, and Python ships the library.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = [
    "EVENT_KINDS",
    "SCHEMA_VERSION",
    "Event",
    "Journal",
    "JournalError",
    "default_journal_path",
    "read_journal",
]

SCHEMA_VERSION = 1

#: Every kind of event, and what its ``data`` holds.
EVENT_KINDS: dict[str, str] = {
    "run_started": "command line, speedup, depot lat/lon, horizon, fleet, method, vehicles",
    "run_resumed": "journal event resumed from, start minute, notes (what was reconciled)",
    "task_accepted": "lat, lon, deadline_min, release_min, source (file), index (order in it)",
    "decision": "a vehicle's Dec-MRTA decision: task chosen or null, open_tasks, peers, ms",
    "claim": "a vehicle took a task: stamp, slot ('claim' or 'next')",
    "claim_dropped": "a vehicle gave a task up (yielded to an earlier claim, or stopped)",
    "mission_uploading": "task, next_task, items, releases {seq: task} (before the upload)",
    "mission_uploaded": "the vehicle's answer: ok, upload_s or error",
    "item_reached": "seq reached (once per mission and seq), the task it releases or null",
    "release_confirmed": "how (item_reached, gripper, later_item, progress), on_time, "
    "duplicate_of (the vehicle that had delivered it already: a second kit)",
    "delivered": "a delivery counted for the task: at (mission minute), x_km, y_km",
    "vehicle_lost": "the vehicle stopped answering",
    "vehicle_back": "a lost vehicle answered again",
    "battery_swap": "how (command, wait, confirm), result",
    "note": "text",
    "run_ended": "ended, summary (the keys of run --json)",
}

_SCHEMA = """
CREATE TABLE meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE events(
    seq INTEGER PRIMARY KEY,
    wall REAL NOT NULL,
    mission_min REAL,
    kind TEXT NOT NULL,
    vehicle INTEGER,
    task INTEGER,
    data TEXT NOT NULL
);
CREATE INDEX events_task ON events(task);
"""


class JournalError(ValueError):
    """A journal that cannot be used: not one, a newer schema, or damaged.

    Attributes
    ----------
    last_good : int
        Sequence number of the last event that could be read (0: none).
    """

    def __init__(self, message: str, last_good: int = 0) -> None:
        super().__init__(message)
        self.last_good = last_good


@dataclass(frozen=True)
class Event:
    """One journal entry (see :data:`EVENT_KINDS`)."""

    seq: int
    wall: float
    mission_min: float | None
    kind: str
    vehicle: int | None = None
    task: int | None = None
    data: dict[str, Any] = field(default_factory=dict)


def default_journal_path(command: str, directory: str | os.PathLike | None = None) -> Path:
    """``mrta-<command>-YYYYmmdd-HHMMSS.journal`` (UTC; a suffix if taken).

    In `directory`, else ``$MRTA_JOURNAL_DIR``, else the working folder.
    """
    if directory is None:
        directory = os.environ.get("MRTA_JOURNAL_DIR") or "."
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    base = Path(directory) / f"mrta-{command}-{stamp}"
    path, k = base.with_suffix(".journal"), 1
    while path.exists():
        k += 1
        path = Path(f"{base}-{k}.journal")
    return path


def _finite(value: Any) -> Any:
    # JSON has no NaN or Infinity; a journal must load anywhere, so they become null.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return _finite(value.item())
    return value


@dataclass(eq=False)
class _Batch:
    """Events that go to disk in one transaction, and what came of it: the seq of
    the first, or the error that lost them all (set before `done`)."""

    rows: list[tuple] = field(default_factory=list)
    waiters: int = 0  # callers of a durable record among them
    done: threading.Event = field(default_factory=threading.Event)
    outcome: int | BaseException | None = None


class Journal:
    """An open journal for writing; :meth:`record` returns once its event is on disk.

    Parameters
    ----------
    path : path-like
        The file. A new journal refuses an existing file unless `append`.
    append : bool
        Continue an existing journal (``run --resume``): its schema is checked
        and new events follow its last one.
    meta : dict, optional
        Stored in the ``meta`` table of a new journal (e.g. the command line).

    Raises
    ------
    JournalError
        `path` exists and `append` is false, or it is not a journal of this schema.
    OSError
        The file cannot be created (the caller reports it before any flight).

    Attributes
    ----------
    count : int
        Events written so far.
    transactions : int
        Transactions that wrote them (fewer when threads record at once).

    Notes
    -----
    Thread-safe: the agents of a run record from their own threads.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        append: bool = False,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        exists = self.path.exists()
        if exists and not append:
            raise JournalError(
                f"{self.path}: journal already exists (give another --journal, or --resume it)"
            )
        if not exists and append:
            raise JournalError(f"{self.path}: no such journal")
        if not exists and not self.path.parent.is_dir():
            raise JournalError(f"{self.path}: folder {self.path.parent} does not exist")
        if exists:
            _check_schema(self.path)
        else:
            self._create(meta or {})
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        # Group commit: a writer thread takes the batch gathering now as one
        # transaction, and a new batch gathers meanwhile.
        self._cond = threading.Condition()
        self._gathering = _Batch()
        self._deferred: BaseException | None = None  # lost events nobody waited for
        self._writer: threading.Thread | None = None
        self._closed = False
        self.count = 0
        self.transactions = 0

    def _create(self, meta: dict[str, Any]) -> None:
        # Made whole beside it, then linked into place: a reader (``mrta report``
        # while the run starts) never sees a journal without its schema, and a
        # journal that appeared meanwhile is never overwritten.
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.creating")
        db = sqlite3.connect(tmp)
        try:
            with db:
                db.executescript(_SCHEMA)
                rows = {"schema_version": str(SCHEMA_VERSION), "created": str(time.time())}
                rows.update({k: json.dumps(_finite(v)) for k, v in meta.items()})
                db.executemany("INSERT INTO meta VALUES (?, ?)", rows.items())
        finally:
            db.close()
        try:
            os.link(tmp, self.path)
        except FileExistsError:
            raise JournalError(f"{self.path}: journal already exists") from None
        except OSError:  # no hard links here (FAT, some network shares): a plain rename
            if self.path.exists():
                raise JournalError(f"{self.path}: journal already exists") from None
            os.replace(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)

    def record(
        self,
        kind: str,
        *,
        mission_min: float | None = None,
        vehicle: int | None = None,
        task: int | None = None,
        durable: bool = True,
        **data: Any,
    ) -> int | None:
        """Write one event and return its sequence number.

        With ``durable=False`` the call returns None at once and the event is
        written with the next transaction, a few milliseconds later: for events
        that only tell what happened (a decision, a claim seen on the bus), not
        ones that must be on disk before an action follows. Events are written
        in the order recorded, so such an event is on disk once any durable
        event recorded after it has returned. If it cannot be written, the next
        call records its own event and then raises.

        Raises
        ------
        ValueError
            `kind` is not one of :data:`EVENT_KINDS` (a programming error).
        JournalError
            The journal is closed, or the event could not be written (a full disk,
            a file taken away): it is not in the journal.
        """
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown journal event kind {kind!r}")
        text = json.dumps(_finite(data), allow_nan=False, separators=(",", ":"))
        mm = None if mission_min is None or not math.isfinite(mission_min) else float(mission_min)
        row = (time.time(), mm, kind, vehicle, task, text)
        with self._cond:
            if self._closed:
                raise JournalError(f"{self.path}: journal is closed")
            lost, self._deferred = self._deferred, None
            batch = self._gathering
            index = len(batch.rows)
            batch.rows.append(row)
            batch.waiters += durable
            if self._writer is None:
                self._writer = threading.Thread(
                    target=self._write_loop, name=f"journal {self.path.name}", daemon=True
                )
                self._writer.start()
            self._cond.notify()  # the writer is the only thread waiting on it
        if durable:
            # On an event of its own batch: waking every waiter at each write
            # cost more than the write saved.
            batch.done.wait()
            outcome = batch.outcome
            if isinstance(outcome, BaseException):
                raise JournalError(f"{self.path}: event not written ({outcome})") from outcome
        if lost is not None:
            # this event is recorded (or on its way); earlier ones were lost
            raise JournalError(f"{self.path}: earlier events not written ({lost})") from lost
        return batch.outcome + index if durable else None

    def _write_loop(self) -> None:
        """Write the events waiting, all of them in one transaction, until closed.

        One transaction per event, each with its fsync (about 0.4 ms here, and
        more once the writing thread waits for the interpreter again), serialised
        every thread of a run behind the disk, and the bus recorder waited on it
        with the bus locked. Here the events that gather during one write go
        into the next; a caller of a durable record still returns only once its
        event is on disk.
        """
        with self._cond:
            while True:
                while not self._gathering.rows and not self._closed:
                    self._cond.wait()
                batch, rows = self._gathering, self._gathering.rows
                if not rows:
                    return
                self._gathering = _Batch()
                self._cond.release()
                try:
                    outcome: int | BaseException = self._insert(rows)
                except Exception as exc:  # a full disk, a file taken away; never a hang
                    outcome = exc
                finally:
                    self._cond.acquire()
                if isinstance(outcome, BaseException):
                    if len(rows) > batch.waiters:
                        self._deferred = outcome  # events nobody waits for were lost too
                else:
                    self.count += len(rows)
                    self.transactions += 1
                batch.outcome = outcome
                batch.done.set()

    def _insert(self, rows: list[tuple]) -> int:
        """Insert `rows` in one transaction; the seq of the first. Rowids in one
        write transaction follow the largest one, so the batch's seqs are
        consecutive even when other processes append to the same file."""
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.executemany(
                "INSERT INTO events(wall, mission_min, kind, vehicle, task, data)"
                " VALUES (?, ?, ?, ?, ?, ?)",
                rows,
            )
            last = db.execute("SELECT last_insert_rowid()").fetchone()[0]
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        return int(last) - len(rows) + 1

    def close(self) -> None:
        """Checkpoint the WAL into the main file and close (idempotent)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify()
            writer = self._writer
        if writer is not None:
            writer.join()  # every event recorded is written first
        try:
            self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        finally:
            self._db.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _connect_read(path: Path) -> sqlite3.Connection:
    # Read-only, so that reading a crashed run's journal never changes it.
    return sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)


def _check_schema(path: Path) -> dict[str, str]:
    try:
        db = _connect_read(path)
        try:
            meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        raise JournalError(f"{path}: not an mrta journal ({exc})") from None
    version = meta.get("schema_version")
    if version is None or not version.isdigit():
        raise JournalError(f"{path}: not an mrta journal (no schema_version)")
    if int(version) > SCHEMA_VERSION:
        raise JournalError(
            f"{path}: journal schema {version} is newer than this mrta's ({SCHEMA_VERSION})"
        )
    return meta


@dataclass
class JournalContents:
    """What :func:`read_journal` found."""

    path: Path
    meta: dict[str, Any]
    events: list[Event]
    damage: str | None = None  # why reading stopped early, naming the last good event

    @property
    def last_seq(self) -> int:
        return self.events[-1].seq if self.events else 0

    def of_kind(self, *kinds: str) -> Iterator[Event]:
        return (e for e in self.events if e.kind in kinds)


def read_journal(path: str | os.PathLike) -> JournalContents:
    """Every good event of a journal, in order.

    A damaged file (a torn page) is read up to the last good event; an
    unreadable event is skipped. :attr:`JournalContents.damage` then names the
    first damage and the last good event before it.

    Raises
    ------
    JournalError
        Not a journal at all, or of a newer schema.
    FileNotFoundError
        No such file.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such journal")
    meta_text = _check_schema(path)
    meta: dict[str, Any] = {}
    for k, v in meta_text.items():
        try:
            meta[k] = json.loads(v)
        except ValueError:
            meta[k] = v
    events: list[Event] = []
    damage = None
    db = _connect_read(path)
    try:
        cur = db.execute(
            "SELECT seq, wall, mission_min, kind, vehicle, task, data FROM events ORDER BY seq"
        )
        while True:
            try:
                row = cur.fetchone()
            except sqlite3.DatabaseError as exc:
                damage = _where(events, f"the file is damaged ({exc})")
                break
            if row is None:
                break
            try:
                events.append(_event(row))
            except (ValueError, TypeError) as exc:
                # One bad row (a resumed run appends after it): skipped, said, read on.
                damage = damage or _where(events, f"event {row[0]} is unreadable ({exc})")
    except sqlite3.DatabaseError as exc:
        damage = _where(events, f"the file is damaged ({exc})")
    finally:
        db.close()
    return JournalContents(path, meta, events, damage)


def _where(events: Sequence[Event], why: str) -> str:
    if not events:
        return f"{why}; no event could be read"
    e = events[-1]
    return f"{why}; last good event {e.seq} ({e.kind})"


def _event(row) -> Event:
    seq, wall, mm, kind, vehicle, task, data = row
    if kind not in EVENT_KINDS:
        raise ValueError(f"unknown kind {kind!r}")
    payload = json.loads(data)
    if not isinstance(payload, dict):
        raise ValueError("data is not a JSON object")
    return Event(
        int(seq),
        float(wall),
        None if mm is None else float(mm),
        kind,
        None if vehicle is None else int(vehicle),
        None if task is None else int(task),
        payload,
    )
