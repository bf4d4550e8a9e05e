"""Duplicate kits in the ground station's books: one task, two vehicles' deliveries.

A vehicle that went silent and came back books the kit it released meanwhile
(:mod:`uav_bridge.silent`); if the task had been re-served after its hold ran
out, a peer booked one too. The task counts once, at the earliest delivery;
every other is a duplicate, listed with the vehicle that released it and where.
"""

from __future__ import annotations

from dataclasses import replace

from mission.metrics import Stop

__all__ = ["duplicate_kits"]


def duplicate_kits(agents, delivered: dict, frame) -> tuple[list[dict], dict[int, list[Stop]]]:
    """Kits booked as delivered at a task another vehicle delivered first.

    Parameters
    ----------
    agents : sequence of Agent
        Their ``id`` and ``stops`` (:class:`~mission.metrics.Stop`).
    delivered : dict
        The ground's books: task id -> (vehicle id, mission minute) of the
        delivery that counts (the earliest).
    frame : mission.geodesy.LocalFrame
        For the latitude and longitude of where each duplicate went.

    Returns
    -------
    duplicates : list of dict
        ``task``, ``vehicle``, ``min``, ``x_km``, ``y_km``, ``lat``, ``lon``,
        ``first_vehicle``, ``first_min``; in time order.
    stops : dict
        Each agent's stops, a duplicate's marked not delivered, a conflict.
    """
    out: list[dict] = []
    stops = {}
    for a in agents:
        route = []
        for s in a.stops:
            first = delivered.get(s.task)
            if s.delivered and first is not None and (first[0], first[1]) != (a.id, s.arrive_min):
                lat, lon = frame.to_wgs84(s.x_km, s.y_km)
                out.append(
                    {
                        "task": int(s.task),
                        "vehicle": a.id,
                        "min": float(s.arrive_min),
                        "x_km": float(s.x_km),
                        "y_km": float(s.y_km),
                        "lat": float(lat),
                        "lon": float(lon),
                        "first_vehicle": int(first[0]),
                        "first_min": float(first[1]),
                    }
                )
                s = replace(s, delivered=False, conflict=True)
            route.append(s)
        stops[a.id] = route
    return sorted(out, key=lambda d: (d["min"], d["vehicle"])), stops
