"""A handle on one vehicle: missions, commands, telemetry, items reached.

:class:`Vehicle` objects are made by :class:`~uav_bridge.connection.Connection`
when a vehicle's first HEARTBEAT arrives. Their blocking methods may be called
from any thread (one mission transfer at a time per vehicle; different vehicles
in parallel), e.g. one thread per vehicle, or from asyncio with
``await asyncio.to_thread(vehicle.upload_mission, items)``.

Typical use (the live loop of ``mrta run``)::

    vehicle.upload_mission(mission)          # verified by download
    vehicle.start_mission()                  # arms if needed, MAV_CMD_MISSION_START
    seq = vehicle.reached.get()              # MISSION_ITEM_REACHED, in order
    if seq in mission.release_seq: ...       # that task is delivered
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.battery import RangeModel
from uav_bridge.command_ack import AckWaiter, ArmError, CommandError
from uav_bridge.mission_check import DEFAULT_LIMITS, MissionCheckError, MissionLimits, check_mission
from uav_bridge.mission_items import Mission, MissionItem, same_mission
from uav_bridge.mission_protocol import (
    ITEM_TIMEOUT_S,
    RETRIES,
    TIMEOUT_S,
    Clear,
    Download,
    MissionError,
    MissionGenericError,
    MissionTimeoutError,
    MissionVerifyError,
    RttEstimator,
    Transfer,
    Upload,
    run_transfer,
)
from uav_bridge.report_filter import DropCounts, ReportFilter
from uav_bridge.signing import key_vehicle
from uav_bridge.telemetry import Telemetry, TelemetryTracker, autopilot_name
from uav_bridge.telemetry_check import insane_field
from uav_bridge.vehicle_commands import CommandsMixin

__all__ = ["DEFAULT_STREAMS", "ArmError", "CommandError", "UploadReport", "Vehicle"]

#: Messages (and Hz) requested from every vehicle on discovery.
DEFAULT_STREAMS: dict[str, float] = {
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 1.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "MISSION_CURRENT": 2.0,
    "HOME_POSITION": 0.5,
}

#: Read-backs of a verify, and the pause between them: right after its upload ACK,
#: PX4 SITL answered ~2 in 60 back-to-back uploads from the previous mission (or
#: with MAV_MISSION_ERROR), and held the new one some 20 ms later.
VERIFY_READS = 3
VERIFY_PAUSE_S = 0.2


@dataclass(frozen=True)
class UploadReport:
    """What an upload took: item count, re-sent messages (read-back included),
    seconds (read-back included), verified or not."""

    count: int
    resends: int
    seconds: float
    verified: bool


class Vehicle(CommandsMixin):
    """One vehicle on a :class:`~uav_bridge.connection.Connection`.

    Attributes
    ----------
    sysid, compid : int
        MAVLink ids of its autopilot.
    autopilot : str
        ``"px4"``, ``"ardupilot"`` or ``"generic"`` (from HEARTBEAT).
    reached : queue.Queue of int
        Sequence numbers from MISSION_ITEM_REACHED, as they arrive, without
        PX4's repeats (see :mod:`uav_bridge.autopilot_habits`).
    drops : DropCounts
        Messages of its system id not believed, per reason
        (:mod:`uav_bridge.report_filter`).
    last_insane : str or None
        The last telemetry field dropped as impossible
        (:mod:`uav_bridge.telemetry_check`), e.g. ``"GLOBAL_POSITION_INT.lat 214"``.
    """

    def __init__(self, connection, link, peer, heartbeat) -> None:
        self.connection = connection
        self.sysid: int = heartbeat.get_srcSystem()
        self.compid: int = heartbeat.get_srcComponent()
        self.autopilot = autopilot_name(heartbeat.autopilot)
        self.vehicle_type: int = heartbeat.type
        self.filter = ReportFilter(
            link,
            peer,
            self.compid,
            connection.lost_timeout,
            signing=getattr(connection, "signing_key", None) is not None,
        )
        self._own_ids = (connection.source_system, connection.source_component)
        self.tracker = TelemetryTracker(
            self.sysid,
            self.compid,
            self.autopilot,
            self.vehicle_type,
            range_model=getattr(connection, "range_model", None) or RangeModel(),
            lost_timeout=connection.lost_timeout,
        )
        self.reached: queue.Queue[int] = queue.Queue()
        self._last_reached: int | None = None  # since the last upload or clear
        self._reached_callbacks: list[Callable[[int], None]] = []
        self._text_callbacks: list[Callable[[str], None]] = []
        self._change_callbacks: list[Callable[[], None]] = []
        self._statustexts: deque[str] = deque(maxlen=100)
        self._transfer: Transfer | None = None
        self._transfer_lock = threading.Lock()
        self._acks: dict[int, AckWaiter] = {}
        self._acks_lock = threading.Lock()
        self._command_lock = threading.Lock()
        self.rtt = RttEstimator()
        self._seen_types: set[str] = set()
        self._heard_at: float | None = None  # monotonic time of its last message
        self.last_insane: str | None = None
        #: What :meth:`upload_mission` lets go (see :mod:`uav_bridge.mission_check`);
        #: None sends anything (for tests of a vehicle's own refusals).
        self.mission_limits: MissionLimits | None = DEFAULT_LIMITS

    def __repr__(self) -> str:
        return f"Vehicle(sysid={self.sysid}, compid={self.compid}, autopilot={self.autopilot!r})"

    # ------------------------------------------------------------------ wire
    @property
    def drops(self) -> DropCounts:
        return self.filter.drops

    def send(self, msg) -> None:
        """Send one message to this vehicle."""
        self.filter.link.send(msg, self.filter.peer)

    def _on_message(self, link, msg, peer) -> None:
        # Reader thread: keep short. Mission replies leave from here.
        f = self.filter
        if not (f.from_vehicle(link, msg, peer) and f.signed_enough(msg) and f.in_mission(msg)):
            return
        if (why := insane_field(msg)) is not None:
            f.drops.insane += 1
            self.last_insane = why
            return
        kind = msg.get_type()
        self._seen_types.add(kind)
        self._heard_at = time.monotonic()
        if self.tracker.update(msg):
            for callback in list(self._change_callbacks):
                callback()
        transfer = self._transfer
        if transfer is not None:
            transfer.on_message(msg)
        if kind == "MISSION_ITEM_REACHED":
            if msg.seq == self._last_reached:
                return  # PX4 sends each report 11 times
            self._last_reached = msg.seq
            self.reached.put(msg.seq)
            for callback in list(self._reached_callbacks):
                callback(msg.seq)
        elif kind == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) not in (0, self._own_ids[0]):
                return
            waiter = self._acks.get(msg.command)
            if waiter is None:
                return
            if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                waiter.progress_at = time.monotonic()
            else:
                waiter.result = msg.result
                waiter.event.set()
        elif kind == "STATUSTEXT":
            text = msg.text.decode() if isinstance(msg.text, bytes) else msg.text
            text = text.rstrip("\x00")
            self._statustexts.append(text)
            for callback in list(self._text_callbacks):
                callback(text)

    def _on_discovered(self, heartbeat=None) -> None:
        key = getattr(self.connection, "signing_key", None)
        if key is not None:
            args = (self, key, heartbeat)
            threading.Thread(target=key_vehicle, args=args, daemon=True).start()
        rates = self.connection.stream_rates
        rates = DEFAULT_STREAMS if rates is None else rates
        if rates:
            threading.Thread(target=self._request_streams, args=(dict(rates),), daemon=True).start()

    def _request_streams(self, rates: dict[str, float], rounds: int = 4) -> None:
        # ArduPilot streams nothing until asked; PX4 accepts the same request.
        # The streams arriving are the confirmation, so the commands go out
        # without waiting for COMMAND_ACKs (and without holding up the user's
        # commands), again for those not yet heard, in case one was lost.
        for _ in range(rounds):
            missing = {n: hz for n, hz in rates.items() if n not in self._seen_types}
            if not missing or self.connection.closed:
                return
            for name, hz in missing.items():
                msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
                if msg_id is None:
                    continue
                interval_us = -1.0 if hz <= 0 else 1e6 / hz
                self.send(
                    mavlink.MAVLink_command_long_message(
                        self.sysid,
                        self.compid,
                        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                        0,
                        msg_id,
                        interval_us,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )
            time.sleep(1.0)

    # ------------------------------------------------------------------ telemetry
    @property
    def telemetry(self) -> Telemetry:
        """A snapshot of the vehicle's state (see :class:`~uav_bridge.telemetry.Telemetry`)."""
        return self.tracker.snapshot()

    @property
    def lost(self) -> bool:
        """No HEARTBEAT for longer than the connection's ``lost_timeout``."""
        return self.tracker.snapshot().lost

    def _gone(self) -> str | None:
        """Why an exchange with this vehicle should stop waiting: it was heard, then
        sent nothing at all for longer than the lost timeout (None: not gone).

        Nothing at all, not only no HEARTBEAT: at 30 % loss each way 3 s without a
        HEARTBEAT happens in a long run of uploads (seen in CI), while the position
        and status streams still come several times a second.
        """
        heard = self._heard_at
        if heard is None:
            return None
        quiet = time.monotonic() - heard
        if quiet > self.tracker.lost_timeout:
            return f"the link is lost (nothing heard for {quiet:.1f} s)"
        return None

    @property
    def range_model(self) -> RangeModel:
        return self.tracker.range_model

    @range_model.setter
    def range_model(self, model: RangeModel) -> None:
        self.tracker.range_model = model

    @property
    def statustexts(self) -> list[str]:
        """The last STATUSTEXT messages, oldest first."""
        return list(self._statustexts)

    def on_item_reached(self, callback: Callable[[int], None]) -> None:
        """Call `callback(seq)` on the reader thread for each MISSION_ITEM_REACHED
        (PX4's repeats dropped, as for :attr:`reached`)."""
        self._reached_callbacks.append(callback)

    def on_statustext(self, callback: Callable[[str], None]) -> None:
        """Call `callback(text)` on the reader thread for each STATUSTEXT."""
        self._text_callbacks.append(callback)

    def on_change(self, callback: Callable[[], None]) -> None:
        """Call `callback()` on the reader thread when the vehicle arms or disarms,
        takes off or lands, moves to another mission item, or is heard again after
        it counted as lost (:data:`uav_bridge.telemetry.TURNING_POINTS`)."""
        self._change_callbacks.append(callback)

    # ------------------------------------------------------------------ missions
    def _attach(self, transfer: Transfer | None) -> None:
        self._transfer = transfer

    def _transfer_kw(self, retries, timeout, item_timeout, mission_type) -> dict:
        return {
            "retries": retries,
            "timeout": timeout,
            "item_timeout": item_timeout,
            "mission_type": mission_type,
            "own_ids": self._own_ids,
            "rtt": self.rtt,
        }

    def upload_mission(
        self,
        items: Mission | Sequence[MissionItem],
        *,
        verify: bool = True,
        progress: Callable[[int, int], None] | None = None,
        retries: int = RETRIES,
        timeout: float = TIMEOUT_S,
        item_timeout: float = ITEM_TIMEOUT_S,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    ) -> UploadReport:
        """Upload a mission and, by default, read it back to check it.

        Parameters
        ----------
        items : Mission or sequence of MissionItem
            Numbered 0..n-1 (ArduPilot: seq 0 is home).
        verify : bool, default True
            Download after the upload and compare item by item
            (:func:`~uav_bridge.mission_items.same_mission`).
        progress : callable, optional
            ``progress(done, total)`` as the vehicle asks for items (reader thread).
        retries, timeout, item_timeout
            Re-sends per message and their timeouts (the spec's defaults).
        mission_type : int
            MAV_MISSION_TYPE (mission, fence, rally).

        Raises
        ------
        MissionAckError
            The vehicle refused (subclass per MAV_MISSION_RESULT).
        MissionTimeoutError
            It stopped answering.
        MissionVerifyError
            What it holds is not what was sent.
        MissionCheckError
            The mission is not sane (:func:`~uav_bridge.mission_check.check_mission`
            with :attr:`mission_limits`); nothing was sent.
        """
        items = list(items.items if isinstance(items, Mission) else items)
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.check_mission(items)
        kw = self._transfer_kw(retries, timeout, item_timeout, mission_type)
        start = time.perf_counter()
        with self._transfer_lock:
            if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
                self.filter.uploading(len(items))
            upload = Upload(self, items, progress=progress, **kw)
            try:
                resends = run_transfer(upload, self._attach, self._gone)
            except MissionTimeoutError:
                # Only the final ACK went missing: the read-back settles it.
                if not (verify and upload.all_sent):
                    raise
                resends = upload.resends
            if upload.unconfirmed is not None and not verify:
                raise upload.unconfirmed  # the final ACK lost: only a read-back can tell
            if verify:
                problem, read_resends = self._read_back(items, kw)
                resends += read_resends
                if problem:
                    raise MissionVerifyError(f"vehicle {self.sysid}: verify failed: {problem}")
            if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
                self.tracker.reset_mission(len(items))
                self.filter.mission_count = len(items)
                self._last_reached = None
        return UploadReport(len(items), int(resends), time.perf_counter() - start, verify)

    def check_mission(self, items: Mission | Sequence[MissionItem]) -> None:
        """Refuse a mission this vehicle should not be sent (:attr:`mission_limits`,
        distances from its home once known); :meth:`upload_mission` calls it first.

        Raises
        ------
        MissionCheckError
            Naming the vehicle, the item and the field.
        """
        if self.mission_limits is None:
            return
        items = list(items.items if isinstance(items, Mission) else items)
        t = self.telemetry
        home = t.home if t.position_ready else None
        try:
            check_mission(items, home=home, limits=self.mission_limits)
        except MissionCheckError as exc:
            raise MissionCheckError(
                f"vehicle {self.sysid}: mission not sent: {exc}",
                item=exc.item,
                field=exc.field,
                problem=exc.problem,
            ) from None

    def _read_back(self, items: list[MissionItem], kw: dict) -> tuple[str | None, int]:
        """Download and compare with `items`, again while the vehicle may be settling."""
        resends, problem = 0, None
        for attempt in range(VERIFY_READS):
            if attempt:
                time.sleep(VERIFY_PAUSE_S)
            download = Download(self, **kw)
            try:
                got = run_transfer(download, self._attach, self._gone)
            except MissionGenericError:
                if attempt + 1 == VERIFY_READS:
                    raise
                continue
            finally:
                resends += download.resends
            problem = same_mission(items, got, autopilot=self.autopilot)
            if problem is None:
                break
        return problem, resends

    def download_mission(
        self,
        *,
        progress: Callable[[int, int], None] | None = None,
        retries: int = RETRIES,
        timeout: float = TIMEOUT_S,
        item_timeout: float = ITEM_TIMEOUT_S,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    ) -> list[MissionItem]:
        """Read the vehicle's mission (see :meth:`upload_mission` for the options)."""
        kw = self._transfer_kw(retries, timeout, item_timeout, mission_type)
        with self._transfer_lock:
            return run_transfer(Download(self, progress=progress, **kw), self._attach, self._gone)

    def clear_mission(
        self,
        *,
        retries: int = RETRIES,
        timeout: float = TIMEOUT_S,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    ) -> None:
        """Delete the vehicle's mission (MISSION_CLEAR_ALL)."""
        kw = self._transfer_kw(retries, timeout, ITEM_TIMEOUT_S, mission_type)
        with self._transfer_lock:
            run_transfer(Clear(self, **kw), self._attach, self._gone)
            self.tracker.reset_mission(0)
            self.filter.mission_count = None  # nothing to report on
            self._last_reached = None

    # ------------------------------------------------------------------ commands


# Re-exported for callers that catch everything a mission operation can raise.
VehicleError = (MissionError, CommandError, TimeoutError)
