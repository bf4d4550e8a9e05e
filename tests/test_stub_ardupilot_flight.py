"""ArduPilot flight habits of the stub, each test run on the stub and on ArduCopter SITL.

The same test body talks pymavlink to a vehicle given by URL: the stub's
ArduPilot flavour, then real ArduCopter SITL (``tests/sitl.py``, speedup 10;
skipped when the binary is absent), which is the judge. One vehicle of each
serves the whole module; every test starts on the ground, disarmed, with a
mission of its own. Waits are written in simulated seconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm, VehicleConfig
from tests.recording_gcs import Gcs, Item
from tests.sitl import HOME, sitl

ACC, DENIED, FAILED, UNSUPPORTED = 0, 2, 4, 3
GUIDED, AUTO, LAND = 4, 3, 9
NAN = math.nan
STUB_SPEEDUP = 10.0  # as SITL's, so that both move as much between messages
RESTARTED = "Auto mission changed, restarted command"
CHANGE_MODE = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@dataclass
class Target:
    """The vehicle under test: its recording GCS, and the swarm when it is the stub."""

    kind: str
    gcs: Gcs
    swarm: Swarm | None = None

    def state(self):
        return self.swarm.state(1) if self.swarm else None


def _session(kind: str, url: str, sysid: int, speedup: float, swarm=None):
    g = Gcs(url, sysid, time_scale=speedup)
    try:
        assert g.recv("HEARTBEAT", 15) is not None, "no heartbeat"
        g.request_streams()
        assert g.wait_text("EKF3 IMU0 is using GPS", 60, since=0) is not None
        yield Target(kind, g, swarm)
    finally:
        g.close()


@pytest.fixture(scope="module", params=["stub", "sitl"])
def target(request):
    if request.param == "stub":
        config = VehicleConfig(position_delay_s=0.5, turnaround_s=1.0)
        home = (HOME[0], HOME[1])
        with Swarm(
            1,
            autopilot="ardupilot",
            speedup=STUB_SPEEDUP,
            home=home,
            home_alt_m=HOME[2],
            config=config,
        ) as swarm:
            yield from _session("stub", swarm.endpoints[0][1], 1, STUB_SPEEDUP, swarm)
    else:
        with sitl("ardupilot", 1) as vehicles:
            v = vehicles[0]
            yield from _session("sitl", v.url, v.sysid, v.speedup)


@pytest.fixture
def t(target):
    """The module's vehicle, brought down to the ground and disarmed."""
    g = target.gcs
    if g.armed():
        g.set_mode(LAND)
        assert g.wait(lambda: not g.armed(), 120), "could not land before the test"
    return target


# Mission items and geometry ----------------------------------------------------------


def _at(north: float, east: float = 0.0) -> tuple[float, float]:
    lat = HOME[0] + north / 111_132.0
    return lat, HOME[1] + east / (111_320.0 * math.cos(math.radians(HOME[0])))


def _north_of_home(pos: tuple[float, float]) -> float:
    return (pos[0] - HOME[0]) * 111_132.0


def _home() -> Item:
    return Item(mavlink.MAV_CMD_NAV_WAYPOINT, HOME[0], HOME[1], 0.0, frame=0)


def _takeoff(alt: float = 20.0) -> Item:
    return Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=alt)


def _wp(north: float, east: float = 0.0, alt: float = 20.0) -> Item:
    return Item(mavlink.MAV_CMD_NAV_WAYPOINT, *_at(north, east), alt)


def _grip(action: int = mavlink.GRIPPER_ACTION_RELEASE) -> Item:
    return Item(mavlink.MAV_CMD_DO_GRIPPER, frame=mavlink.MAV_FRAME_MISSION, p1=1, p2=action)


def _land() -> Item:
    return Item(mavlink.MAV_CMD_NAV_LAND)


def _in_order(texts: list[str], expected: list[str]) -> bool:
    """`expected` appear in `texts` in this order (others may come between)."""
    it = iter(texts)
    return all(any(e == x for x in it) for e in expected)


def _start(g: Gcs, items: list[Item]) -> None:
    """Upload `items`, then GUIDED, arm and MISSION_START, as the bridge starts one."""
    assert g.upload(items) == mavlink.MAV_MISSION_ACCEPTED
    assert g.set_mode(GUIDED) == ACC
    assert g.arm(), "did not arm"
    assert g.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == ACC


def _landed_and_disarmed(g: Gcs, sim_s: float = 200.0) -> None:
    assert g.wait(lambda: g.armed(), 10), "never armed"
    assert g.wait(lambda: not g.armed(), sim_s), "still armed"


# Tests -------------------------------------------------------------------------------


def test_nav_items_reached_gripper_texts_and_the_end_of_a_mission(t):
    g = t.gcs
    m = g.mark()
    assert g.command(mavlink.MAV_CMD_DO_GRIPPER, 1, mavlink.GRIPPER_ACTION_GRAB) == ACC
    assert g.wait(lambda: "Gripper load grabbed" in g.texts(m), 5)
    gripper = [x for x in g.texts(m) if x.startswith("Gripper")]
    assert gripper in (
        ["Gripper load grabbing", "Gripper load grabbed"],
        ["Gripper load grabbed"],  # it was grabbed already
    )
    if t.swarm:
        assert t.state().payload == VehicleConfig().payload_capacity  # the grab loads kits
    m = g.mark()
    items = [_home(), _takeoff(15), _wp(40), _grip(), _wp(40, 30), _grip(), _land()]
    _start(g, items)
    _landed_and_disarmed(g)
    assert g.wait(lambda: g.current_seq() == 1, 10)
    texts = g.texts(m)
    # NAV items only: no MISSION_ITEM_REACHED for the DO_GRIPPERs (3, 5), none
    # for the NAV_LAND (the land detector disarms first and resets the mission).
    assert g.reached(m) == [1, 2, 4]
    assert _in_order(texts, [
        "Mission: 1 Takeoff", "Mission: 2 WP", "Reached command #2",
        "Mission: 3 Gripper", "Gripper load releasing", "Gripper Released",
        "Mission: 4 WP", "Gripper load released", "Reached command #4",
        # a second release without a grab: the gripper says it is released already
        "Mission: 5 Gripper", "Gripper load released", "Gripper Released",
        "Mission: 6 Land", "Disarming motors", "Mission: 1 Takeoff",
    ]), texts  # fmt: skip
    assert "Reached command #1" not in texts and "Reached command #6" not in texts
    assert g.mode() == "AUTO" and g.current_seq() == 1
    if t.swarm:
        state = t.state()
        assert [r.seq for r in state.releases[-2:]] == [3, 5]
        assert state.payload == VehicleConfig().payload_capacity - 2
    # An upload now (AUTO, disarmed, item 1 a take-off) restarts and runs nothing.
    m = g.mark()
    assert g.upload([_home(), _takeoff(15), _grip(), _wp(40), _land()]) == 0
    time.sleep(5.0 / g.time_scale)
    assert not [x for x in g.texts(m) if x.startswith(("Mission:", "Auto mission", "Gripper"))]
    assert g.mode() == "AUTO" and not g.armed() and g.rel_alt() < 0.5


def test_battery_drains_like_sitl_and_comes_back_only_by_battery_reset(t):
    g = t.gcs
    assert g.command(mavlink.MAV_CMD_BATTERY_RESET, 255, 100) == ACC
    assert g.wait(lambda: g.battery_percent() == 100, 10)
    m = g.mark()
    _start(g, [_home(), _takeoff(20), _wp(80), _wp(80, 60), _wp(0), _land()])
    _landed_and_disarmed(g)
    # Percent against simulated time, from takeoff to touchdown.
    samples, now = [], None
    for msg in g.messages(("GLOBAL_POSITION_INT", "BATTERY_STATUS"), m):
        if msg.get_type() == "GLOBAL_POSITION_INT":
            now = (msg.time_boot_ms / 1000.0, msg.relative_alt / 1000.0)
        elif now is not None and now[1] > 1.0:
            samples.append((now[0], msg.battery_remaining))
    (t0, p0), (t1, p1) = samples[0], samples[-1]
    rate = (p0 - p1) / (t1 - t0)
    assert 0.15 < rate < 0.3, f"{rate:.3f} %/s over {t1 - t0:.0f} s"  # SITL: 0.22 %/s
    after = g.recv("BATTERY_STATUS", 3).battery_remaining
    assert after <= 95
    # On the ground at home, disarmed: no refill by itself (the stub's turnaround is 1 s).
    assert _dist(g.position(), HOME) < 5.0
    time.sleep(20.0 / g.time_scale)
    assert g.recv("BATTERY_STATUS", 3).battery_remaining == after
    if t.swarm:
        assert t.state().refills == 0
    assert g.command(mavlink.MAV_CMD_BATTERY_RESET, 1, 50) == ACC
    assert g.wait(lambda: g.battery_percent() == 50, 10)
    assert g.command(mavlink.MAV_CMD_BATTERY_RESET, 255, 150) == ACC  # clamped to 100
    assert g.wait(lambda: g.battery_percent() == 100, 10)
    assert g.wait(lambda: g.last("SYS_STATUS").battery_remaining == 100, 10)


def test_auto_refused_armed_on_the_ground_without_a_takeoff_first(t):
    g = t.gcs
    assert g.upload([_home(), _wp(30), _land()]) == mavlink.MAV_MISSION_ACCEPTED
    assert g.set_mode(GUIDED) == ACC
    assert g.arm()
    m = g.mark()
    assert g.set_mode(AUTO) == FAILED
    assert g.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == FAILED
    failed = "Mode change to AUTO failed: init failed"
    assert g.wait(lambda: g.texts(m).count(failed) == 2, 5), g.texts(m)
    assert g.texts(m).count("Auto: Missing Takeoff Cmd") == 2
    assert g.wait(lambda: g.mode() == "GUIDED", 5)
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACC


def test_upload_in_flight_and_the_safe_replan_through_guided(t):
    g = t.gcs
    kits0 = t.state().payload if t.swarm else None
    _start(g, [_home(), _takeoff(20), _wp(20), _wp(160), _wp(160, 60), _land()])
    m = g.mark()
    assert g.wait_text("Mission: 3 WP", 120, since=m) is not None
    time.sleep(2.0 / g.time_scale)  # on the 140 m leg to item 3

    # 1. Upload in AUTO: written item by item at the kept index 3; each item
    #    restarts the current one, and the DO_GRIPPER written at 3 runs on the way.
    m = g.mark()
    new = [_home(), _takeoff(20), _wp(20), _grip(), _wp(100, 100), _land()]
    assert g.upload(new) == mavlink.MAV_MISSION_ACCEPTED
    gripper_ran = [
        "Mission: 3 WP", RESTARTED, "Mission: 3 Gripper", "Gripper Released", "Mission: 4 WP",
        RESTARTED,
    ]  # fmt: skip
    assert g.wait(lambda: _in_order(g.texts(m), gripper_ran), 10), g.texts(m)
    time.sleep(0.5)
    texts = g.texts(m)
    # One restart per item written but home (the stub; SITL may fold two items
    # written within one of its loops into one restart).
    restarts = texts.count(RESTARTED)
    assert restarts == len(new) - 1 if t.swarm else 3 <= restarts <= len(new) - 1, texts
    assert "Mission: 1 Takeoff" not in texts and g.reached(m) == []
    assert g.recv("MISSION_CURRENT", 5, lambda c: c.seq == 4, since=m) is not None
    if t.swarm:
        release = t.state().releases[-1]
        assert release.seq == 3 and t.state().payload == kits0 - 1
        assert 20.0 < _north_of_home((release.lat, release.lon)) < 150.0  # on the way
    assert g.armed() and g.mode() == "AUTO"

    # 2. The safe sequence: DO_REPOSITION with the change-mode flag stops the mission.
    target = _at(40, 20)
    assert g.command_int(mavlink.MAV_CMD_DO_REPOSITION, REL, -1, 0, 0, NAN, *target, 20) == DENIED
    assert g.command(mavlink.MAV_CMD_DO_REPOSITION, -1, CHANGE_MODE, 0, NAN, *target, 20) == (
        UNSUPPORTED
    )
    assert g.mode() == "AUTO"
    repo = (mavlink.MAV_CMD_DO_REPOSITION, REL, -1, CHANGE_MODE, 0, NAN, *target, 20)
    assert g.command_int(*repo) == ACC
    assert g.wait(lambda: g.mode() == "GUIDED", 5)
    m = g.mark()
    replan = [_home(), _takeoff(20), _wp(30, 10), _grip(), _land()]
    assert g.upload(replan) == mavlink.MAV_MISSION_ACCEPTED
    assert g.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2) == ACC
    assert g.recv("MISSION_CURRENT", 5, lambda c: c.seq == 2, since=m) is not None
    pos = g.position()
    assert g.wait(lambda: _dist(g.position(), target) < 3.0, 60), (pos, g.position())
    # Nothing of the mission ran in GUIDED: no item started, restarted or reached.
    assert not [x for x in g.texts(m) if x.startswith(("Mission:", "Auto mission", "Gripper"))]
    assert g.reached(m) == [] and g.mode() == "GUIDED"

    # 3. AUTO resumes at the item set, and flies the rest of the new mission.
    m = g.mark()
    assert g.set_mode(AUTO) == ACC
    _landed_and_disarmed(g)
    assert g.reached(m) == [2]
    assert _in_order(
        g.texts(m), ["Mission: 2 WP", "Mission: 3 Gripper", "Gripper Released", "Mission: 4 Land"]
    )
    if t.swarm:
        assert t.state().payload == kits0 - 2


def _dist(a, b) -> float:
    if a is None:
        return math.inf
    dn = (a[0] - b[0]) * 111_132.0
    de = (a[1] - b[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


# The stub alone ----------------------------------------------------------------------


def test_servo_gripper_texts():
    from sim_stub.gripper import ServoGripper

    grip = ServoGripper(actuation_s=0.5)
    assert grip.release(0.0) == ["Gripper load releasing"]
    assert grip.release(0.2) == []  # still moving: AP_Gripper_Servo says nothing
    assert grip.update(0.4) == [] and grip.update(0.5) == ["Gripper load released"]
    assert grip.release(3.0) == ["Gripper load released"]  # released already
    assert grip.grab(4.0) == ["Gripper load grabbing"]
    assert grip.update(4.6) == ["Gripper load grabbed"] and grip.update(5.0) == []
    assert grip.grab(6.0) == ["Gripper load grabbed"]


def test_refill_api_and_px4_habits_kept():
    config = VehicleConfig(position_delay_s=0.5)
    with Swarm(1, autopilot="ardupilot", speedup=10, config=config) as swarm:
        swarm.vehicle(1).set_battery(0.3)
        swarm.vehicle(1).set_payload(0)
        swarm.vehicle(1).refill()
        state = swarm.state(1)
        assert (state.battery_percent, state.payload, state.refills) == (100, 5, 1)
        assert state.battery_remaining == 1.0 and state.distance_m == 0.0
    with Swarm(1, autopilot="px4", speedup=10) as swarm:
        g = Gcs(swarm.endpoints[0][1])
        try:
            assert g.recv("HEARTBEAT", 5) is not None
            assert g.command(mavlink.MAV_CMD_BATTERY_RESET, 255, 100) == UNSUPPORTED
            swarm.vehicle(1).set_payload(1)
            assert g.command(mavlink.MAV_CMD_DO_GRIPPER, 1, mavlink.GRIPPER_ACTION_GRAB) == ACC
            assert swarm.state(1).payload == 5  # a grab command loads the kits
            assert not [x for x in g.texts() if x.startswith("Gripper")]
        finally:
            g.close()
