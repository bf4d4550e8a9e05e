"""The paper's flood data sets (``FloodSim_DataSet_n{N}_run_{K}.mat``), read with scipy.io.

Each file holds ``taskData`` (N x 4: x km, y km, terrain height km, deadline in
minutes) and ``depotLocation`` (1 x 2, or one row per robot in the field cases).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .domain import Fleet, Scenario, TaskSet

__all__ = ["dataset_dir", "flood_set", "load_mat", "resolve_dataset"]

_DEFAULT_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "bigmrta"


def dataset_dir() -> Path:
    """Folder of the paper's data sets: ``$MRTA_DATASETS`` or ``../shared/datasets/bigmrta``
    beside the repository (it may not exist)."""
    env = os.environ.get("MRTA_DATASETS")
    return Path(env) if env else _DEFAULT_DIR


def flood_set(n: int, run: int = 1) -> Path:
    """Path of ``FloodSim_DataSet_n{n}_run_{run}.mat`` in :func:`dataset_dir`."""
    return dataset_dir() / f"FloodSim_DataSet_n{n}_run_{run}.mat"


def resolve_dataset(text: str | os.PathLike) -> Path:
    """A data set given as a path, a file name in :func:`dataset_dir`, or a short
    name such as ``n100_run_3`` or ``n1000``."""
    path = Path(text)
    if path.exists():
        return path
    name = path.name
    short = re.fullmatch(r"n(\d+)(?:_run_(\d+))?", name)
    if short:
        return flood_set(int(short[1]), int(short[2] or 1))
    candidate = dataset_dir() / (name if name.endswith(".mat") else name + ".mat")
    return candidate if candidate.exists() else path


def load_mat(path: str | os.PathLike, *, fleet: Fleet | None = None, **scenario) -> Scenario:
    """Read one of the paper's ``.mat`` scenario files.

    Parameters
    ----------
    path : path-like
        The file (see :func:`resolve_dataset` for short names).
    fleet : Fleet, optional
        The robots (default: the reference implementation's UAV, 10 of them).
    **scenario
        Other :class:`~mission.domain.Scenario` fields (``horizon``, ``params``).

    Returns
    -------
    Scenario
        Tasks with ids ``0..N-1`` in file order, release time 0, and the depot(s).

    Raises
    ------
    ValueError
        If the file is missing a variable, has the wrong shape, or holds a
        non-finite value or a negative deadline (the message names the file, the
        row and the field).
    OSError
        If the file cannot be read.
    """
    path = resolve_dataset(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such data set file")
    # imported here: scipy.io takes 0.3 s, and every `mrta` command imports this module
    import scipy.io
    from scipy.io.matlab import MatReadError

    try:
        data = scipy.io.loadmat(path)
    except (ValueError, TypeError, NotImplementedError, IndexError, MatReadError) as exc:
        # scipy reports a short or foreign file as an IndexError or MatReadError
        raise ValueError(
            f"{path}: not a readable .mat file ({exc or type(exc).__name__})"
        ) from None
    for var in ("taskData", "depotLocation"):
        if var not in data:
            raise ValueError(f"{path}: variable {var!r} is missing")
    tasks = np.asarray(data["taskData"], dtype=float)
    depot = np.asarray(data["depotLocation"], dtype=float)
    if tasks.ndim != 2 or tasks.shape[1] < 4:
        raise ValueError(f"{path}: taskData must be N x 4 (x, y, z, deadline), got {tasks.shape}")
    if depot.ndim != 2 or depot.shape[1] != 2 or depot.shape[0] < 1:
        raise ValueError(f"{path}: depotLocation must be k x 2, got {depot.shape}")
    fields = ("x", "y", "z", "deadline")
    bad = np.argwhere(~np.isfinite(tasks[:, :4]))
    if bad.size:
        r, c = bad[0]
        raise ValueError(f"{path}: taskData row {r + 1}, field {fields[c]}: not a finite number")
    if not np.isfinite(depot).all():
        raise ValueError(f"{path}: depotLocation is not finite")
    neg = np.flatnonzero(tasks[:, 3] < 0)
    if neg.size:
        r = int(neg[0])
        raise ValueError(f"{path}: taskData row {r + 1}, field deadline: {tasks[r, 3]} is negative")
    fleet = fleet if fleet is not None else Fleet()
    return Scenario(
        tasks=TaskSet(tasks[:, :2], tasks[:, 3]),
        depot=depot,
        fleet=fleet,
        name=path.stem,
        **scenario,
    )
