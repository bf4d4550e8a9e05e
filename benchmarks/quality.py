"""On-time completion of dec, dec-plus, rnd and vrp on the flood sets and the generated shapes.

Every method flies through the same simulator (static tasks, no latency), so the
figures compare like with like. Cases:

- the paper's flood sets: n1000_run_1 at 10/20/50/100 robots, n350_run_1 at
  5/10/20, n150_run_1 at 3/5 (issue 12's sizes; the four n150 runs hold the same tasks);
- generated shapes (``mission.shapes``: flood, villages, edge, urgent), 200 victims at
  5 and 10 robots, seeds 0-6.

The ``set`` column says *tuned* for the cases dec-plus was tuned on (n1000_run_1 and
generated seeds 0-4) and *unseen* for every other.

vrp (OR-Tools, ``--vrp-time-limit`` seconds per case) is by far the costliest column,
so its result is kept per case in ``benchmarks/results/vrp_cache.json``, keyed by the
scenario's tasks, depot, fleet, robots, time limit and the planner's source; a case
whose inputs are unchanged reuses it (the table marks it ``cached``). ``--no-cache``
plans afresh.

``--routes`` adds, per method, what its routes spend: km flown per delivery, the share
of it on the legs home, and how many of the quarter of tasks with the earliest
deadlines it saved (where a centralized planner gains most on an overloaded fleet).

Prints one JSON object (every row, per-set summaries, and the versions of Python,
numpy and scipy and the commit it ran on: results move with them) and writes it with
a Markdown table to ``--out`` (default benchmarks/results/quality.{json,md}).

The defaults make the committed table again, vrp from its cache, in about a minute
(10 s per case; 65 cases planned afresh take 11 minutes). The committed 60 s table of
the flood sets: ``--vrp-time-limit 60 --cases n1000,n350,n150 --out
benchmarks/results/flood_vrp60``.

    python benchmarks/quality.py [--vrp-time-limit 10] [--quick] [--cases n1000,villages] [--routes]
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.datasets import flood_set, load_mat
from mission.domain import Fleet, Scenario
from mission.shapes import generate_shape
from mission.simulator import simulate

RESULTS = Path(__file__).resolve().parent / "results"
METHODS = ("dec", "dec-plus", "rnd", "vrp")
FLOOD = {"n1000_run_1": (10, 20, 50, 100), "n350_run_1": (5, 10, 20), "n150_run_1": (3, 5)}
SHAPE_NAMES = ("flood", "villages", "edge", "urgent")
SHAPE_SIZE = 200
SHAPE_ROBOTS = (5, 10)
TUNED_SEEDS = range(5)
UNSEEN_SEEDS = (5, 6)


def cases(quick: bool) -> list[dict]:
    """Every case as {name, set, robots, load}, in table order."""
    out: list[dict] = []
    for name, sizes in FLOOD.items():
        if quick and name != "n150_run_1":
            continue
        for m in sizes:
            tuned = "tuned" if name == "n1000_run_1" else "unseen"
            out.append({"name": name, "set": tuned, "robots": m, "load": ("mat", name)})
    seeds = (0, 5) if quick else (*TUNED_SEEDS, *UNSEEN_SEEDS)
    for shape in SHAPE_NAMES:
        for seed in seeds:
            for m in SHAPE_ROBOTS[:1] if quick else SHAPE_ROBOTS:
                out.append(
                    {
                        "name": f"{shape}_n{SHAPE_SIZE}_seed_{seed}",
                        "set": "tuned" if seed in TUNED_SEEDS else "unseen",
                        "robots": m,
                        "load": ("shape", shape, seed),
                    }
                )
    return out


def scenario(case: dict) -> Scenario:
    kind, *what = case["load"]
    if kind == "mat":
        return load_mat(what[0], fleet=Fleet(size=case["robots"]))
    shape, seed = what
    return generate_shape(shape, SHAPE_SIZE, seed, fleet=Fleet(size=case["robots"]))


def vrp_key(sc: Scenario, m: int, limit: float) -> str:
    """What a vrp result depends on: the tasks, depot, fleet, robots, time limit and the
    code that plans (the planner, the routing problem it is given and the plan made of
    its routes; not the rest of mission.centralized, whose option checks changed no
    plan and would have planned all 74 cached cases again)."""
    import mission.centralized as c
    import mission.vrp

    h = hashlib.sha256()
    for a in (sc.tasks.position, sc.tasks.deadline, sc.tasks.release, sc.depot):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(repr((sc.fleet, m, sc.horizon, sc.params, float(limit))).encode())
    h.update(inspect.getsource(mission.vrp).encode())
    for part in (c.routing_instance, c._flatten, c.VrpMethod.plan):
        h.update(inspect.getsource(part).encode())
    return h.hexdigest()[:24]


def route_stats(sc: Scenario, res) -> dict:
    """What one run's routes spend: km per delivery, the share flown on legs home, and
    the tasks saved among the quarter with the earliest deadlines (of how many)."""
    stops = [s for route in res.routes for s in route]
    delivered = max(sum(s.delivered for s in stops), 1)
    km = sum(s.km for s in stops)
    home = sum(s.km for s in stops if s.task is None)
    early = np.argsort(sc.tasks.deadline, kind="stable")[: len(sc.tasks) // 4]
    return {
        "km_per_delivery": round(km / delivered, 3),
        "home_share": round(home / km, 3) if km > 0 else 0.0,
        "early_done": int((res.done_by[early] >= 0).sum()),
        "early_of": int(early.size),
    }


def run_case(case: dict, limit: float, cache: dict, use_cache: bool, routes: bool = False) -> dict:
    sc = scenario(case)
    m = case["robots"]
    row = {k: case[k] for k in ("name", "set", "robots")}
    row["tasks"] = len(sc.tasks)
    for method in METHODS:
        t0 = time.perf_counter()
        if method == "vrp":
            key = vrp_key(sc, m, limit)
            hit = cache.get(key) if use_cache else None
            # a cached plan without route figures is planned again when they are asked for
            if hit is not None and not (routes and "routes" not in hit):
                row["vrp"], row["vrp_cached"] = hit["completion"], True
                if routes:
                    row["vrp_routes"] = hit["routes"]
                continue
            from mission.centralized import VrpMethod

            res = simulate(sc, VrpMethod(time_limit=limit), robots=m)
            stats = route_stats(sc, res)  # kept with the plan, for a later --routes
            cache[key] = {
                "case": f"{case['name']}@{m}",
                "completion": res.completion_rate,
                "routes": stats,
            }
            row["vrp"], row["vrp_cached"] = res.completion_rate, False
        else:
            res = simulate(sc, method, robots=m, seed=0)
            row[method] = res.completion_rate
            stats = route_stats(sc, res) if routes else None
        if routes:
            row[f"{method}_routes"] = stats
        row[f"{method}_s"] = round(time.perf_counter() - t0, 2)
    row["plus_minus_dec"] = row["dec-plus"] - row["dec"]
    row["plus_over_vrp"] = row["dec-plus"] / row["vrp"] if row["vrp"] > 0 else None
    return row


def summary(rows: list[dict]) -> dict:
    out = {}
    for s in ("tuned", "unseen"):
        sel = [r for r in rows if r["set"] == s]
        if not sel:
            continue
        out[s] = {
            "cases": len(sel),
            **{m: round(float(np.mean([r[m] for r in sel])), 4) for m in METHODS},
            "plus_below_dec": sum(r["plus_minus_dec"] < -1e-12 for r in sel),
            "plus_below_95pct_vrp": sum(r["dec-plus"] < 0.95 * r["vrp"] - 1e-12 for r in sel),
        }
    return out


def markdown(rows: list[dict], meta: dict) -> str:
    lines = [
        f"On-time completion, static, same simulator; vrp: OR-Tools {meta['vrp_time_limit_s']:g} s "
        f"per case (`cached`: reused from {meta['vrp_cache']}, same inputs).",
        "",
        "| case | set | tasks | robots | dec | dec-plus | rnd | vrp | plus − dec | plus / vrp |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        vrp = f"{r['vrp']:.3f}" + (" (cached)" if r["vrp_cached"] else "")
        ratio = "-" if r["plus_over_vrp"] is None else f"{r['plus_over_vrp']:.3f}"
        lines.append(
            f"| {r['name']} | {r['set']} | {r['tasks']} | {r['robots']} | {r['dec']:.3f} | "
            f"{r['dec-plus']:.3f} | {r['rnd']:.3f} | {vrp} | {r['plus_minus_dec']:+.3f} | "
            f"{ratio} |"
        )
    lines += ["", "| set | cases | dec | dec-plus | rnd | vrp | plus < dec | plus < 95 % vrp |"]
    lines.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for s, v in meta["summary"].items():
        lines.append(
            f"| {s} | {v['cases']} | {v['dec']:.3f} | {v['dec-plus']:.3f} | {v['rnd']:.3f} | "
            f"{v['vrp']:.3f} | {v['plus_below_dec']} | {v['plus_below_95pct_vrp']} |"
        )
    if any("dec_routes" in r for r in rows):
        lines += [
            "",
            "Routes, per method: km per delivery / share of the km flown home / tasks saved "
            "of the quarter with the earliest deadlines.",
            "",
            "| case | robots | " + " | ".join(METHODS) + " |",
            "| --- | ---: |" + " --- |" * len(METHODS),
        ]
        for r in rows:
            cells = []
            for m in METHODS:
                st = r.get(f"{m}_routes")
                cells.append(
                    "-"
                    if st is None
                    else f"{st['km_per_delivery']:.2f} / {st['home_share']:.2f} / "
                    f"{st['early_done']} of {st['early_of']}"
                )
            lines.append(f"| {r['name']} | {r['robots']} | " + " | ".join(cells) + " |")
    lines += ["", f"Ran on {meta['commit']}, {meta['versions']}."]
    return "\n".join(lines) + "\n"


def versions() -> str:
    """Python, numpy and scipy: with the same code, dec saved 0.625 of one case here against
    0.710 in a table made on 20 December, so a table names what it ran with."""
    import scipy

    return f"Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}"


def commit() -> str:
    """The commit the benchmark ran on, with ``+changes`` when allocator/ or mission/
    (the code that makes the figures) differ from it."""
    root = RESULTS.parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "allocator", "mission"],
            cwd=root,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except OSError:
        return "an unknown commit"
    if not head:
        return "an unknown commit"
    return f"commit {head}" + (" +changes in allocator/ or mission/" if dirty else "")


def _shown(path: Path) -> str:
    """`path` relative to the repository when it is inside it."""
    try:
        return str(path.resolve().relative_to(RESULTS.parents[1]))
    except ValueError:
        return str(path)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: it must be positive")
    return v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--vrp-time-limit",
        type=_positive,
        default=10.0,
        metavar="S",
        help="seconds of OR-Tools search per case (default: 10, the committed table's)",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="n150 and seeds 0 and 5 of each shape at 5 robots only",
    )
    ap.add_argument(
        "--cases",
        default="",
        help="comma-separated substrings; only cases whose name has one (default: all)",
    )
    ap.add_argument("--no-cache", action="store_true", help="plan every vrp case afresh")
    ap.add_argument(
        "--routes",
        action="store_true",
        help="also each method's km per delivery, share flown home and early-deadline tasks saved",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=RESULTS,
        help="folder of quality.json, quality.md and vrp_cache.json (default: benchmarks/results)",
    )
    args = ap.parse_args(argv)
    if not flood_set(1000, 1).exists():
        print(
            f"benchmarks/quality.py: error: data set not found: {flood_set(1000, 1)}",
            file=sys.stderr,
        )
        return 2
    todo = cases(args.quick)
    if args.cases:
        keys = [k.strip() for k in args.cases.split(",") if k.strip()]
        todo = [c for c in todo if any(k in c["name"] for k in keys)]
        if not todo:
            print(
                f"benchmarks/quality.py: error: --cases {args.cases!r} matches no case",
                file=sys.stderr,
            )
            return 2
    args.out.mkdir(parents=True, exist_ok=True)
    cache_path = args.out / "vrp_cache.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    rows = []
    for case in todo:
        rows.append(run_case(case, args.vrp_time_limit, cache, not args.no_cache, args.routes))
        cache_path.write_text(json.dumps(cache, indent=1, sort_keys=True))
        r = rows[-1]
        print(
            f"{r['name']}@{r['robots']}: dec {r['dec']:.3f} dec-plus {r['dec-plus']:.3f} "
            f"rnd {r['rnd']:.3f} vrp {r['vrp']:.3f}",
            file=sys.stderr,
            flush=True,
        )
    meta = {
        "vrp_time_limit_s": args.vrp_time_limit,
        "vrp_cache": _shown(cache_path),
        "commit": commit(),
        "versions": versions(),
        "summary": summary(rows),
    }
    result = {**meta, "rows": rows}
    (args.out / "quality.json").write_text(json.dumps(result, indent=1))
    (args.out / "quality.md").write_text(markdown(rows, meta))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
