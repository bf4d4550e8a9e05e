"""Output files and folders of the command line: checked before the work, written after it.

A flight or a long simulation must not end in "cannot write map.png" with its
summary lost. So each command checks every output it was given before it
starts (:func:`check_output_file`, :func:`check_output_dir`), and at the end
writes them through :func:`write_or_report`, which turns a failure (the disk
filled up, the folder went away) into one line on stderr while the summary
is still printed.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["check_output_dir", "check_output_file", "print_summary", "write_or_report"]


def _probe(folder: Path, option: str, path: Path) -> None:
    """Create and remove a file in `folder`: the only test that holds for root and
    read-only file systems alike (``os.access`` says yes to root everywhere)."""
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".mrta-probe-"):
            pass
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot write in {folder} ({exc.strerror})") from None


def check_output_file(
    path: str | os.PathLike, option: str, suffixes: tuple[str, ...] | None = None
) -> Path:
    """Refuse an output file that could not be written, before any work is done.

    Parameters
    ----------
    path : path-like
    option : str
        The command-line option it came from (``"--map"``), for the message.
    suffixes : tuple of str, optional
        Extensions accepted (lower case, with the dot).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        One line naming the option and the path: an existing folder, a missing
        or read-only parent folder, a read-only file, a wrong extension.
    """
    path = Path(path)
    if not str(path).strip():
        raise ValueError(f"{option}: empty file name")
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a folder, give a file name")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise ValueError(f"{option} {path}: the file name must end in {', '.join(suffixes)}")
    folder = path.parent
    if not folder.exists():
        raise ValueError(f"{option} {path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise ValueError(f"{option} {path}: {folder} is not a folder")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{option} {path}: the file is not writable")
    _probe(folder, option, path)
    return path


def check_output_dir(path: str | os.PathLike, option: str) -> Path:
    """Make the output folder now (it would be made anyway) and check it takes files.

    Raises
    ------
    ValueError
        The path is a file, or the folder cannot be made or written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {path}: is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot create the folder ({exc.strerror})") from None
    _probe(path, option, path)
    return path


def write_or_report(write: Callable[[], object], what: str, command: str = "mrta") -> bool:
    """Run `write`; on failure say so in one line on stderr instead of raising.

    Returns
    -------
    bool
        Whether it was written.
    """
    try:
        write()
    except (OSError, ValueError) as exc:
        print(f"{command}: error: could not write {what}: {exc}", file=sys.stderr)
        return False
    return True


def print_summary(text: str) -> bool:
    """Print the summary on stdout; when stdout fails (full disk, closed pipe) put it
    on stderr instead, with one line saying why.

    Returns
    -------
    bool
        Whether it went to stdout (False: the command should exit non-zero).
    """
    try:
        print(text, flush=True)
    except OSError as exc:
        try:
            # Python would flush the broken stdout again at exit and fail a second time.
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        print(text, file=sys.stderr, flush=True)
        why = exc.strerror or str(exc)
        print(f"mrta: error: standard output: {why} (the summary is above)", file=sys.stderr)
        return False
    return True
