"""Session-wide test settings."""

from __future__ import annotations

import fcntl
import functools
import os
import time
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def _journals_out_of_the_checkout(tmp_path_factory):
    # `mrta run`/`demo` keep a journal in the working folder by default; tests
    # (and the mrta processes they start) put theirs in a temporary folder.
    folder = tmp_path_factory.mktemp("journals")
    old = os.environ.get("MRTA_JOURNAL_DIR")
    os.environ["MRTA_JOURNAL_DIR"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("MRTA_JOURNAL_DIR", None)
    else:
        os.environ["MRTA_JOURNAL_DIR"] = old


@functools.cache
def _sitl_file(path: str) -> bool:
    """Does this test file start real autopilots (imports tests.sitl, at the top or
    in a test)?"""
    return "from tests.sitl import" in Path(path).read_text(encoding="utf-8")


def _flies_sitl(item) -> bool:
    # Its whole file, stub tests too: run beside the SITL unit, a file's stub tests
    # made its PX4 SIH tests slower (the mixed fleet 73 s -> 80-122 s) and failed one.
    return _sitl_file(str(item.path))


def pytest_collection_modifyitems(config, items):
    # Work for the xdist workers (pyproject's addopts: --dist loadgroup, in this
    # order): every file is one unit, as with loadfile, except that the files that
    # fly SITL are one unit together, first. Two SITL files at once on two cores
    # starved PX4 SIH's estimator ("Preflight Fail: heading estimate not stable",
    # the mixed-fleet test failed) and doubled their times. The files with slow
    # tests come next, so that no long file is left for the end.
    def file_of(item) -> str:
        return item.nodeid.split("::")[0]

    slow = {file_of(i) for i in items if i.get_closest_marker("slow")}

    def unit(item) -> tuple[int, str]:
        if _flies_sitl(item):
            return 0, "sitl"
        return (1 if file_of(item) in slow else 2), file_of(item)

    units = {item.nodeid: unit(item) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(units[item.nodeid][1]))
    items.sort(key=lambda i: units[i.nodeid][0])  # stable: each file's order is kept


# While the SITL unit runs, one other worker runs the rest, as with two workers:
# a third test beside the autopilots starved PX4 SIH ("Preflight Fail: heading
# estimate not stable": a run with -n 3, and 4 of 5 in an earlier session). After
# it, every worker takes part: those tests wait on simulated flight, not the CPU.
SITL_GATE_S = 900.0  # a SITL worker lost without a word does not hold the others for ever
_gate: dict = {}


def pytest_collection_finish(session):
    sitl = [i.nodeid for i in session.items if _flies_sitl(i)]
    _gate["last_sitl"] = sitl[-1] if sitl else None


def _gate_file(config, name: str) -> Path:
    # the run's temporary folder, which all workers share (theirs are popen-gwN in it)
    return config._tmp_path_factory.getbasetemp().parent / f"sitl-gate.{name}"


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    # Before setup, so that the wait is not counted as the test's duration.
    config = item.config
    if "open" in _gate or not hasattr(config, "workerinput") or _flies_sitl(item):
        return
    if _gate.get("last_sitl") is None:
        _gate["open"] = True
        return
    done, slot = _gate_file(config, "sitl-done"), open(_gate_file(config, "slot"), "a")
    deadline = time.monotonic() + SITL_GATE_S
    while not done.exists() and time.monotonic() < deadline:
        try:
            fcntl.flock(slot, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            time.sleep(0.5)
            continue
        _gate["open"] = slot  # held while this worker lives: the one beside SITL
        return
    slot.close()
    _gate["open"] = True


def pytest_runtest_logfinish(nodeid, location):
    if nodeid == _gate.get("last_sitl") and _gate.get("config") is not None:
        _gate_file(_gate["config"], "sitl-done").touch()


def pytest_configure(config):
    if hasattr(config, "workerinput"):
        _gate["config"] = config
