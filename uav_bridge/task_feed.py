"""The tasks of a live run: the scenario's, plus those found later in a watched file or folder."""

from __future__ import annotations

import os
from pathlib import Path

from mission.domain import Scenario
from uav_bridge.peers import TaskNotice

__all__ = ["TaskFeed"]

_TASK_SUFFIXES = (".geojson", ".json", ".csv")


class TaskFeed:
    """The tasks of a run: the scenario's, plus new ones from a watched file or folder.

    A watched file is re-read when its modification time changes; a folder's
    ``.geojson``/``.json``/``.csv`` files are read when they appear or change.
    Tasks with an id already known are ignored; a task found at mission minute
    ``t`` is released at ``max(t, release_min)``. A file that does not parse
    (perhaps half written) is reported once and read again when it changes.
    """

    def __init__(
        self,
        scenario: Scenario,
        watch: str | os.PathLike | None = None,
        *,
        source: str | None = None,
    ) -> None:
        if scenario.frame is None:
            raise ValueError("the scenario has no geographic frame (a depot in WGS84)")
        self.frame = scenario.frame
        t = scenario.tasks
        self.notices: list[TaskNotice] = [
            TaskNotice(int(i), float(x), float(y), float(d), float(r))
            for i, (x, y), d, r in zip(t.ids, t.position, t.deadline, t.release, strict=True)
        ]
        self.ids = {n.id for n in self.notices}
        #: task id -> (file it came from, its 0-based place among that file's tasks)
        self.sources: dict[int, tuple[str, int]] = {
            n.id: (source or scenario.name, k) for k, n in enumerate(self.notices)
        }
        self.watch = Path(watch) if watch is not None else None
        if self.watch is not None and not self.watch.exists():
            raise FileNotFoundError(f"{self.watch}: no such file or folder to watch")
        self._mtimes: dict[Path, float] = {}
        self.notes: list[str] = []
        if self.watch is not None:
            self.poll(0.0, initial=True)

    def _files(self) -> list[Path]:
        w = self.watch
        if w is None:
            return []
        if w.is_dir():
            return sorted(p for p in w.iterdir() if p.suffix.lower() in _TASK_SUFFIXES)
        return [w] if w.exists() else []

    def poll(self, now_min: float, *, initial: bool = False) -> list[TaskNotice]:
        """New tasks since the last poll (also appended to :attr:`notices`)."""
        from mission.geoinput import load_tasks

        new: list[TaskNotice] = []
        for path in self._files():
            try:
                mtime = path.stat().st_mtime
            except OSError:
                continue
            if self._mtimes.get(path) == mtime:
                continue
            self._mtimes[path] = mtime
            try:
                sc = load_tasks(path, depot_latlon=(self.frame.lat, self.frame.lon))
            except (ValueError, OSError) as exc:
                self.notes.append(f"task file not read: {exc}")
                continue
            lat, lon = sc.frame.to_wgs84(sc.tasks.position[:, 0], sc.tasks.position[:, 1])
            x, y = self.frame.to_local(lat, lon)
            before = len(new)
            for k, tid in enumerate(sc.tasks.ids.tolist()):
                if tid in self.ids:
                    continue
                release = (
                    float(sc.tasks.release[k])
                    if initial
                    else max(now_min, float(sc.tasks.release[k]))
                )
                n = TaskNotice(
                    int(tid), float(x[k]), float(y[k]), float(sc.tasks.deadline[k]), release
                )
                self.ids.add(n.id)
                self.sources[n.id] = (str(path), k)
                new.append(n)
            if len(new) > before and not initial:
                self.notes.append(
                    f"{len(new) - before} new task(s) from {path.name} at {now_min:.1f} min"
                )
        self.notices += new
        return new

    def adopt(self, notices) -> None:
        """Tasks heard of from peers (announced by another ground station or agent)."""
        for n in notices:
            if n.id not in self.ids:
                self.ids.add(n.id)
                self.sources[n.id] = ("peers", len(self.notices))
                self.notices.append(n)
