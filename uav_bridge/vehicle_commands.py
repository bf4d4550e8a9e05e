"""Commands to one vehicle: the command protocol, modes, arming, mission start.

A part of :class:`~uav_bridge.vehicle.Vehicle` (which holds the link, the
telemetry and the mission transfers): COMMAND_LONG / COMMAND_INT sent and
re-sent until their COMMAND_ACK (with PX4's IN_PROGRESS answers), and the
commands the bridge flies with, each with what the autopilots need of it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.autopilot_habits import COMMAND_PROGRESS_TIMEOUT_S
from uav_bridge.command_ack import AckWaiter, ArmError, CommandError, command_name, result_name
from uav_bridge.mission_protocol import RETRIES
from uav_bridge.old_progress import ask_mission_current

__all__ = ["COMMAND_TIMEOUT_S", "CommandsMixin"]

COMMAND_TIMEOUT_S = 1.0
#: Before a MISSION_START is re-sent: how often, and how long, to ask for MISSION_CURRENT.
START_ASK_PERIOD_S, START_ASK_TIMEOUT_S = 0.1, 1.0
#: How long a MISSION_START whose ACK was lost waits for a HEARTBEAT sent after it,
#: when MISSION_CURRENT still shows its first item (1 Hz; 5 in a row lost at 20 %
#: loss: 3 in 10,000).
START_MODE_TIMEOUT_S = 5.0


class CommandsMixin:
    """Commands of :class:`~uav_bridge.vehicle.Vehicle` (see the module docs)."""

    def command(
        self,
        command: int,
        *params: float,
        timeout: float = COMMAND_TIMEOUT_S,
        retries: int = RETRIES,
        check: bool = True,
        progress_timeout: float = COMMAND_PROGRESS_TIMEOUT_S,
    ) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; return the MAV_RESULT.

        Re-sent with an increasing ``confirmation`` until answered (command
        protocol). An IN_PROGRESS ACK (PX4's gripper) is an answer: no more
        re-sends (they would start the action again), and the wait goes on
        until `progress_timeout` seconds after the last IN_PROGRESS; the final
        ACK that follows is the result. With `check`, a result other than
        ACCEPTED raises :class:`CommandError` naming it.

        Raises
        ------
        TimeoutError
            No COMMAND_ACK after `retries` re-sends, or no final one within
            `progress_timeout` of an IN_PROGRESS.
        """
        args = [float(p) for p in params] + [0.0] * (7 - len(params))
        if len(args) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        return self._exchange(
            command,
            lambda confirmation: mavlink.MAVLink_command_long_message(
                self.sysid, self.compid, command, min(confirmation, 255), *args
            ),
            timeout,
            retries,
            check,
            progress_timeout,
        )

    def command_int(
        self,
        command: int,
        frame: int,
        params: Sequence[float],
        lat: float,
        lon: float,
        alt: float,
        *,
        timeout: float = COMMAND_TIMEOUT_S,
        retries: int = RETRIES,
        check: bool = True,
        progress_timeout: float = COMMAND_PROGRESS_TIMEOUT_S,
    ) -> int:
        """Send COMMAND_INT (a position in degrees, sent as degrees x 10^7) and wait
        for its COMMAND_ACK, as :meth:`command` does."""
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        if len(p) != 4:
            raise ValueError(f"COMMAND_INT takes at most 4 params, got {len(params)}")
        x, y = round(lat * 1e7), round(lon * 1e7)
        return self._exchange(
            command,
            # COMMAND_INT has no confirmation field: a re-send is the same message.
            lambda _confirmation: mavlink.MAVLink_command_int_message(
                self.sysid, self.compid, frame, command, 0, 0, *p, x, y, float(alt)
            ),
            timeout,
            retries,
            check,
            progress_timeout,
        )

    def _exchange(
        self,
        command: int,
        make: Callable[[int], object],
        timeout: float,
        retries: int,
        check: bool,
        progress_timeout: float,
    ) -> int:
        with self._command_lock:  # COMMAND_ACK names only the command
            waiter = AckWaiter()
            with self._acks_lock:
                self._acks[command] = waiter
            try:
                for confirmation in range(retries + 1):
                    self.send(make(confirmation))
                    if waiter.wait(timeout, progress_timeout):
                        break
                    if waiter.progress_at is not None:
                        # Answered with IN_PROGRESS (maybe just now): a re-send would
                        # start the action again, so only wait out the progress.
                        if waiter.wait(0.0, progress_timeout):
                            break
                        raise TimeoutError(
                            f"vehicle {self.sysid}: {command_name(command)} IN_PROGRESS, "
                            f"but no final COMMAND_ACK within {progress_timeout:g} s"
                        )
                    why = self._gone()
                    if why is not None:
                        # the whole budget (11 s) held the agent of a silent vehicle,
                        # in which it did not see it lost (as a transfer's, and a
                        # start's: mission_protocol.run_transfer, _start_once)
                        raise TimeoutError(
                            f"vehicle {self.sysid}: no COMMAND_ACK for {command_name(command)} "
                            f"after {confirmation} retries: {why}"
                        )
                else:
                    raise TimeoutError(
                        f"vehicle {self.sysid}: no COMMAND_ACK for {command_name(command)} "
                        f"after {retries} retries"
                    )
            finally:
                with self._acks_lock:
                    self._acks.pop(command, None)
        result = int(waiter.result)  # type: ignore[arg-type]
        if check and result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandError(
                f"vehicle {self.sysid}: {command_name(command)} refused: {result_name(result)}",
                result,
            )
        return result

    def set_message_interval(self, message: str | int, hz: float, **kw) -> None:
        """Ask for `message` (name or id) at `hz` (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        msg_id = (
            message if isinstance(message, int) else getattr(mavlink, f"MAVLINK_MSG_ID_{message}")
        )
        interval_us = -1.0 if hz <= 0 else 1e6 / hz
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, **kw)

    def request_message(self, message: str | int) -> None:
        """Ask for one `message` (name or id) now (MAV_CMD_REQUEST_MESSAGE); the
        message itself is the answer, so the COMMAND_ACK is not waited for."""
        msg_id = (
            message if isinstance(message, int) else getattr(mavlink, f"MAVLINK_MSG_ID_{message}")
        )
        request = mavlink.MAV_CMD_REQUEST_MESSAGE
        self.send(
            mavlink.MAVLink_command_long_message(
                self.sysid, self.compid, request, 0, msg_id, 0, 0, 0, 0, 0, 0
            )
        )

    def set_mode(self, mode: str, **kw) -> None:
        """Switch flight mode by name (ArduCopter: ``GUIDED``, ``AUTO``...; PX4:
        ``MISSION``, ``LOITER``, ``RTL``... as pymavlink names them)."""
        name = mode.upper()
        if self.autopilot == "px4":
            if name not in mavutil.px4_map:
                raise ValueError(f"unknown PX4 mode {mode!r} (one of {sorted(mavutil.px4_map)})")
            _, main, sub = mavutil.px4_map[name]
            params = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        else:
            modes = mavutil.mode_mapping_byname(self.vehicle_type) or {
                v: k for k, v in mavutil.mode_mapping_acm.items()
            }
            if name not in modes:
                raise ValueError(f"unknown ArduPilot mode {mode!r} (one of {sorted(modes)})")
            params = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes[name], 0)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, *params, **kw)

    def _until_accepted(
        self,
        what: str,
        send: Callable[[], None],
        timeout: float,
        retry_interval: float,
        *,
        said: float | None = None,
    ) -> None:
        # Refusals that go away by themselves (no position estimate yet) are
        # retried for a bounded time; the vehicle's STATUSTEXT says why. `said`:
        # the caller's whole timeout, of which `timeout` is what is left (the error
        # names the one the user gave: "within 1 s", not "within 0.99 s").
        deadline = time.monotonic() + timeout
        seen = len(self._statustexts)
        while True:
            try:
                send()
                return
            except CommandError as exc:
                last = exc
            if time.monotonic() + retry_interval > deadline:
                texts = list(self._statustexts)[seen:] or list(self._statustexts)[-1:]
                reason = f" ({texts[-1]})" if texts else ""
                raise ArmError(
                    f"vehicle {self.sysid} did not {what} within "
                    f"{timeout if said is None else said:.2g} s: "
                    f"{result_name(last.result)}{reason}",
                    last.result,
                )
            time.sleep(retry_interval)

    def arm(self, *, timeout: float = 30.0, retry_interval: float = 1.0) -> None:
        """Arm, retrying while the vehicle refuses for a bounded `timeout`.

        ArduPilot refuses to arm until it has a position estimate; the refusal
        comes with a STATUSTEXT ("PreArm: ..."), which :class:`ArmError` quotes.
        """
        self._until_accepted(
            "arm",
            lambda: self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1),
            timeout,
            retry_interval,
        )

    def start_mission(
        self, *, first: int = 0, last: int = 0, arm: bool = True, arm_timeout: float = 30.0
    ) -> None:
        """Start the uploaded mission with MAV_CMD_MISSION_START and check its ACK.

        With `arm`, a disarmed vehicle is armed first (ArduPilot in GUIDED,
        as it will not arm in AUTO; PX4 by the MISSION_START itself), retrying
        for up to `arm_timeout` seconds while the vehicle refuses.
        """
        if arm and not self.telemetry.armed and self.autopilot == "px4":
            # PX4 arms for MISSION_START itself (PX4 SITL: accepted disarmed, in
            # any mode). Armed first in AUTO.MISSION (where a mission that ended
            # with a landing leaves it), it flew at once, from the item current
            # before the upload, and a start that came late (the arm's ACK lost)
            # sent it back to item 0 past its release: a second kit at 20 % loss.
            self._until_accepted(
                "start the mission", lambda: self._start_once(first, last), arm_timeout, 0.5
            )
            return
        if arm and not self.telemetry.armed:
            deadline = time.monotonic() + arm_timeout
            if self.autopilot == "ardupilot" and self.telemetry.mode != "GUIDED":
                # ArduPilot refuses GUIDED, too, until it has a position estimate.
                self._until_accepted(
                    "switch to GUIDED", lambda: self.set_mode("GUIDED"), arm_timeout, 0.5
                )
            self._until_accepted(
                "arm",
                lambda: self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1),
                max(0.0, deadline - time.monotonic()),
                0.5,
                said=arm_timeout,
            )
        self._start_once(first, last)

    def _start_once(self, first: int, last: int) -> None:
        # MISSION_START is not idempotent: a copy re-sent because its ACK was
        # lost sends a vehicle that has flown on back to `first`, where it runs
        # the items again (seen in ``mrta demo`` at 20 % loss and speedup 200,
        # where the 1 s wait is over 3 mission minutes: a kit released twice
        # over the same victim). So it is re-sent only while the vehicle shows
        # no sign of flying the mission since the first copy went out: no
        # MISSION_CURRENT past `first`, nor at `first` in the mission mode. The
        # mode alone is not enough: the heartbeat that shows it may be lost too,
        # and a vehicle diverted next to `first` is past it within a second (seen
        # at 20 % loss: back to the victim it had just served, a second kit).
        # Nor is the streamed report enough: at speedup 200 and 20 % loss none may
        # come in the second waited, and a re-sent start sent a PX4 that had armed
        # in AUTO.MISSION and flown its release back to item 0 (a second kit). So
        # before a re-send the vehicle is asked for its MISSION_CURRENT now.
        #
        # At `first` itself only a HEARTBEAT sent after the copy tells: the mode
        # heard before it can be the old mission's. Seen in ``mrta demo`` at 10 %
        # loss and speedup 500: a PX4 diverted (AUTO.LOITER) at a lead point, its
        # last HEARTBEAT still saying MISSION, the start lost, taken as started;
        # it held there until its battery was empty.
        heard = self.tracker.current_reports
        error: TimeoutError | None = None
        for _ in range(RETRIES + 1):
            try:
                self.command(mavlink.MAV_CMD_MISSION_START, first, last, retries=0)
                return
            except TimeoutError as exc:
                error = exc
            why = self._gone()
            if why is not None:
                # Silent (a link lost right after the upload): eleven more copies and
                # asks took 22 s, in which its agent did not see it lost. Silent, not
                # only without HEARTBEATs, which a lossy link that still answers can
                # miss for the lost timeout (as an exchange's, Vehicle._gone).
                raise self._start_unknown(f"since: {why}") from error
            waited = time.monotonic()  # the copy has had time to arrive and be acted on
            if self.tracker.current_reports == heard:
                ask_mission_current(self, START_ASK_PERIOD_S, START_ASK_TIMEOUT_S)
            current = self.telemetry.mission_current
            if self.tracker.current_reports > heard and current is not None:
                if current > first or (current == first and self._flies_mission(first, waited)):
                    return  # started: only the ACK was lost
        assert error is not None
        raise error

    def _flies_mission(self, first: int, after: float) -> bool:
        """Is the vehicle, last seen at item `first`, flying its mission? Told by the
        first HEARTBEAT received after `after` (monotonic), or by MISSION_CURRENT
        past `first` meanwhile.

        Raises
        ------
        TimeoutError
            Neither came within :data:`START_MODE_TIMEOUT_S`: a re-sent start
            could send a vehicle that has just passed `first` back to it, and no
            start could leave it holding where it is.
        """
        deadline = time.monotonic() + START_MODE_TIMEOUT_S
        while time.monotonic() < deadline:
            t = self.telemetry
            if t.mission_current is not None and t.mission_current > first:
                return True
            if t.last_heartbeat > after:
                return t.mode in ("MISSION", "AUTO")
            why = self._gone()
            if why is not None:
                raise self._start_unknown(f"since: {why}")
            time.sleep(0.01)
        raise self._start_unknown(f"within {START_MODE_TIMEOUT_S:g} s to tell whether it started")

    def _start_unknown(self, why: str) -> TimeoutError:
        """A MISSION_START neither acknowledged nor shown by a HEARTBEAT `why`."""
        return TimeoutError(
            f"vehicle {self.sysid}: MAV_CMD_MISSION_START not acknowledged, and no HEARTBEAT {why}"
        )

    def set_current_item(self, seq: int) -> None:
        """Make mission item `seq` the one flown now (MAV_CMD_DO_SET_MISSION_CURRENT).

        The vehicle goes straight there, skipping the items before it.
        """
        self.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq)

    def wait_mission_current(self, seq: int, timeout: float, *, since: int | None = None) -> bool:
        """Wait until MISSION_CURRENT reports item `seq`; False if it did not in `timeout`.

        With `since` (a count of :attr:`TelemetryTracker.current_reports` taken
        before a command), the first report after it that shows `seq` or a later
        item counts: a fast vehicle may be past `seq` by the time it reports.
        """
        deadline = time.monotonic() + timeout
        while True:
            current = self.tracker.snapshot().mission_current
            if current == seq:
                return True
            if (
                since is not None
                and current is not None
                and current > seq
                and self.tracker.current_reports > since
            ):
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)

    def reposition(self, lat: float, lon: float, relative_alt_m: float | None) -> None:
        """Fly to a point now (COMMAND_INT MAV_CMD_DO_REPOSITION), switching to the
        autopilot's guided mode (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: ArduPilot
        GUIDED, PX4 AUTO.LOITER): a mission in progress stops, so that none of its
        items runs from here on. `relative_alt_m` None keeps the altitude (PX4 reads
        a DO_REPOSITION altitude as AMSL, so the bridge sends it none)."""
        # PX4 SITL takes DO_REPOSITION only in MAV_FRAME_GLOBAL_INT (MAV_RESULT 9,
        # COMMAND_UNSUPPORTED_MAV_FRAME, for frames 0, 3 and 6); with no altitude
        # that frame says the same as the relative one.
        frame = (
            mavlink.MAV_FRAME_GLOBAL_INT
            if relative_alt_m is None
            else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        )
        self.command_int(
            mavlink.MAV_CMD_DO_REPOSITION,
            frame,
            (-1.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, float("nan")),
            lat,
            lon,
            float("nan") if relative_alt_m is None else relative_alt_m,
        )

    def reset_battery(self, percent: float = 100.0) -> None:
        """Tell the autopilot its batteries are charged to `percent` (MAV_CMD_BATTERY_RESET,
        all batteries): a battery swap, in simulation, or after a swap its monitor does not see."""
        self.command(mavlink.MAV_CMD_BATTERY_RESET, 255, percent)

    def gripper(self, action: int, instance: int = 1) -> None:
        """MAV_CMD_DO_GRIPPER now: ``GRIPPER_ACTION_RELEASE`` or ``GRIPPER_ACTION_GRAB``."""
        self.command(mavlink.MAV_CMD_DO_GRIPPER, instance, action)

    def return_to_launch(self) -> None:
        """Fly home and land (MAV_CMD_NAV_RETURN_TO_LAUNCH)."""
        self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def wait_reached(self, seq: int, timeout: float) -> None:
        """Block until MISSION_ITEM_REACHED for `seq` (already reported counts)."""
        deadline = time.monotonic() + timeout
        while seq not in self.tracker.snapshot().items_reached:
            if time.monotonic() > deadline:
                raise TimeoutError(f"vehicle {self.sysid}: item {seq} not reached in {timeout:g} s")
            time.sleep(0.02)

