"""A new mission takes over: upload and start it the way each autopilot needs.

The bridge replaces a vehicle's mission at every decision, often while it flies
one. How a new mission takes over differs between the autopilots, and the naive
way (upload, then start) is wrong on ArduPilot:

- **ArduPilot, flying in AUTO.** Seen on ArduCopter SITL: the upload is not
  atomic and keeps the current index; each item written at that index restarts
  ("Auto mission changed, restarted command"), so a DO_GRIPPER landing there
  runs (a kit drops on the way) and the vehicle flies on through the wrong
  items. So :func:`take_over` diverts first: COMMAND_INT DO_REPOSITION to the
  new mission's first target with the change-mode flag, which switches to
  GUIDED and stops the mission, so no item of either mission runs; then it
  uploads, verifies, sets the first new item current (DO_SET_MISSION_CURRENT,
  checked by MISSION_CURRENT) and switches to AUTO, which resumes exactly there.
- **ArduPilot, on the ground.** It arms only in a mode with a position estimate
  (GUIDED), refusing with "PreArm: ..." and COMMAND_ACK FAILED before it; AUTO
  needs a NAV_TAKEOFF first; MISSION_START resumes a stopped mission at its old
  index. So: upload, verify, DO_SET_MISSION_CURRENT(1), GUIDED, arm (retried
  while the pre-arm checks refuse), MISSION_START.
- **PX4, flying.** An upload is atomic (swapped at the final MISSION_ACK), and
  in mission mode the new mission is flown from its first item at once: a
  vehicle that has just served A, still within the acceptance radius, would
  reach A's waypoint of the new [A, B] mission and release again before the
  start command that skips it (seen on the stub at speedup 500: one kit twice).
  So PX4 is diverted too: DO_REPOSITION with the change-mode flag (AUTO.LOITER,
  the mission pauses; no altitude, as PX4 reads it AMSL), then upload, verify,
  and MISSION_START with the first item to fly.
- **PX4, on the ground.** Armed in AUTO.MISSION (where a mission that ended with
  a landing leaves it) it flies at once, from the item current before the upload
  (PX4 SITL keeps it through an upload), and a MISSION_START that comes after
  sends it back to item 0. PX4 arms for MISSION_START itself, in any mode (PX4
  SITL). So: upload, verify, MISSION_START.

The report says when the old mission stopped running items
(:attr:`TakeoverReport.old_stopped`): a report of an item reached that arrived
before it belongs to the old mission, one after it to the new.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.mission_errors import (
    MissionCancelledError,
    MissionGenericError,
    MissionVerifyError,
)
from uav_bridge.mission_items import FIRST_NON_NAV_COMMAND, Mission
from uav_bridge.old_progress import read_old_current
from uav_bridge.vehicle import CommandError, UploadReport

__all__ = ["DivertUnanswered", "LandedMeanwhile", "TakeoverReport", "take_over", "transient"]

#: Wall seconds to wait for MISSION_CURRENT to show the item set as current.
CURRENT_TIMEOUT_S = 3.0
#: Wall seconds to wait for a fresh HEARTBEAT after a refused divert (1 Hz, lossy).
FRESH_HEARTBEAT_S = 2.5


class LandedMeanwhile(CommandError):
    """The divert was refused because the vehicle has landed since, and the new
    mission, built for a vehicle in the air, has no take-off: nothing was uploaded.

    Flown from the ground it would be wrong on both autopilots: PX4 arms in
    AUTO.MISSION and flies it from its first item at once, before the start that
    skips a task already served (seen at 20 % loss in ``mrta demo``: a lead mission
    [A, release, B, ...] for a vehicle that had released A, flown home and landed
    before the divert came; a second kit over A); ArduPilot will not take off in
    AUTO without a take-off item. The caller still has the old mission on board
    (finished, or ended by a failsafe) and decides again from the ground.
    """


class DivertUnanswered(TimeoutError):
    """The divert that stops the old mission got no answer (the link lost): the
    vehicle may never have had it, and then flies its old mission on, releasing
    its kits where that mission does. Nothing of the new mission went up."""


@dataclass(frozen=True)
class TakeoverReport:
    """When each step of a take-over was acknowledged (``time.perf_counter()``).

    Attributes
    ----------
    old_stopped : float
        From here on no item of the old mission runs (in flight: the divert's
        ACK; on the ground, where nothing runs: the upload's ACK).
    acked : float
        The upload's final MISSION_ACK (read-back included when verified before the start).
    started : float
        The start acknowledged: the vehicle flies the new mission from `seq`.
    seq : int
        The item it was started at.
    upload : UploadReport
        The upload's own report (items, re-sends, seconds, verified).
    """

    old_stopped: float
    acked: float
    started: float
    seq: int
    upload: UploadReport

    @property
    def upload_s(self) -> float:
        """Seconds the upload took (read-back included when verified before the start)."""
        return self.upload.seconds


def _divert_target(vehicle, mission: Mission, start_seq: int) -> tuple[float, float, float]:
    """Where to hold course while the new mission goes up: its first item from
    `start_seq` with a position, else (a plan of its own) where the vehicle is."""
    for item in mission.items[start_seq:]:
        if item.command < FIRST_NON_NAV_COMMAND and (item.x, item.y) != (0, 0):
            return item.lat, item.lon, item.z
    t = vehicle.telemetry
    return t.lat, t.lon, t.relative_alt_m or 0.0


def _check_current(vehicle, seq: int, after: str, since: int) -> None:
    # A vehicle that never reports MISSION_CURRENT (PX4 and ArduPilot always do)
    # cannot be checked; one that reports an earlier item is not flying this mission.
    if (
        not vehicle.wait_mission_current(seq, CURRENT_TIMEOUT_S, since=since)
        and vehicle.telemetry.mission_current is not None
    ):
        raise TimeoutError(
            f"vehicle {vehicle.sysid}: MISSION_CURRENT does not show item {seq} "
            f"{CURRENT_TIMEOUT_S:g} s after {after}"
        )


def _landed_meanwhile(vehicle) -> bool:
    """A divert refused because the vehicle is on the ground after all: on a
    lossy link "airborne" can be a few seconds old (seen in ``mrta demo`` at 20 %
    loss: landed at the depot, PX4 refused DO_REPOSITION, "Reposition denied:
    disarmed", and the vehicle was retired for the rest of the run). When the
    telemetry still says armed and in the air, a fresh HEARTBEAT is waited for
    (:data:`FRESH_HEARTBEAT_S`): at speedup 200 the last one can be a sortie old and
    the STATUSTEXT that says why lost (seen at 20 % loss)."""

    def landed(t) -> bool:
        text = (t.last_statustext or "").lower()
        return not t.armed or not t.airborne or ("denied" in text and "disarmed" in text)

    t = vehicle.telemetry
    if landed(t):
        return True
    since = getattr(t, "last_heartbeat", None)
    if since is None:
        return False
    deadline = time.monotonic() + FRESH_HEARTBEAT_S
    while time.monotonic() < deadline:
        t = vehicle.telemetry
        if t.last_heartbeat > since:
            return not t.armed  # the heartbeat's own word, fresh
        time.sleep(0.02)
    return False


def transient(exc: BaseException) -> bool:
    """Whether a failed :func:`take_over` may succeed when tried again as it was.

    True for what a busy or lossy link does: no answer in time (the bridge's
    timeouts), a transfer the vehicle gave up or cancelled (PX4 answers an item
    after its own timeout with MAV_MISSION_ERROR, ArduPilot cancels), a
    read-back that differs (an upload the vehicle dropped half-way) and a
    command answered MAV_RESULT_TEMPORARILY_REJECTED. False for a refusal
    that would come again: an item or count the vehicle does not take, uploads
    denied, a command refused or a mission the bridge's own check rejects.
    """
    link = TimeoutError | MissionGenericError | MissionCancelledError | MissionVerifyError
    if isinstance(exc, link):
        return True
    return isinstance(exc, CommandError) and exc.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def _takes_off(mission: Mission) -> bool:
    # Item 0 on PX4; ArduPilot's item 0 is home and the take-off is item 1.
    return any(it.command == mavlink.MAV_CMD_NAV_TAKEOFF for it in mission.items[:2])


def take_over(
    vehicle,
    mission: Mission,
    *,
    start_seq: int,
    choose: Callable[[], int] | None = None,
    verify: bool = True,
    arm_timeout: float = 30.0,
    in_flight: bool = False,
    **upload_options,
) -> TakeoverReport:
    """Make `mission` the one `vehicle` flies, from item `start_seq`.

    Parameters
    ----------
    vehicle : uav_bridge.Vehicle
    mission : Mission
        Built for the vehicle's autopilot (a take-off first when on the ground).
    start_seq : int
        The first item to fly (a NAV item with a position when in flight).
    choose : callable, optional
        ``choose() -> seq``, called once the old mission has stopped
        and the new one is on board, to change the item started at (the old
        mission may have finished a task in the meantime). In flight the old
        mission's MISSION_CURRENT is read fresh after the divert for it
        (:func:`uav_bridge.old_progress.old_current`).
    verify : bool, default True
        Read the mission back and compare (what the autopilot keeps, see
        :func:`~uav_bridge.mission_items.same_mission`), before the start: in
        flight the vehicle holds its course in the guided mode meanwhile.
    arm_timeout : float
        Seconds to keep retrying arming while pre-arm checks refuse.
    in_flight : bool, default False
        The caller knows the vehicle is in the air (it has just released a kit):
        the in-flight path is taken even if the telemetry still says "landed".
        At speedup 200 on a lossy link the 1 Hz HEARTBEAT and EXTENDED_SYS_STATE
        can lag a whole sortie (seen: the ground path taken for a flying PX4,
        which flew the new mission from its first item at once, a second kit).
        A vehicle that has landed after all refuses the divert and takes the
        ground path.
    **upload_options
        Passed to :meth:`~uav_bridge.Vehicle.upload_mission` (``retries``, ``progress``...).

    Raises
    ------
    LandedMeanwhile
        The divert was refused by a vehicle that has landed since, and `mission`
        has no take-off (nothing uploaded).
    DivertUnanswered
        In flight, the divert got no answer: the old mission may still be flown
        (nothing uploaded).
    MissionError, CommandError, TimeoutError
        As :meth:`~uav_bridge.Vehicle.upload_mission` and :meth:`~uav_bridge.Vehicle.command`;
        a :class:`~uav_bridge.mission_check.MissionCheckError` before anything is sent.
    """
    flying = in_flight or vehicle.telemetry.airborne
    ardupilot = mission.autopilot == "ardupilot"
    if not 0 <= start_seq < len(mission):
        raise ValueError(f"start_seq {start_seq} is not an item of a {len(mission)}-item mission")
    # Before the divert, which flies to one of its items: a mission refused by the
    # check (uav_bridge.mission_check) leaves the vehicle on its old one, untouched.
    vehicle.check_mission(mission)
    old_stopped = None
    if flying:
        lat, lon, alt = _divert_target(vehicle, mission, start_seq)
        t0 = time.perf_counter()
        try:
            vehicle.reposition(lat, lon, alt if ardupilot else None)
        except TimeoutError as exc:
            raise DivertUnanswered(str(exc)) from exc
        except CommandError as refused:
            if not _landed_meanwhile(vehicle):
                raise
            if not _takes_off(mission):
                raise LandedMeanwhile(
                    f"vehicle {vehicle.sysid}: landed before the divert; the mission, built "
                    "for a vehicle in the air, was not uploaded",
                    refused.result,
                ) from None
            flying = False
        else:
            old_stopped = time.perf_counter()
            if choose is not None:
                # Where the old mission stopped, for choose() (a release's report may be lost).
                read_old_current(vehicle, old_stopped - t0)
    upload = vehicle.upload_mission(mission, verify=verify, **upload_options)
    acked = time.perf_counter()
    if old_stopped is None:
        old_stopped = acked
    seq = choose() if choose is not None else start_seq
    if ardupilot:
        if not flying:
            seq = max(seq, 1)
        since = vehicle.tracker.current_reports
        vehicle.set_current_item(seq)
        _check_current(vehicle, seq, "DO_SET_MISSION_CURRENT", since)
        if flying:
            vehicle.set_mode("AUTO")
        else:
            vehicle.start_mission(arm_timeout=arm_timeout)
    else:
        since = vehicle.tracker.current_reports
        vehicle.start_mission(first=seq, arm=not flying, arm_timeout=arm_timeout)
        _check_current(vehicle, seq, "MISSION_START", since)
    started = time.perf_counter()
    return TakeoverReport(old_stopped, acked, started, seq, upload)
