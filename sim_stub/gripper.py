"""ArduPilot's servo gripper (AP_Gripper_Servo): its state and what it says.

The gripper is a servo with five states: neutral after boot, grabbing or
releasing while the servo moves (``actuation_s``), then grabbed or released.
Each action reports itself in STATUSTEXT as ArduCopter SITL does: "Gripper
load releasing" when a release starts, "Gripper load released" once the servo
is there, and "Gripper load released" again (only) for a release asked of a
gripper already released; grabbing likewise. Survival kits are not the
gripper's business: the flight model counts them.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["ServoGripper"]


class _State(Enum):
    NEUTRAL = "neutral"
    GRABBING = "grabbing"
    GRABBED = "grabbed"
    RELEASING = "releasing"
    RELEASED = "released"


# action -> (moving state, end state, text when it starts, text once there)
_ACTIONS = {
    "release": (
        _State.RELEASING,
        _State.RELEASED,
        "Gripper load releasing",
        "Gripper load released",
    ),
    "grab": (_State.GRABBING, _State.GRABBED, "Gripper load grabbing", "Gripper load grabbed"),
}


class ServoGripper:
    """State machine of one servo gripper, in simulated time.

    Parameters
    ----------
    actuation_s : float
        Simulated seconds the servo takes to move (SERVO_ACTUATION_TIME, 0.5 s).
    """

    def __init__(self, actuation_s: float = 0.5) -> None:
        self.actuation_s = actuation_s
        self.state = _State.NEUTRAL
        self._done_at = 0.0

    def release(self, now: float) -> list[str]:
        """Open the gripper; the STATUSTEXTs this sends."""
        return self._act("release", now)

    def grab(self, now: float) -> list[str]:
        """Close the gripper; the STATUSTEXTs this sends."""
        return self._act("grab", now)

    def _act(self, action: str, now: float) -> list[str]:
        moving, end, starting, there = _ACTIONS[action]
        if self.state is moving:
            return []
        if self.state is end:
            return [there]  # already there: AP_Gripper_Servo just says so
        self.state = moving
        self._done_at = now + self.actuation_s
        return [starting]

    def update(self, now: float) -> list[str]:
        """Finish a move whose servo time is up; the STATUSTEXT that reports it."""
        for moving, end, _, there in _ACTIONS.values():
            if self.state is moving and now >= self._done_at:
                self.state = end
                return [there]
        return []
