"""The scalability sweep in parallel (prints one JSON object).

- the sweep (1000 tasks, 1..100 robots, dec, dec-plus and rnd: 39 missions, CSV and
  plot) with 1 worker and with N workers (default every core): wall times and their ratio;
- the same on a Dask LocalCluster of N single-thread worker processes on 127.0.0.1
  (the cluster's start-up timed apart);
- the whole command, ``mrta experiment scalability --out DIR`` (default workers), as a
  user runs it: target <= 10 s on this machine (2 cores); and with the paper's methods
  only (``--methods dec,rnd``, the sweep issue 15 set that target on, before issue 12
  added the dec-plus column);
- whether the three CSVs agree once the timing columns are left out.

Uses the paper's 1000-task set when present, else the generator's (seed 0). The load
average at the start is printed too: other work on the machine slows the parallel runs.
Run: python benchmarks/sweep.py [--workers N] [--repeat K]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.datasets import flood_set
from mission.experiments import scalability
from mission.sweep import TIMING_COLUMNS, default_workers

ROOT = Path(__file__).resolve().parents[1]


def _untimed(path: Path) -> list[dict[str, str]]:
    rows = list(csv.DictReader(path.open(newline="")))
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    generated = not Path(flood_set(1000, 1)).exists()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = {k: Path(tmp, k) for k in ("one", "many", "dask", "cli")}
        one = _best(lambda: scalability(out["one"], generated=generated, workers=1), args.repeat)
        many = _best(
            lambda: scalability(out["many"], generated=generated, workers=args.workers),
            args.repeat,
        )
        from distributed import LocalCluster

        t0 = time.perf_counter()
        with LocalCluster(
            n_workers=args.workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},  # its HTTP routes
        ) as cluster:
            started = time.perf_counter() - t0
            on_dask = _best(
                lambda: scalability(
                    out["dask"], generated=generated, scheduler=cluster.scheduler_address
                ),
                args.repeat,
            )
        env = dict(os.environ, PYTHONPATH=str(ROOT))

        def command_s(folder: Path, *extra: str) -> float:
            cmd = [sys.executable, "-m", "uav_bridge.cli", "experiment", "scalability"]
            cmd += ["--out", str(folder), *(["--generate"] if generated else []), *extra]
            return _best(
                lambda: subprocess.run(cmd, env=env, check=True, capture_output=True), args.repeat
            )

        command = command_s(out["cli"])
        paper_only = command_s(Path(tmp, "paper"), "--methods", "dec,rnd")
        csvs = [_untimed(out[k] / "scalability.csv") for k in ("one", "many", "dask", "cli")]
    print(
        json.dumps(
            {
                "scenario": "generated n=1000 seed=0" if generated else "FloodSim n1000 run 1",
                "missions": len(csvs[0]),
                "cores": default_workers(),
                "load_average_1min_at_start": round(load, 2),
                "workers": args.workers,
                "sweep_1_worker_s": round(one, 2),
                "sweep_n_workers_s": round(many, 2),
                "speedup_n_over_1": round(one / many, 2),
                "local_cluster_start_s": round(started, 2),
                "sweep_local_cluster_s": round(on_dask, 2),
                "speedup_local_cluster_over_1": round(one / on_dask, 2),
                "command_default_workers_s": round(command, 2),
                "command_target_s": 10.0,
                "command_paper_methods_s": round(paper_only, 2),
                "csv_identical_untimed": all(c == csvs[0] for c in csvs[1:]),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
