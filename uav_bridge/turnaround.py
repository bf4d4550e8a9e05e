"""Depot turn-around: a landed vehicle gets a charged battery and a full load of kits.

How the battery comes back depends on what the vehicle is:

- ``command`` (SITL and the stub; the default): MAV_CMD_BATTERY_RESET to 100 %
  on every battery, checked in the next battery report. ArduCopter SITL's
  simulated battery drains with flight (about 100 % -> 56 % in four simulated
  minutes) and never recharges by itself; BATTERY_RESET is its battery swap.
  A vehicle that refuses the command is treated as ``wait``.
- ``wait`` (a real vehicle whose battery is swapped by hand, or a monitor that
  sees the new pack): nothing is sent; after the turn-around time the battery
  the vehicle reports is what it flies with.
- ``confirm`` (a real vehicle and a ground crew): as ``wait``, but the vehicle
  waits on the ground until the operator confirms the swap
  (:class:`OperatorConfirmations`: its id, or ``all``, typed on standard input).

In both cases the range the allocator plans with, ``l^r``, is the one the
reported battery gives (:class:`~uav_bridge.battery.RangeModel`), so a vehicle
that is not full still flies the tasks its range allows: no vehicle waits for a
full battery. The gripper is closed again (DO_GRIPPER grab) for the new kits;
a vehicle without a gripper may refuse that, which is fine.
"""

from __future__ import annotations

import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["SWAP_MODES", "OperatorConfirmations", "turn_around"]

SWAP_MODES = ("command", "wait", "confirm")

#: Wall seconds to wait for the battery report that follows a BATTERY_RESET.
REPORT_TIMEOUT_S = 3.0


def turn_around(vehicle, mode: str = "command") -> str:
    """Swap the battery and load kits on a vehicle landed at the depot.

    Parameters
    ----------
    vehicle : uav_bridge.Vehicle
    mode : {"command", "wait", "confirm"}
        See the module docs (``confirm``: the operator has confirmed; nothing is sent).

    Returns
    -------
    str
        What happened, for the event log (e.g. ``"battery 56% -> 100%"``).
    """
    from uav_bridge.command_ack import CommandError, result_name
    from uav_bridge.vehicle import VehicleError

    if mode not in SWAP_MODES:
        raise ValueError(f"battery swap mode must be one of {SWAP_MODES}, got {mode!r}")
    before = vehicle.telemetry.battery_fraction
    note = ""
    if mode == "command":
        try:
            vehicle.reset_battery(100.0)
        except VehicleError as exc:
            why = result_name(exc.result) if isinstance(exc, CommandError) else "no answer"
            note = f" (BATTERY_RESET not taken: {why}; flying with the battery reported)"
        else:
            deadline = time.monotonic() + REPORT_TIMEOUT_S
            while time.monotonic() < deadline:
                now = vehicle.telemetry.battery_fraction
                if now is not None and now >= 0.99:
                    break
                time.sleep(0.05)
            else:
                note = " (BATTERY_RESET accepted, but the battery report did not show it)"
    try:
        vehicle.gripper(mavlink.GRIPPER_ACTION_GRAB)
    except VehicleError:
        pass  # no gripper, or it refuses while disarmed: the kits are loaded by hand
    after = vehicle.telemetry.battery_fraction

    def pct(x):
        return "?" if x is None else f"{100 * x:.0f}%"

    return f"battery {pct(before)} -> {pct(after)}{note}"


class OperatorConfirmations:
    """The ground crew's word that a vehicle's battery was swapped and its kits loaded.

    A reader thread takes lines from `stream` (standard input for ``mrta run
    --battery-swap confirm``): a vehicle id confirms that vehicle, ``all`` every
    vehicle waiting now. Anything else is answered on `out` with what is expected,
    and ignored. :meth:`confirmed` is what an agent asks at the depot; the first
    time for a vehicle it prints the prompt.
    """

    def __init__(self, stream, out) -> None:
        self._out = out
        self._lock = threading.Lock()
        self._waiting: set[int] = set()
        self._granted: set[int] = set()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _say(self, text: str) -> None:
        print(text, file=self._out, flush=True)

    def _read(self, stream) -> None:
        for line in stream:
            word = line.strip().lower()
            if not word:
                continue
            with self._lock:
                if word == "all":
                    ids = set(self._waiting)
                elif word.isdigit() and int(word) in self._waiting:
                    ids = {int(word)}
                else:
                    waiting = ", ".join(map(str, sorted(self._waiting))) or "none"
                    self._say(
                        f"battery swap: {word!r} is not a vehicle waiting ({waiting}); "
                        "type its id or 'all'"
                    )
                    continue
                self._granted |= ids
                self._waiting -= ids

    def confirmed(self, vehicle: int) -> bool:
        """True once the operator confirmed `vehicle` (then it must ask again next time)."""
        with self._lock:
            if vehicle in self._granted:
                self._granted.discard(vehicle)
                return True
            if vehicle not in self._waiting:
                self._waiting.add(vehicle)
                self._say(
                    f"vehicle {vehicle} is at the depot: swap its battery and load its kits, "
                    f"then type {vehicle} (or 'all') and Enter"
                )
            return False
