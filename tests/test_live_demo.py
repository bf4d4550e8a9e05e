"""`mrta demo` end to end on stub vehicles: parity with `mrta simulate`, and faults.

Small scenarios (20 tasks, 3 vehicles) at high speedup keep each run to a few
seconds; assertions are about outcomes, never about wall-clock speed.
"""

from __future__ import annotations

import json
import re

import pytest

from mission.generator import generate
from mission.simulator import simulate
from uav_bridge.cli import main
from uav_bridge.demo import DemoOptions, run_demo

SMALL = dict(vehicles=3, tasks=20, seed=0, speedup=500, timeout_s=120, lost_timeout_s=2.0)


def _every_task_settled(d: dict) -> None:
    # Done counts the ground's books; the routes are the agents' own stops.
    delivered = [s["task"] for route in d["routes"] for s in route if s["delivered"]]
    assert len(delivered) == len(set(delivered)) == d["tasks_done"]
    why = "\n".join(e for v in d["live"]["vehicles"] for e in v["events"][-12:])
    assert d["tasks_open"] == 0, why
    assert d["live"]["ended"] == "complete", why
    assert d["live"]["errors"] == []
    # A vehicle left holding somewhere (a lost start taken as made) lands there empty.
    stranded = [e for v in d["live"]["vehicles"] for e in v["events"] if "landed away" in e]
    assert stranded == [], stranded


def test_demo_matches_simulate_on_the_same_scenario(capsys, tmp_path):
    args = ["--seed", "0", "--json"]
    assert main(["simulate", "--generate", "20", "--robots", "3", *args, "--no-routes"]) == 0
    sim = json.loads(capsys.readouterr().out)
    png = tmp_path / "routes.png"
    code = main(
        [
            "demo",
            "--vehicles",
            "3",
            "--tasks",
            "20",
            "--speedup",
            "500",
            *args,
            "--quiet",
            "--map",
            str(png),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    demo = json.loads(out)
    assert set(sim) - {"wall_time_s"} <= set(demo)  # the same keys (and more: "live")
    assert demo["scenario"] == sim["scenario"] and demo["tasks_total"] == sim["tasks_total"]
    assert abs(demo["completion_rate"] - sim["completion_rate"]) <= 0.05
    assert sim["conflicts"] == 0 and demo["conflicts"] == 0
    _every_task_settled(demo)
    delivered = [s["task"] for route in demo["routes"] for s in route if s["delivered"]]
    assert len(delivered) == len(set(delivered)) == demo["tasks_done"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The lead time flown (the demo's 1 minute) is the one in the JSON and the table.
    assert demo["lead_time_min"] == demo["live"]["lead_min"] == 1.0 and sim["lead_time_min"] == 0
    # Robots numbered as the vehicles are, from 1, in both.
    assert demo["robot_ids"] == sim["robot_ids"] == [1, 2, 3]
    assert demo["stopped_min"] is None


def test_dropped_vehicle_hands_its_task_to_another():
    # Silenced at minute 8, most often on its way to its second victim. At this speedup
    # a loaded machine stretches the step to a next mission (decide, divert, upload,
    # start) over minutes of the mission: two loaded runs found the vehicle there at its
    # silence, at minute 5 and at minute 8, with no hold (nothing flying on). The hold
    # itself is test_live_silent's, whose trigger is the vehicle's position.
    r = run_demo(DemoOptions(**SMALL, drop={1: 8.0}))
    d = r.to_dict()
    _every_task_settled(d)
    assert d["live"]["lost"] == [1]
    events = " ".join(d["live"]["vehicles"][0]["events"])
    held = re.search(r"lost \(no heartbeat\)[^;]*; holds task (\d+) until ([\d.]+) min", events)
    if held:
        # On its way: its task is held until its expected arrival plus the margin
        # (it may still be flying there), then handed back and re-served.
        tid, until = int(held.group(1)), float(held.group(2))
        assert re.search(rf"task {tid} handed back: no word by", events), events
    else:
        # Between missions, or in a take-over whose divert had stopped the old one:
        # nothing flies on, so its task went back at once.
        lost = r"([\d.]+) min +vehicle 1: lost \(no heartbeat\)[^;]*; task (\d+) handed back"
        back = re.search(lost, events)
        assert back, events
        tid, until = int(back.group(2)), float(back.group(1))
    ids = [int(i) for i in generate(20, 0).tasks.ids]
    k = ids.index(tid)
    assert r.result.done_by[k] in (1, 2)  # rows of vehicles 2 and 3, not the lost one
    assert r.result.done_time[k] > until
    assert d["live"]["returned"] == []
    # Nothing lost: the two others do what two robots do in simulation, or better.
    two = simulate(generate(20, 0), "dec", robots=2)
    assert d["completion_rate"] >= two.completion_rate - 0.05


def test_demo_silences_are_checked_before_the_stubs_start():
    with pytest.raises(ValueError, match="vehicle 2 comes back but was never dropped"):
        run_demo(DemoOptions(**SMALL, returns={2: 10.0}))
    with pytest.raises(ValueError, match=r"vehicle 1 must come back after its drop \(minute 5\)"):
        run_demo(DemoOptions(**SMALL, drop={1: 5.0}, returns={1: 3.0}))


def test_packet_loss_20_percent_mission_completes():
    # Heartbeats come at 1 Hz: at 20 % loss, 5 s of silence happens by chance in
    # about one run in 40 (0.2^5 per second, 3 vehicles, ~25 s), 10 s never.
    r = run_demo(DemoOptions(**{**SMALL, "tasks": 12, "lost_timeout_s": 10.0}, loss=0.2))
    d = r.to_dict()
    _every_task_settled(d)
    assert d["live"]["lost"] == []
    assert d["completion_rate"] >= 0.8
    confirmed = d["live"]["confirmed"]
    assert sum(confirmed.values()) >= d["tasks_done"]
    # The stubs' kits against the books: each task booked done had its kit fall
    # over the victim, and no first kit over a victim is missing from the books.
    kits = d["live"]["stub_kits"]
    assert kits["booked"] == d["tasks_done"]
    assert kits["unbooked"] == [] and kits["off_target"] == 0
    assert kits["late"] == len(d["live"]["late_releases"])
    parts = kits["booked"] + kits["late"] + kits["wasted"] + kits["off_target"]
    assert kits["released"] == parts


def test_strict_confirmation_counts_only_item_reached_reports(capsys):
    # --confirm reached: every delivery rests on a MISSION_ITEM_REACHED, even with loss
    args = ["demo", "--vehicles", "3", "--tasks", "12", "--speedup", "500", "--loss", "0.1"]
    assert main([*args, "--confirm", "reached", "--json", "--quiet", "--no-map"]) == 0
    d = json.loads(capsys.readouterr().out)
    _every_task_settled(d)
    confirmed = d["live"]["confirmed"]
    assert confirmed["progress"] == 0
    assert confirmed["item_reached"] + confirmed["later_item"] >= d["tasks_done"] > 0


def test_vehicle_refusing_uploads_is_reported_and_others_fly_its_tasks():
    r = run_demo(DemoOptions(**SMALL, refuse=(2,)))
    d = r.to_dict()
    _every_task_settled(d)
    assert any("vehicle 2" in text and "DENIED" in text for text in d["live"]["rejected"])
    by = {v["vehicle"]: v for v in d["live"]["vehicles"]}
    assert by[2]["state"] == "retired" and by[2]["delivered"] == 0
    assert by[1]["delivered"] + by[3]["delivered"] == d["tasks_done"]
    two = simulate(generate(20, 0), "dec", robots=2)
    assert d["completion_rate"] >= two.completion_rate - 0.05


def test_dec_plus_flies_live_as_it_simulates(capsys):
    # dec-plus was a simulator method only: `run`, `demo` and `agent` refused it.
    args = ["--seed", "1", "--json", "--method", "dec-plus"]
    assert main(["simulate", "--generate", "10", "--robots", "2", *args, "--no-routes"]) == 0
    sim = json.loads(capsys.readouterr().out)
    code = main(["demo", "--vehicles", "2", "--tasks", "10", "--speedup", "500", *args, "--quiet"])
    demo = json.loads(capsys.readouterr().out)
    assert code == 0 and demo["method"] == sim["method"] == "dec-plus"
    assert abs(demo["tasks_done"] - sim["tasks_done"]) <= 1  # of 10
    _every_task_settled(demo)
