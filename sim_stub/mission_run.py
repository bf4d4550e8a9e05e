"""Mission execution of a stub vehicle, mixed into :class:`sim_stub.flight.Flight`.

Items run one after the other from the current index. A NAV item is flown by
the flight model's motion primitives; the DO items after it run at once, in
order, when it is done, as AP_Mission and PX4's navigator advance. What the
vehicle says about it is the flavour's: PX4 reports every item completed with
MISSION_ITEM_REACHED; ArduPilot reports NAV items only, names each item as it
starts ("Mission: 2 WP") and says "Reached command #N" for waypoints.

A PX4 upload replaces the mission at once (:meth:`MissionRunner.load_mission`)
and starts it from its first item. An ArduPilot upload edits it in place item
by item (:meth:`MissionRunner.edit_mission`) and keeps the current index; while
the vehicle flies a waypoint in AUTO every item written restarts the current
item, so that a DO item written there runs at once (ArduCopter's mission change
detector, as SITL shows it: it fires on every item written but home).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.flavour import Behaviour
from sim_stub.mission_store import NAV_COMMANDS, RELATIVE_FRAMES, MissionItem

__all__ = ["MissionRunner"]

_INFO = mavlink.MAV_SEVERITY_INFO
# Items ArduCopter flies in its WP sub mode, the one in which a mission change
# restarts the current item (mode_auto.cpp: do_nav_wp, do_loiter_*).
_WP_SUBMODE = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    }
)


class MissionRunner:
    """The mission half of :class:`~sim_stub.flight.Flight`.

    It uses the flight's state (``mission``, ``current``, ``events``, ...) and
    motion primitives (``_move``, ``_hover``, ``_fly_land``, ``_fly_rtl``) and
    payload control (``release``, ``grab``).
    """

    @property
    def mission_done(self) -> bool:
        return bool(self.mission) and self._index() >= len(self.mission)

    def load_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.reached = []
        self.reached_at = []
        self.current = self.flavour.first_item
        self._phase = 0
        self._hold_left = 0.0
        self._finished = False
        self._started = self._active = None

    def edit_mission(self, items: list[MissionItem], written: int | None) -> None:
        """ArduPilot's upload: the mission changed in place, the current index is kept.

        `written` is the sequence number of the item just stored, or None when
        an upload starts (the mission was truncated to its new length).
        """
        self.mission = list(items)
        if written is None:
            self.reached = []
            self.reached_at = []
            return
        if (
            self.behaviour is Behaviour.MISSION
            and self._active in _WP_SUBMODE
            and 0 <= self._index() < len(self.mission)
        ):
            # mode_auto.cpp: a changed mission restarts the current command, which
            # runs whatever item sits at the current index now (even a DO_GRIPPER).
            self._phase = 0
            self._hold_left = 0.0
            self._begin()
            self.events.append(
                ("text", mavlink.MAV_SEVERITY_CRITICAL, "Auto mission changed, restarted command")
            )

    def set_current(self, seq: int) -> bool:
        if not self.flavour.first_item <= seq < self.flavour.first_item + len(self.mission):
            return False
        self.current = seq
        self._phase = 0
        self._hold_left = 0.0
        self._finished = False
        self._started = self._active = None
        return True

    def _reset_mission(self) -> None:
        # AP_Arming_Copter::disarm resets the mission; in AUTO it starts over at
        # item 1 at once (without moving: the motors are off).
        self.current = self.flavour.first_item
        self._phase = 0
        self._hold_left = 0.0
        self._finished = False
        self._started = self._active = None
        if self.behaviour is Behaviour.MISSION and self.mission:
            self._begin()

    def takeoff_next(self) -> bool:
        """The next NAV item from the current one is a NAV_TAKEOFF (AP_Mission)."""
        start = self._index() if 0 <= self._index() < len(self.mission) else 0
        for item in self.mission[start:]:
            if item.command in NAV_COMMANDS:
                return item.command == mavlink.MAV_CMD_NAV_TAKEOFF
        return False

    def _has_nav_after(self, i: int) -> bool:
        return any(it.command == mavlink.MAV_CMD_NAV_WAYPOINT for it in self.mission[i:])

    def _index(self) -> int:
        return self.current - self.flavour.first_item

    def _item_alt(self, item: MissionItem) -> float:
        if item.frame in RELATIVE_FRAMES:
            return item.z
        return item.z - self.home_alt_amsl

    def _complete_item(self) -> None:
        command = self.mission[self._index()].command
        if command in NAV_COMMANDS or self.flavour.reports_do_reached:
            self.reached.append(self.current)
            self.events.append(("reached", self.current))
            if self.flavour.item_names and command == mavlink.MAV_CMD_NAV_WAYPOINT:
                self.events.append(("text", _INFO, f"Reached command #{self.current}"))
        self.current += 1
        self._phase = 0
        self._hold_left = 0.0

    def _begin(self) -> None:
        """Start the item at the current index: DO items there run at once, in order."""
        names = self.flavour.item_names
        self._active = None
        while 0 <= self._index() < len(self.mission):
            item = self.mission[self._index()]
            if names:
                self.events.append(
                    ("text", _INFO, f"Mission: {self.current} {names.get(item.command, '?')}")
                )
            if item.command in NAV_COMMANDS:
                self._active = item.command
                break
            self._do_item(item)
        self._started = self.current

    def _do_item(self, item: MissionItem) -> None:
        cmd = item.command
        if cmd == mavlink.MAV_CMD_DO_GRIPPER:
            if item.param2 == mavlink.GRIPPER_ACTION_RELEASE:
                self.release(self.current)
            elif item.param2 == mavlink.GRIPPER_ACTION_GRAB:
                self.grab(self.current)
        elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
            self.speed = min(float(item.param2), 30.0)
        self._complete_item()  # (any other DO item is accepted at upload, nothing to do)

    def _fly_mission(self, dt: float) -> float:
        if self._started != self.current:
            events = len(self.events)
            self._begin()
            if len(self.events) != events:
                return dt  # end the step here, so what was said is stamped with its time
        i = self._index()
        if not 0 <= i < len(self.mission):
            if self.mission and not self._finished:
                self._finished = True
                self.events.append(
                    ("text", mavlink.MAV_SEVERITY_INFO, "Mission finished, loitering")
                )
            return self._hover(dt)
        item = self.mission[i]
        cmd = item.command
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            left, arrived = self._move(self.n, self.e, max(self._item_alt(item), 1.0), dt)
            if arrived:
                self._complete_item()
            return left
        if cmd in (
            mavlink.MAV_CMD_NAV_WAYPOINT,
            mavlink.MAV_CMD_NAV_LOITER_TIME,
            mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        ):
            if self._phase == 0:
                tn, te = self.frame.to_ne(item.lat, item.lon)
                left, arrived = self._move(tn, te, self._item_alt(item), dt)
                if not arrived:
                    return left
                if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
                    self._phase = 2
                else:
                    self._phase, self._hold_left = 1, max(0.0, item.param1)
                dt = left
            if self._phase == 2:
                return self._hover(dt)
            spend = min(dt, self._hold_left)
            self._hover(spend)
            self._hold_left -= spend
            if self._hold_left <= 1e-9:
                self._complete_item()
            return dt - spend
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if item.x == 0 and item.y == 0:
                n = e = None
            else:
                n, e = self.frame.to_ne(item.lat, item.lon)
            left = self._fly_land(dt, n, e)
            if self.landed and not self.flavour.disarm_resets_mission:
                self._complete_item()  # (ArduPilot disarmed first and reset the mission)
            return left
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            left = self._fly_rtl(dt)
            if self.landed:
                self._complete_item()
            return left
        self._complete_item()  # accepted at upload but nothing to fly
        return dt
