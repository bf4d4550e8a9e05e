"""How a simulation's run time grows with tasks x decisions (issue 15, part 2).

Generated flood scenarios (``mission.generator.generate``, seed 0), Dec-MRTA, no
latency. Three series, each at one robot count, so that the per-decision cost of
the robots' rows is fixed within a series:

- 10 robots, 1000 to 100,000 tasks, the paper's 300-minute horizon;
- 100 robots, 1000 to 10,000 tasks, a 30-minute horizon;
- with ``--with-1000``, 1000 robots and 1000 tasks in a 12-minute horizon: idle
  robots at the depot decide again on every claim they hear of, so decisions grow
  with the robots squared (29,564 of them; 144 s on one run, over 8 minutes on a
  loaded machine), which is why it is not in the default run.

For every case: wall time, decisions, tasks x decisions, nanoseconds per task x
decision; per series and over all cases, the least-squares slope of log(time)
against log(tasks x decisions), and against log(robots x tasks x decisions), the
entries of Eq. (1) computed. Every case is first checked against the memory limit
that ``mrta simulate`` applies (``mission.size_limits``); a refused case is
reported with the message, not run. Prints one JSON object and writes the table
(Markdown) and a log-log plot (PNG) to ``--out``.

    python benchmarks/growth.py [--quick] [--out benchmarks/results/growth]

The default run takes about 3 minutes on one core, ``--quick`` about 30 s.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.generator import generate
from mission.simulator import simulate
from mission.size_limits import check_scenario_size

# (robots, horizon minutes, task counts)
SERIES = (
    (10, 300.0, (1000, 3000, 10_000, 30_000, 100_000)),
    (100, 30.0, (1000, 3000, 10_000)),
)
THOUSAND = ((1000, 12.0, (1000,)),)
QUICK = ((10, 300.0, (1000, 3000, 10_000)), (100, 30.0, (1000, 3000)))


def slope(x: list[float], y: list[float]) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than 2 points)."""
    if len(x) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def run(series) -> list[dict]:
    rows = []
    for robots, horizon, sizes in series:
        for n in sizes:
            row = {"robots": robots, "tasks": n, "horizon_min": horizon}
            try:
                check_scenario_size(n, robots)
            except ValueError as exc:
                rows.append(row | {"refused": str(exc)})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
                continue
            sc = generate(n, 0, horizon=horizon)
            t0 = time.perf_counter()
            res = simulate(sc, "dec", robots=robots)
            wall = time.perf_counter() - t0
            work = n * res.decisions
            row |= {
                "wall_s": round(wall, 3),
                "decisions": res.decisions,
                "tasks_done": res.tasks_done,
                "tasks_x_decisions": work,
                "ns_per_task_decision": round(wall / work * 1e9, 1),
            }
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    return rows


def fits(rows: list[dict]) -> dict:
    ok = [r for r in rows if "wall_s" in r]
    out: dict = {"per_robots": {}}
    for m in sorted({r["robots"] for r in ok}):
        s = [r for r in ok if r["robots"] == m]
        out["per_robots"][str(m)] = slope(
            [r["tasks_x_decisions"] for r in s], [r["wall_s"] for r in s]
        )
    out["all_vs_tasks_x_decisions"] = slope(
        [r["tasks_x_decisions"] for r in ok], [r["wall_s"] for r in ok]
    )
    out["all_vs_robots_x_tasks_x_decisions"] = slope(
        [r["robots"] * r["tasks_x_decisions"] for r in ok], [r["wall_s"] for r in ok]
    )
    return out


def table(rows: list[dict], fit: dict) -> str:
    lines = [
        "| robots | tasks | horizon min | decisions | tasks x decisions | wall s"
        " | ns / (task x decision) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "wall_s" not in r:
            lines.append(
                f"| {r['robots']} | {r['tasks']} | {r['horizon_min']:g} "
                f"| refused: {r['refused']} ||||"
            )
            continue
        lines.append(
            f"| {r['robots']} | {r['tasks']} | {r['horizon_min']:g} | {r['decisions']} | "
            f"{r['tasks_x_decisions']:.3g} | {r['wall_s']:.2f} | {r['ns_per_task_decision']:.0f} |"
        )
    lines.append("")
    for m, s in fit["per_robots"].items():
        lines.append(
            f"- slope of log(wall) on log(tasks x decisions), {m} robots: "
            f"{s if s is None else round(s, 3)}"
        )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    ok = [r for r in rows if "wall_s" in r]
    for m in sorted({r["robots"] for r in ok}):
        s = [r for r in ok if r["robots"] == m]
        ax.loglog(
            [r["tasks_x_decisions"] for r in s], [r["wall_s"] for r in s], "o-", label=f"{m} robots"
        )
    xs = np.array(
        [min(r["tasks_x_decisions"] for r in ok), max(r["tasks_x_decisions"] for r in ok)]
    )
    ref = ok[0]
    ax.loglog(xs, ref["wall_s"] * xs / ref["tasks_x_decisions"], "k:", label="slope 1")
    ax.set_xlabel("tasks x decisions")
    ax.set_ylabel("simulation wall time, s")
    ax.set_title("Dec-MRTA simulation cost (generated scenarios, seed 0)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 30 s grid (default: the full grid)")
    ap.add_argument(
        "--with-1000", action="store_true", help="add the 1000-robot case (default: without)"
    )
    ap.add_argument(
        "--out",
        default=str(Path(__file__).resolve().parent / "results" / "growth"),
        help="stem of the .json, .md and .png written (default: benchmarks/results/growth)",
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = run((QUICK if args.quick else SERIES) + (THOUSAND if args.with_1000 else ()))
    fit = fits(rows)
    result = {"cases": rows, "slopes": fit, "total_wall_s": round(time.perf_counter() - t0, 1)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    out.with_suffix(".md").write_text(table(rows, fit))
    plot(rows, out.with_suffix(".png"))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
