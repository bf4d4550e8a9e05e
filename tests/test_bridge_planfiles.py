"""QGroundControl .plan and QGC WPL 110 files, checked against pymavlink's reader."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.mission_items import MissionItem, build_mission, same_item
from uav_bridge.planfiles import (
    WPL_HEADER,
    Plan,
    PlanFileError,
    items_for_autopilot,
    read_mission_file,
    read_plan,
    read_wpl,
    write_mission_file,
    write_plan,
    write_wpl,
)

DEPOT = (47.3977419, 8.5455938)


def _mission(autopilot="px4"):
    return build_mission(
        [(47.40, 8.55), (47.3999999, 8.5500001)], autopilot=autopilot, depot=DEPOT
    ).items


def _equal(a: MissionItem, b: MissionItem) -> bool:
    def same(u, v):
        return (math.isnan(u) and math.isnan(v)) or u == v

    return all(
        same(getattr(a, f), getattr(b, f))
        if isinstance(getattr(a, f), float)
        else getattr(a, f) == getattr(b, f)
        for f in a.__dataclass_fields__
    )


def _plan_text(
    lat, *, lon="8.55", alt="20", command=16, frame=3, p1="0", home="[47.39, 8.54, 488]"
):
    # Text, not json.dumps: NaN, Infinity and 1e400 spelled as a file may have them.
    item = (
        f'{{"type": "SimpleItem", "command": {command}, "frame": {frame}, '
        f'"params": [{p1}, 0, 0, null, {lat}, {lon}, {alt}]}}'
    )
    return (
        f'{{"fileType": "Plan", "mission": {{"plannedHomePosition": {home}, "items": [{item}]}}}}'
    )


def _wpl(x, *, command="16", z="20", autocontinue="1", p1="0"):
    return f"{WPL_HEADER}\n0\t0\t3\t{command}\t{p1}\t0\t0\t0\t{x}\t8.5\t{z}\t{autocontinue}\n"


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_round_trip_is_exact(tmp_path, suffix):
    items = _mission()
    path = tmp_path / f"m{suffix}"
    write_mission_file(path, items, home=(*DEPOT, 488.0))
    back = read_mission_file(path)
    assert len(back.items) == len(items)
    assert all(_equal(a, b) for a, b in zip(items, back.items, strict=True))


item_strategy = st.builds(
    lambda seq, frame, cmd, p, lat, lon, z, ac: MissionItem(
        seq, frame, cmd, 0, ac, *p, round(lat * 1e7), round(lon * 1e7), z
    ),
    st.just(0),
    st.sampled_from([0, 3, 5, 6, 10, 11]),
    st.sampled_from([16, 21, 22, 82, 183, 211]),
    st.tuples(*[st.floats(-1e4, 1e4, width=32) | st.just(math.nan)] * 4),
    st.floats(-89.9, 89.9),
    st.floats(-179.9, 179.9),
    st.floats(-100, 5000, width=32),
    st.sampled_from([0, 1]),
)


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture], max_examples=40)
@given(raw=st.lists(item_strategy, min_size=1, max_size=8))
def test_wpl_is_read_by_pymavlink_to_the_same_items(tmp_path, raw):
    items = [replace(i, seq=k) for k, i in enumerate(raw)]
    path = tmp_path / "h.waypoints"
    write_wpl(path, items)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(items)
    for ours in items:
        theirs = MissionItem.from_message(loader.wp(ours.seq))
        assert same_item(ours, theirs, tol=0), (ours, theirs)
        assert (theirs.x, theirs.y) == (ours.x, ours.y)
    # Our reader gives the same items, float frames in their *_INT spelling.
    to_int = {0: 5, 3: 6, 10: 11}
    expected = [replace(i, frame=to_int.get(i.frame, i.frame)) for i in items]
    assert all(_equal(a, b) for a, b in zip(expected, read_wpl(path).items, strict=True))


def test_we_read_a_wpl_written_by_pymavlink(tmp_path):
    loader = mavwp.MAVWPLoader()
    for k, (lat, lon) in enumerate([(47.1, 8.1), (47.2, 8.2)]):
        loader.add(
            mavlink.MAVLink_mission_item_message(
                1, 1, k, 3, 16, 0, 1, 0, 2.0, 0, 0, lat, lon, 20.0 + k
            )
        )
    path = tmp_path / "pm.waypoints"
    loader.save(str(path))
    items = read_wpl(path).items
    assert [(i.seq, i.frame, i.x, i.y, i.z) for i in items] == [
        (0, 6, 471000000, 81000000, 20.0),
        (1, 6, 472000000, 82000000, 21.0),
    ]


def test_plan_layout_matches_qgroundcontrol(tmp_path):
    path = tmp_path / "m.plan"
    write_plan(path, _mission(), home=(*DEPOT, 488.0), autopilot="ardupilot")
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["mission"]["firmwareType"] == 3
    assert doc["mission"]["plannedHomePosition"] == [*DEPOT, 488.0]
    first = doc["mission"]["items"][0]
    assert first["type"] == "SimpleItem" and first["frame"] == 3 and first["doJumpId"] == 1
    assert first["params"][3] is None and first["params"][4] == DEPOT[0]
    plan = read_plan(path)
    assert plan.autopilot == "ardupilot" and plan.home == (*DEPOT, 488.0)


def test_items_for_ardupilot_get_the_home_item():
    plan = Plan(list(_mission()), home=(*DEPOT, 488.0))
    px4 = items_for_autopilot(plan, "px4")
    apm = items_for_autopilot(plan, "ardupilot")
    assert px4 == plan.items
    assert len(apm) == len(px4) + 1 and [i.seq for i in apm] == list(range(len(apm)))
    assert (apm[0].frame, apm[0].x, apm[0].z) == (0, 473977419, 488.0)
    assert apm[1].command == px4[0].command


def test_complex_item_refused_naming_it(tmp_path):
    path = tmp_path / "survey.plan"
    doc = {
        "fileType": "Plan",
        "mission": {"items": [{"type": "ComplexItem", "complexItemType": "survey"}]},
    }
    path.write_text(json.dumps(doc))
    with pytest.raises(
        ValueError, match=r"survey.plan: mission item 0 is a ComplexItem \(survey\)"
    ):
        read_plan(path)


@pytest.mark.parametrize(
    ("name", "text", "fragment"),
    [
        ("a.plan", "{", "not valid JSON"),
        ("b.plan", '{"fileType": "Other"}', "not a QGroundControl plan"),
        ("c.plan", '{"fileType": "Plan", "mission": {}}', "no mission.items"),
        (
            "d.plan",
            '{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16,'
            ' "frame": 3, "params": [0, 0, 0, 0, "x", 8, 10]}]}}',
            r"mission item 0, params\[4\]: expected a number",
        ),
        ("e.waypoints", "QGC WPL 100\n", "line 1: expected the header"),
        ("f.waypoints", "QGC WPL 110\n0\t1\t0\t16\n", "line 2: expected 12 fields, got 4"),
        (
            "g.waypoints",
            "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tabc\t8\t0\t1\n",
            "line 2, field x: 'abc' is not a number",
        ),
        (
            "h.waypoints",
            "QGC WPL 110\n1\t1\t0\t16\t0\t0\t0\t0\t47\t8\t0\t1\n",
            "line 2: seq 1 out of order",
        ),
        ("i.kml", "", "unknown mission file type"),
        # Values a vehicle must never be sent (issue 13): each names item and field.
        ("nan.plan", _plan_text("NaN"), r"item 0, field x \(latitude\): missing"),
        ("null.plan", _plan_text("null"), r"item 0, field x \(latitude\): missing"),
        ("inf.plan", _plan_text("Infinity"), r"item 0, params\[4\]: inf is not finite"),
        ("huge.plan", _plan_text("1e400"), r"item 0, params\[4\]: inf is not finite"),
        ("big.plan", _plan_text("1e300"), r"item 0, field x \(latitude\): 1e\+300 is outside"),
        ("lat.plan", _plan_text("214"), r"item 0, field x \(latitude\): 214 is outside"),
        ("lon.plan", _plan_text("47.4", lon="-181"), r"field y \(longitude\): -181 is outside"),
        ("alt.plan", _plan_text("47.4", alt="1e6"), r"field z \(altitude\): 1e\+06 m is outside"),
        ("cmd.plan", _plan_text("47.4", command=70000), "field command: 70000 is out of range"),
        ("cmd2.plan", _plan_text("47.4", command=9999), "field command: 9999 is no known MAV_CMD"),
        ("cmd3.plan", _plan_text("47.4", command="true"), "field command: True is not an integer"),
        ("frm.plan", _plan_text("47.4", frame=99), "field frame: 99 is no known MAV_FRAME"),
        (
            "p1.plan",
            _plan_text("47.4", p1="1e300"),
            "field param1: 1e\\+300 does not fit a float32",
        ),
        ("p2.plan", _plan_text("47.4", p1="-Infinity"), r"params\[0\]: -inf is not finite"),
        ("home.plan", _plan_text("47.4", home="[null, 8, 0]"), "plannedHomePosition: latitude nan"),
        ("deep.plan", "[" * 100000 + "]" * 100000, "nested too deeply|not a QGroundControl plan"),
        ("bin.plan", "\x00\x01PK", "line 1: binary data"),
        ("n.waypoints", _wpl("nan"), r"line 2, field x \(latitude\): missing"),
        ("i.waypoints", _wpl("inf"), "line 2, field x: 'inf' is not finite"),
        ("b.waypoints", _wpl("1e300"), r"line 2, field x \(latitude\): 1e\+300 is outside"),
        ("c.waypoints", _wpl("47", command="70000"), "line 2, field command: 70000 is out of"),
        ("d.waypoints", _wpl("47", command="16.5"), "line 2, field command: '16.5' is not an"),
        ("z.waypoints", _wpl("47", z="nan"), r"line 2, field z \(altitude\): missing"),
        ("ac.waypoints", _wpl("47", autocontinue="7"), "field autocontinue: 7 must be 0 or 1"),
        ("p.waypoints", _wpl("47", p1="3e39"), "field param1: 3e\\+39 does not fit a float32"),
    ],
)
def test_bad_files_name_file_and_place(tmp_path, name, text, fragment):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(PlanFileError, match=fragment) as info:
        read_mission_file(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_too_many_items_refused(tmp_path):
    path = tmp_path / "many.waypoints"
    row = "\t0\t3\t16\t0\t0\t0\t0\t47.4\t8.5\t20\t1\n"
    path.write_text(WPL_HEADER + "\n" + "".join(f"{k}{row}" for k in range(70000)))
    with pytest.raises(PlanFileError, match=r"line 65537: more than the 65535 items"):
        read_mission_file(path)
    item = {"type": "SimpleItem", "command": 16, "frame": 3, "params": [0] * 4 + [47.4, 8.5, 20]}
    doc = {"fileType": "Plan", "mission": {"items": [item] * 70000}}
    path = tmp_path / "many.plan"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="70000 mission items, more than the 65535"):
        read_mission_file(path)


def test_huge_file_refused_naming_the_limit(tmp_path, monkeypatch):
    path = tmp_path / "big.plan"
    path.write_text(" " * 2_000_001)
    monkeypatch.setenv("MRTA_MAX_INPUT_MB", "2")
    with pytest.raises(
        PlanFileError, match=r"2.0 MB is more than the 2 MB allowed .*MRTA_MAX_INPUT_MB"
    ):
        read_mission_file(path)


def test_not_utf8_names_line_and_column(tmp_path):
    path = tmp_path / "latin1.waypoints"
    path.write_bytes(b"QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t47.4\t8.5\t20\t1 # M\xfcller\n")
    with pytest.raises(PlanFileError, match=r"line 2, column \d+: byte 0xfc is not UTF-8"):
        read_mission_file(path)


def test_writing_refuses_what_would_not_load_back(tmp_path):
    bad = MissionItem(0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, x=2_140_000_000, y=1, z=5)
    for name in ("out.plan", "out.waypoints"):
        path = tmp_path / name
        with pytest.raises(PlanFileError, match=r"item 0 .*field x \(latitude\): 214 is outside"):
            write_mission_file(path, [bad])
        assert not path.exists()
    inf = replace(bad, x=474_000_000, z=math.inf)
    with pytest.raises(PlanFileError, match=r"field z \(altitude\): inf is not finite"):
        write_mission_file(tmp_path / "x.plan", [inf])
    yaw = replace(bad, x=474_000_000, param4=math.inf)  # sendable, not writable
    with pytest.raises(PlanFileError, match=r"item 0, field param4: inf is not finite"):
        write_mission_file(tmp_path / "x.waypoints", [yaw])


def test_missing_file_is_oserror(tmp_path):
    with pytest.raises(OSError, match="no such file"):
        read_mission_file(tmp_path / "none.plan")
