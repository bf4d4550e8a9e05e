"""How an agent plans and flies (:class:`AgentConfig`) and the mission clock it reads."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from allocator import IncentiveParams
from mission.domain import HORIZON_MIN, PAYLOAD, SPEED_KM_PER_MIN
from uav_bridge.mission_items import FlightProfile
from uav_bridge.silent import SILENT_MARGIN_MIN
from uav_bridge.turnaround import SWAP_MODES

__all__ = ["ARM_RETRY_S", "UPLOAD_RETRY_S", "UPLOAD_TRIES", "AgentConfig", "MissionClock"]

ARM_RETRY_S = 5.0
#: Wall seconds before a vehicle on the ground whose take-over failed on the link
#: (:func:`uav_bridge.takeover.transient`) is decided for again, and how many
#: take-overs in a row may fail so before it is retired.
UPLOAD_RETRY_S = 2.0
UPLOAD_TRIES = 3


class MissionClock:
    """Mission minutes since the start, running `speedup` times faster than the wall clock
    (1 for real vehicles; the stub's speedup when it runs faster)."""

    def __init__(self, speedup: float = 1.0, start: float | None = None) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.speedup = float(speedup)
        self.start = time.monotonic() if start is None else start

    def now_min(self) -> float:
        return (time.monotonic() - self.start) * self.speedup / 60.0

    def wall_s(self, minutes: float) -> float:
        """Wall-clock seconds that `minutes` of mission time take."""
        return minutes * 60.0 / self.speedup


@dataclass(frozen=True)
class AgentConfig:
    """How an agent plans and flies.

    Parameters
    ----------
    speed_km_min : float
        Cruise speed used for planning (40 km/h).
    capacity : int
        Kits after a refill, Q.
    params : IncentiveParams
        Eq. (1) parameters (epsilon, alpha, service time).
    horizon_min : float
        End of the mission; deadlines are capped there.
    turnaround_min : float
        Mission minutes on the ground at the depot before the battery is swapped
        and the payload counts as refilled.
    method : str
        ``"dec"`` (Dec-MRTA) or another decentralized method of :mod:`mission.methods`.
    profile : FlightProfile
        Altitudes of the missions.
    depot_radius_km : float
        Landed within this distance of the depot counts as home.
    beat_s : float
        Wall seconds between re-publications of an unchanged state.
    peer_timeout_s : float
        A peer not heard from for this long counts as lost.
    confirm_by_progress : bool
        Also accept MISSION_CURRENT moving past the release item (lossy links).
    seed : int
        Seed of the method's random choices.
    lead_min : float
        Mission minutes before reaching its task at which an agent decides its
        next one (0: at the release, as the paper's robots on arrival), plus
        the time its slowest recent upload took, so that the next mission is on
        board that long before the release.
    start_grace_s : float
        Wall seconds a vehicle with a mission may sit on the ground at the
        depot (a start from the ground takes off sooner); after that its mission
        did not take off, its tasks go back and it counts as home.
    battery_swap : {"command", "wait", "confirm"}
        How the battery comes back at the depot (:mod:`uav_bridge.turnaround`).
    swap_confirmed : callable, optional
        With ``"confirm"``: ``swap_confirmed(vehicle_id)`` is True once the operator
        confirmed the swap (:class:`~uav_bridge.turnaround.OperatorConfirmations`).
    silent_margin_min : float
        Mission minutes a silent vehicle keeps its claims after its expected
        arrival at the victim (:mod:`uav_bridge.silent`).
    """

    speed_km_min: float = SPEED_KM_PER_MIN
    capacity: int = PAYLOAD
    params: IncentiveParams = field(default_factory=lambda: IncentiveParams(alpha=HORIZON_MIN))
    horizon_min: float = HORIZON_MIN
    turnaround_min: float = 0.0
    method: str = "dec"
    profile: FlightProfile = field(default_factory=FlightProfile)
    depot_radius_km: float = 0.06
    beat_s: float = 1.0
    peer_timeout_s: float = 5.0
    confirm_by_progress: bool = True
    seed: int = 0
    lead_min: float = 0.0
    start_grace_s: float = 5.0
    battery_swap: str = "command"
    swap_confirmed: Callable[[int], bool] | None = None
    #: a :class:`uav_bridge.journal.Journal` the agent records its missions and releases in
    journal: object | None = None
    silent_margin_min: float = SILENT_MARGIN_MIN

    def __post_init__(self) -> None:
        if self.battery_swap not in SWAP_MODES:
            raise ValueError(f"battery_swap must be one of {SWAP_MODES}, got {self.battery_swap!r}")
        if not (math.isfinite(self.silent_margin_min) and self.silent_margin_min >= 0):
            raise ValueError(
                f"silent_margin_min must be a number of minutes >= 0, got {self.silent_margin_min}"
            )
        if not (math.isfinite(self.lead_min) and self.lead_min >= 0):
            raise ValueError(f"lead_min must be a number of minutes >= 0, got {self.lead_min}")
