"""Live progress of ``mrta run`` / ``mrta demo`` on stderr, and the map of the routes flown.

:class:`ProgressTable` redraws a table per vehicle (state, battery, range,
payload, current task and the next one on board, tasks delivered) and the task counts in place on a
terminal; on a pipe or a log it prints one line per update instead. A vehicle
lost or back is a line of its own at the time it happens, kept above the table.
:func:`plot_routes` draws the tracks the vehicles reported (GLOBAL_POSITION_INT)
over the tasks, done / expired / open, into a PNG (matplotlib, Agg backend),
each vehicle named in the legend, and where a vehicle went silent and came back.
"""

from __future__ import annotations

import sys
from typing import TextIO

__all__ = ["LEGEND_VEHICLES", "ProgressTable", "plot_routes", "route_map"]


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


#: Vehicles named one by one in the map's legend; more share one entry.
LEGEND_VEHICLES = 40


def plot_routes(live_result, path, *, title: str | None = None) -> None:
    """Write a PNG map (km, depot-centred frame) of the tracks flown and the tasks
    (:func:`route_map`)."""
    import matplotlib.pyplot as plt

    fig = route_map(live_result, title=title)
    fig.savefig(path)
    plt.close(fig)


def route_map(live_result, *, title: str | None = None):
    """The map of :func:`plot_routes` as a matplotlib Figure (Agg backend).

    Every vehicle has its own colour and, up to :data:`LEGEND_VEHICLES`, its own
    legend entry (in columns); a vehicle that went silent is marked where it was
    last heard (x) and, if it came back, where it was heard again (+).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    r = live_result
    fig, ax = plt.subplots(figsize=(10, 6.5), dpi=110)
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
    tracks = sorted(r.tracks.items())
    # tab20 up to 20 vehicles; beyond, evenly spaced hues, so no two share a colour.
    cmap = plt.get_cmap("tab20" if len(tracks) <= 20 else "turbo")
    colours = {
        vid: cmap(k % 20 if len(tracks) <= 20 else k / max(1, len(tracks) - 1))
        for k, (vid, _) in enumerate(tracks)
    }
    named = len(tracks) <= LEGEND_VEHICLES
    for k, (vid, track) in enumerate(tracks):
        if len(track) < 2:
            continue
        pts = np.asarray(track)
        label = f"vehicle {vid}" if named else (f"vehicles ({len(tracks)})" if k == 0 else None)
        ax.plot(pts[:, 1], pts[:, 2], lw=1.0, alpha=0.8, color=colours[vid], label=label)
    for spell in r.live.get("silences", []):
        vid, track = spell["vehicle"], np.asarray(r.tracks.get(spell["vehicle"], []))
        if not len(track):
            continue
        before = track[track[:, 0] <= spell["lost_min"]]
        at = before[-1] if len(before) else track[0]
        ax.scatter(
            [at[1]], [at[2]], marker="X", s=120, c=[colours.get(vid, "black")],
            edgecolors="black", zorder=5,
            label=f"vehicle {vid} lost at {spell['lost_min']:.1f} min",
        )  # fmt: skip
        if spell["back_min"] is not None:
            after = track[track[:, 0] >= spell["back_min"]]
            if len(after):
                ax.scatter(
                    [after[0][1]], [after[0][2]], marker="P", s=120,
                    c=[colours.get(vid, "black")], edgecolors="black", zorder=5,
                    label=f"vehicle {vid} back at {spell['back_min']:.1f} min",
                )  # fmt: skip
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
    entries = len(ax.get_legend_handles_labels()[1])
    ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=7 if entries > 20 else 8,
        ncol=1 + (entries - 1) // 22,
    )
    fig.tight_layout()
    return fig
