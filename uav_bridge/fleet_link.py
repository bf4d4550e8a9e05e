"""Connecting to a run's vehicles: one sequence for ``run``, ``run --resume`` and ``agent``.

Wait for the vehicles on their links, check that no two share a system id, set
up MAVLink 2 signing when a key is given (incoming frames are checked by the
:class:`~uav_bridge.connection.Connection` from the first one), wait for a real
position (3D fix and EKF origin), and bound the sanity check of every mission
by the fleet's range. Each step is a one-line error when it fails.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

__all__ = ["connect_fleet", "vehicle_home", "wait_for_fix"]


@contextlib.contextmanager
def connect_fleet(
    urls: list[str],
    want: int,
    *,
    key: bytes | None,
    range_km: float,
    wait_s: float,
    fix_timeout_s: float,
    lost_timeout_s: float,
    quiet: bool = False,
    check_ids: bool = True,
) -> Iterator[tuple[object, list]]:
    """``with connect_fleet(...) as (conn, vehicles):`` the run's vehicles, ready to fly.

    Parameters
    ----------
    urls : list of str
        The vehicles' links (``--connect``).
    want : int
        How many vehicles to wait for.
    key : bytes or None
        The fleet's signing key (``--signing-key``).
    range_km : float
        A full battery's range: no mission within it is refused by the sanity
        check's distance bound.
    wait_s, fix_timeout_s, lost_timeout_s : float
        ``--wait``, ``--fix-timeout`` and ``--lost-timeout``.
    quiet : bool
        No "waiting for ..." line.
    check_ids : bool
        Listen a moment longer for two vehicles with one system id (a fleet's
        links; one agent's single link need not wait).
    """
    from uav_bridge.commands import SETTLE_S
    from uav_bridge.connection import Connection
    from uav_bridge.mission_check import DEFAULT_LIMITS, MissionLimits
    from uav_bridge.signing import start_signing

    with Connection(urls, lost_timeout=lost_timeout_s, signing_key=key) as conn:
        if not quiet:
            print(f"waiting for {want} vehicle(s) on {', '.join(urls)} ...", file=sys.stderr)
        vehicles = conn.wait_vehicles(want, timeout=wait_s)
        if check_ids:
            conn.check_system_ids(settle_s=SETTLE_S)  # two vehicles with one id show by then
        start_signing(vehicles, key)
        wait_for_fix(conn, vehicles, fix_timeout_s)
        # No task beyond a full battery's range is ever planned; the check's default
        # bound must not refuse one within it.
        limits = MissionLimits(max_distance_km=max(DEFAULT_LIMITS.max_distance_km, range_km))
        for v in vehicles:
            v.mission_limits = limits
        yield conn, vehicles


def wait_for_fix(conn, vehicles, timeout: float) -> None:
    """Wait for every vehicle's real position (3D fix, EKF origin), saying so on stderr.

    Before them a vehicle reports 0,0 or a position with no origin: neither may
    become the depot or an agent's start.
    """
    from uav_bridge.telemetry import wait_position_ready

    def report(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    try:
        wait_position_ready(vehicles, timeout, report=report, check=conn.check_system_ids)
    except TimeoutError as exc:
        raise TimeoutError(f"{exc}; wait longer with --fix-timeout S") from None


def vehicle_home(vehicles) -> tuple[float, float]:
    """The depot when none is given: the first vehicle's home (its position if none).

    Called once every position is real (:func:`wait_for_fix`).
    """
    for v in vehicles:
        t = v.telemetry
        if t.position_ready and t.home is not None:
            return t.home[0], t.home[1]
    for v in vehicles:
        t = v.telemetry
        if t.position_ready and t.lat is not None:
            return t.lat, t.lon
    raise ValueError("no depot: give --depot LAT,LON (the vehicles reported no home position)")
