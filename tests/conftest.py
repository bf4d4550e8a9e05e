"""Session-wide test settings."""

from __future__ import annotations

import os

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
