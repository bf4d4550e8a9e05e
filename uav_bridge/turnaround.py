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

In both cases the range the allocator plans with, ``l^r``, is the one the
reported battery gives (:class:`~uav_bridge.battery.RangeModel`), so a vehicle
that is not full still flies the tasks its range allows: no vehicle waits for a
full battery. The gripper is closed again (DO_GRIPPER grab) for the new kits;
a vehicle without a gripper may refuse that, which is fine.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["SWAP_MODES", "turn_around"]

SWAP_MODES = ("command", "wait")

#: Wall seconds to wait for the battery report that follows a BATTERY_RESET.
REPORT_TIMEOUT_S = 3.0


def turn_around(vehicle, mode: str = "command") -> str:
    """Swap the battery and load kits on a vehicle landed at the depot.

    Parameters
    ----------
    vehicle : uav_bridge.Vehicle
    mode : {"command", "wait"}
        See the module docs.

    Returns
    -------
    str
        What happened, for the event log (e.g. ``"battery 56% -> 100%"``).
    """
    from uav_bridge.vehicle import CommandError, VehicleError, _result_name

    if mode not in SWAP_MODES:
        raise ValueError(f"battery swap mode must be one of {SWAP_MODES}, got {mode!r}")
    before = vehicle.telemetry.battery_fraction
    note = ""
    if mode == "command":
        try:
            vehicle.reset_battery(100.0)
        except VehicleError as exc:
            why = _result_name(exc.result) if isinstance(exc, CommandError) else "no answer"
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
