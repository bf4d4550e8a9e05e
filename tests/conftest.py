"""Session-wide test settings."""

from __future__ import annotations

import functools
import os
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
def _flies_sitl(path: str) -> bool:
    """Does this test file start real autopilots (imports tests.sitl, at the top or
    in a test)?"""
    return "from tests.sitl import" in Path(path).read_text(encoding="utf-8")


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
        if _flies_sitl(str(item.path)):
            return 0, "sitl"
        return (1 if file_of(item) in slow else 2), file_of(item)

    units = {item.nodeid: unit(item) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(units[item.nodeid][1]))
    items.sort(key=lambda i: units[i.nodeid][0])  # stable: each file's order is kept
