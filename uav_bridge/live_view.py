"""Live progress of ``mrta run`` / ``mrta demo`` on stderr, and the map of the routes flown.

:class:`ProgressTable` redraws a table per vehicle (state, battery, range,
payload, current task and the next one on board, tasks delivered) and the task counts in place on a
terminal; on a pipe or a log it prints one line per update instead. A vehicle
lost or back is a line of its own at the time it happens, kept above the table.
:func:`plot_routes` draws the tracks the vehicles reported (GLOBAL_POSITION_INT)
over the tasks, done / expired / open, into a PNG (matplotlib, Agg backend).
"""

from __future__ import annotations

import sys
from typing import TextIO

__all__ = ["ProgressTable", "plot_routes"]


class ProgressTable:
    """Callable progress sink for :class:`uav_bridge.live.LiveOptions`."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._lines = 0

    def __call__(self, snap: dict) -> None:
        t = snap["tasks"]
        head = (
            f"mission {snap['mission_min']:6.1f} min   tasks done {t['done']}, "
            f"open {t['open']}, expired {t['expired']}"
        )
        news = snap.get("news", [])
        if not self.tty:
            self.stream.write("".join(f"{n}\n" for n in news) + head + "\n")
            self.stream.flush()
            return
        lines = [
            head,
            f"{'vehicle':>7}  {'state':<9} {'battery':>7} {'range':>8} "
            f"{'kits':>4} {'task':>9} {'done':>4}",
        ]
        for r in snap["vehicles"]:
            bat = "-" if r["battery"] is None else f"{100 * r['battery']:.0f} %"
            rng = "-" if r["range_km"] is None else f"{r['range_km']:.1f} km"
            task = "-" if r["task"] is None else str(r["task"])
            if r.get("next_task") is not None:
                task += f">{r['next_task']}"
            lines.append(
                f"{r['vehicle']:>7}  {r['state']:<9} {bat:>7} {rng:>8} {r['payload']:>4} "
                f"{task:>9} {r['delivered']:>4}"
            )
        up = f"\x1b[{self._lines}F" if self._lines else ""
        # News (a vehicle lost or back) stays on the screen above the table.
        self.stream.write(up + "".join(f"\x1b[2K{line}\n" for line in [*news, *lines]))
        self.stream.flush()
        self._lines = len(lines)


def plot_routes(live_result, path, *, title: str | None = None) -> None:
    """Write a PNG map (km, depot-centred frame) of the tracks flown and the tasks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    r = live_result
    fig, ax = plt.subplots(figsize=(9, 6.5), dpi=110)
    xy = np.asarray(r.task_xy)
    status = np.asarray(r.task_status)
    styles = {"done": ("tab:green", "o"), "expired": ("tab:red", "x"), "open": ("tab:gray", "s")}
    for name, (colour, marker) in styles.items():
        sel = status == name
        if sel.any():
            ax.scatter(
                xy[sel, 0],
                xy[sel, 1],
                c=colour,
                marker=marker,
                s=22,
                label=f"task {name} ({int(sel.sum())})",
                zorder=3,
            )
    cmap = plt.get_cmap("tab20")
    for k, (vid, track) in enumerate(sorted(r.tracks.items())):
        if len(track) < 2:
            continue
        pts = np.asarray(track)
        ax.plot(
            pts[:, 1],
            pts[:, 2],
            lw=1.0,
            alpha=0.8,
            color=cmap(k % 20),
            label=f"vehicle {vid}" if len(r.tracks) <= 12 else None,
        )
    ax.scatter(
        [r.depot_km[0]], [r.depot_km[1]], marker="*", s=220, c="black", label="depot", zorder=4
    )
    res = r.result
    ax.set_title(
        title
        or f"{res.scenario}: {res.tasks_done}/{res.tasks_total} delivered, "
        f"{res.total_distance_km:.0f} km flown"
    )
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
