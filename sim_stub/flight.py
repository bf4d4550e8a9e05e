"""Kinematic flight of one vehicle: modes, mission execution, battery, payload.

Motion is kinematic in a local north/east frame around the vehicle's first home
(ellipsoidal radii of curvature at that latitude: well under a metre from the
azimuthal equidistant projection within tens of kilometres). Horizontal motion
is at the cruise speed, vertical at the climb or descent rate, both at once;
from the ground a vehicle first climbs vertically to 10 m (or the target
altitude if lower). Simulated time is advanced in arbitrary steps: every
activity consumes exactly the time it needs and hands the rest of the step to
the next one, so item timing and distances do not depend on the step size
(speedup).

Mission items flown: NAV_TAKEOFF (climb in place), NAV_WAYPOINT (fly there,
hold param1 seconds), NAV_LOITER_TIME (fly there, loiter param1 seconds),
NAV_LOITER_UNLIM, NAV_LAND (fly above the point, or land here if x = y = 0),
NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED (param2 m/s) and DO_GRIPPER (param2 = 0
releases one kit, 1 grabs). DO items run at once, in order, when the NAV item
before them is done, as AP_Mission and PX4's navigator advance. A vehicle on
the ground in mission mode with a positional item takes off by itself (no
NAV_TAKEOFF needed). Touching down disarms. The battery failsafe lands in place
when the battery is empty. ``autocontinue`` is not honoured: every item
continues to the next.

The flavour decides the rest (:class:`sim_stub.flavour.Flavour`): PX4 reports
every item completed as reached, DO items included, replaces the mission at
once when an upload is complete (starting from its first item; in mission mode
an airborne vehicle flies it straight away) and, disarmed on the ground within
50 m of home for ``turnaround_s``, gets a fresh battery and a full payload.
ArduPilot reports NAV items only, names each item as it starts, edits the
mission in place item by item during an upload (restarting the current item
while it flies a waypoint), resets the mission when it disarms, has a servo
gripper that says what it does, and refills only when told to
(MAV_CMD_BATTERY_RESET, a DO_GRIPPER grab command, or :meth:`Flight.refill`).
Mission execution is in :mod:`sim_stub.mission_run`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.battery import Battery
from sim_stub.config import VehicleConfig
from sim_stub.flavour import Behaviour, Flavour
from sim_stub.gripper import ServoGripper
from sim_stub.mission_run import MissionRunner
from sim_stub.mission_store import MissionItem

__all__ = ["Flight", "LocalFrame", "Release"]

_A = 6378137.0
_E2 = 6.69437999014e-3
_CLEARANCE_M = 10.0
_HOME_RADIUS_M = 50.0
_INFO = mavlink.MAV_SEVERITY_INFO


class LocalFrame:
    """North/east metres around an origin, with the radii of curvature there."""

    def __init__(self, lat: float, lon: float) -> None:
        self.lat0 = lat
        self.lon0 = lon
        s = math.sin(math.radians(lat))
        w = 1.0 - _E2 * s * s
        self._m = math.radians(1.0) * _A * (1.0 - _E2) / w**1.5  # metres per degree north
        self._n = math.radians(1.0) * _A / math.sqrt(w) * math.cos(math.radians(lat))

    def to_ne(self, lat: float, lon: float) -> tuple[float, float]:
        return (lat - self.lat0) * self._m, (lon - self.lon0) * self._n

    def to_latlon(self, n: float, e: float) -> tuple[float, float]:
        return self.lat0 + n / self._m, self.lon0 + e / self._n


@dataclass(frozen=True)
class Release:
    """One survival kit released: at which item (None for a command), where, when."""

    seq: int | None
    lat: float
    lon: float
    alt_m: float
    sim_time_s: float


class Flight(MissionRunner):
    """Physical state and behaviour of one vehicle.

    ``events`` collects what the wire should hear about, as tuples:
    ``("reached", seq)``, ``("text", severity, text)``, ``("released", Release)``,
    ``("landed",)``; the vehicle drains it after each step.
    """

    def __init__(
        self,
        flavour: Flavour,
        config: VehicleConfig,
        home: tuple[float, float, float],
    ) -> None:
        self.flavour = flavour
        self.config = config
        lat, lon, alt = home
        self.frame = LocalFrame(lat, lon)
        self.home_n, self.home_e = 0.0, 0.0
        self.home_alt_amsl = float(alt)
        self.n, self.e, self.alt = 0.0, 0.0, 0.0  # alt above home, metres
        self.vn = self.ve = self.vd = 0.0
        self.armed = False
        self.landed = True
        self.custom_mode = flavour.boot_mode
        self.speed = config.cruise_speed_ms
        self.battery = Battery(config.battery or flavour.battery)
        self.gripper = ServoGripper() if flavour.servo_gripper else None
        self.payload = config.payload_capacity
        self.mission: list[MissionItem] = []
        self.current = flavour.first_item
        self.reached: list[int] = []
        self.reached_at: list[tuple[int, float]] = []  # (seq, simulated second)
        self.releases: list[Release] = []
        self.refills = 0
        self.sim_time = 0.0
        self.events: list[tuple] = []
        self.failsafe = False
        self._phase = 0
        self._hold_left = 0.0
        self._target: tuple[float, float, float] | None = None
        self._takeoff_alt = config.takeoff_alt_m
        self._ground_s = 0.0
        self._finished = False
        self._started: int | None = None  # index of the item started last
        self._active: int | None = None  # its command when a NAV item (flown now)

    # Views ---------------------------------------------------------------------------

    @property
    def behaviour(self) -> Behaviour:
        return self.flavour.behaviour(self.custom_mode)

    @property
    def lat_lon(self) -> tuple[float, float]:
        return self.frame.to_latlon(self.n, self.e)

    @property
    def home_lat_lon(self) -> tuple[float, float]:
        return self.frame.to_latlon(self.home_n, self.home_e)

    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.vd < -0.1 and self.alt < _CLEARANCE_M:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.vd > 0.1 and self.behaviour in (Behaviour.LAND, Behaviour.RTL):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # Control (commands call these) -------------------------------------------------------

    def set_mode(self, custom_mode: int) -> None:
        if custom_mode != self.custom_mode:
            self.custom_mode = custom_mode
            self._phase = 0
            self._hold_left = 0.0
            self._started = self._active = None  # AUTO (re)starts the current item
            if self.landed or self.behaviour not in (Behaviour.GUIDED, Behaviour.HOLD):
                self._target = None

    def set_behaviour(self, behaviour: Behaviour) -> None:
        self.set_mode(self.flavour.mode_for[behaviour])

    def takeoff(self, alt_m: float) -> None:
        """Climb in place to `alt_m` above home (PX4 AUTO.TAKEOFF, ArduCopter GUIDED)."""
        self._takeoff_alt = max(alt_m, 1.0)
        self.set_behaviour(Behaviour.TAKEOFF)
        if self.behaviour is Behaviour.GUIDED:
            # ArduCopter has no take-off mode: it climbs to a GUIDED target overhead.
            self._target = (self.n, self.e, self._takeoff_alt)

    def reposition(self, lat: float, lon: float, alt_m: float) -> None:
        n, e = self.frame.to_ne(lat, lon)
        self.set_behaviour(Behaviour.GUIDED)
        self._target = (n, e, alt_m)

    def release(self, seq: int | None) -> bool:
        """Release one kit, by mission item `seq` or by a command (None)."""
        self._gripper_texts(self.gripper.release(self.sim_time) if self.gripper else [])
        if self.payload <= 0:
            self.events.append(("text", mavlink.MAV_SEVERITY_WARNING, "Gripper: no payload left"))
            dropped = False
        else:
            self.payload -= 1
            lat, lon = self.lat_lon
            rel = Release(seq, lat, lon, self.alt, self.sim_time)
            self.releases.append(rel)
            self.events.append(("released", rel))
            dropped = True
        if self.gripper and seq is not None:
            self.events.append(("text", _INFO, "Gripper Released"))  # AP_Mission's own
        return dropped

    def grab(self, seq: int | None) -> None:
        """Close the gripper; a grab command (`seq` None) loads a full set of kits."""
        self._gripper_texts(self.gripper.grab(self.sim_time) if self.gripper else [])
        if seq is None:
            self.payload = self.config.payload_capacity
        elif self.gripper:
            self.events.append(("text", _INFO, "Gripper Grabbed"))

    def _gripper_texts(self, texts: list[str]) -> None:
        self.events.extend(("text", _INFO, t) for t in texts)

    def refill(self) -> None:
        """A fresh battery and a full payload, as after a turnaround at the depot."""
        self.battery.swap()
        self.payload = self.config.payload_capacity
        self.failsafe = False
        self.refills += 1
        self.events.append(("text", _INFO, "Battery swapped, payload refilled"))

    def reset_battery(self, fraction: float) -> None:
        """MAV_CMD_BATTERY_RESET: the battery at `fraction` of full (1 = a new pack)."""
        if fraction >= 1.0:
            self.battery.swap()
        else:
            self.battery.set_remaining(max(0.0, fraction))
        self.failsafe = self.failsafe and self.battery.empty

    def arm(self) -> None:
        self.armed = True
        self._ground_s = 0.0

    def disarm(self) -> None:
        self.armed = False
        if self.flavour.disarm_resets_mission:
            self._reset_mission()

    # Time ------------------------------------------------------------------------------

    def advance(self, dt: float) -> None:
        """Advance simulated time by `dt` seconds."""
        if dt <= 0:
            return
        used_before = self.battery.used
        n0, e0, a0 = self.n, self.e, self.alt
        total = dt
        for _ in range(10_000):
            if dt <= 1e-9:
                break
            events = len(self.events)
            left = self._step(dt)
            self.sim_time += dt - left
            dt = left
            # A step ends when its activity ends, so this is the exact time of an item.
            for ev in self.events[events:]:
                if ev[0] == "reached":
                    self.reached_at.append((ev[1], self.sim_time))
        self.sim_time += max(dt, 0.0)  # anything left over was idle time
        if self.gripper is not None:
            self._gripper_texts(self.gripper.update(self.sim_time))
        self.battery.note_rate(used_before, total)
        self.vn, self.ve, self.vd = (
            (self.n - n0) / total,
            (self.e - e0) / total,
            (a0 - self.alt) / total,
        )

    def _step(self, dt: float) -> float:
        """Spend up to `dt` on the current activity; return the time not used."""
        if self.landed:
            if not self.armed:
                self._on_ground_idle(dt)
                return 0.0
            if not self._wants_to_fly():
                return 0.0
            self.landed = False
            self._finished = False
            return dt
        if self.battery.empty and not self.failsafe:
            self.failsafe = True
            self.events.append(("text", mavlink.MAV_SEVERITY_EMERGENCY, "Battery empty: landing"))
            self.set_behaviour(Behaviour.LAND)
            return dt
        dt = self._cap_to_empty(dt)
        b = self.behaviour
        if b is Behaviour.MISSION:
            return self._fly_mission(dt)
        if b is Behaviour.TAKEOFF:
            left, arrived = self._move(self.n, self.e, self._takeoff_alt, dt)
            if arrived:
                self.set_behaviour(Behaviour.HOLD)
            return left
        if b is Behaviour.RTL:
            return self._fly_rtl(dt)
        if b is Behaviour.LAND:
            return self._fly_land(dt, None, None)
        if self._target is not None:
            left, arrived = self._move(*self._target, dt)
            if arrived:
                self._target = None
            return left
        return self._hover(dt)

    def _cap_to_empty(self, dt: float) -> float:
        # Stop the step when the battery runs out, so the failsafe starts on time.
        if self.battery.empty:
            return dt
        pack = self.battery.pack
        fastest = max(self.speed / pack.full_range_m, 1.0 / pack.hover_endurance_s)
        return min(dt, max(1e-3, self.battery.remaining / fastest))

    def _wants_to_fly(self) -> bool:
        b = self.behaviour
        if b is Behaviour.TAKEOFF:
            return True
        if b is Behaviour.MISSION:
            i = self._index()
            if not 0 <= i < len(self.mission):
                return False
            return self.mission[i].command not in (
                mavlink.MAV_CMD_NAV_LAND,
                mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            ) or self._has_nav_after(i)
        if b in (Behaviour.GUIDED, Behaviour.HOLD) and self._target is not None:
            return self._target[2] > 0.5
        return False

    def _on_ground_idle(self, dt: float) -> None:
        if not self.flavour.refills_on_ground:
            return
        at_home = math.hypot(self.n - self.home_n, self.e - self.home_e) <= _HOME_RADIUS_M
        if not at_home:
            self._ground_s = 0.0
            return
        self._ground_s += dt
        full = self.battery.used == 0.0 and self.payload == self.config.payload_capacity
        if not full and self._ground_s >= self.config.turnaround_s:
            self.refill()

    # Motion primitives -----------------------------------------------------------------

    def _move(self, tn: float, te: float, talt: float, dt: float) -> tuple[float, bool]:
        """Fly towards (tn, te, talt) for up to dt; return (time left, arrived)."""
        if self.alt < min(talt, _CLEARANCE_M) - 1e-6 and (tn, te) != (self.n, self.e):
            # Off the ground (or low): climb vertically first.
            left, arrived = self._move(self.n, self.e, min(talt, _CLEARANCE_M), dt)
            if not arrived:
                return left, False
            dt = left
        dn, de, dv = tn - self.n, te - self.e, talt - self.alt
        dh = math.hypot(dn, de)
        th = dh / self.speed
        rate = self.config.climb_rate_ms if dv > 0 else self.config.descent_rate_ms
        tv = abs(dv) / rate
        need = max(th, tv)
        if dt >= need:
            used, moved = need, dh
            self.n, self.e, self.alt = tn, te, talt
            arrived = True
        else:
            used = dt
            moved = min(dh, self.speed * dt)
            if dh > 0:
                self.n += dn / dh * moved
                self.e += de / dh * moved
            self.alt += math.copysign(min(abs(dv), rate * dt), dv)
            arrived = False
        self.battery.fly(moved)
        self.battery.hover(max(0.0, used - min(used, th)))
        return dt - used, arrived

    def _hover(self, dt: float) -> float:
        self.battery.hover(dt)
        return 0.0

    def _touchdown(self) -> None:
        self.alt = 0.0
        self.landed = True
        self.armed = False
        self._ground_s = 0.0
        self.events.append(("landed",))
        self.events.append(("text", _INFO, self.flavour.disarm_text))
        if self.flavour.disarm_resets_mission and not self._flying_rtl_item():
            self._reset_mission()

    def _flying_rtl_item(self) -> bool:
        # A mission's NAV_RETURN_TO_LAUNCH completes at touchdown, before the disarm
        # (SITL: MISSION_ITEM_REACHED, then the mission is complete).
        i = self._index()
        return (
            self.behaviour is Behaviour.MISSION
            and 0 <= i < len(self.mission)
            and self.mission[i].command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
        )

    def _fly_land(self, dt: float, n: float | None, e: float | None) -> float:
        if self._phase == 0 and n is not None and e is not None:
            left, arrived = self._move(n, e, max(self.alt, 0.0), dt)
            if not arrived:
                return left
            dt = left
        self._phase = 1
        left, arrived = self._move(self.n, self.e, 0.0, dt)
        if arrived:
            self._touchdown()
        return left

    def _fly_rtl(self, dt: float) -> float:
        if self._phase == 0:
            left, arrived = self._move(self.n, self.e, max(self.alt, self.config.rtl_alt_m), dt)
            if not arrived:
                return left
            self._phase, dt = 1, left
        if self._phase == 1:
            left, arrived = self._move(self.home_n, self.home_e, self.alt, dt)
            if not arrived:
                return left
            self._phase, dt = 2, left
        left, arrived = self._move(self.n, self.e, 0.0, dt)
        if arrived:
            self._touchdown()
        return left
