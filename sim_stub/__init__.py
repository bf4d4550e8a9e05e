"""Software MAVLink vehicles (PX4 and ArduPilot flavours) that fly missions on loopback.

No hardware is needed to test the bridge: a :class:`Swarm` starts N vehicles in
a background thread of this process, each a MAVLink 2 autopilot (system id k,
component 1) that streams telemetry, serves the mission protocol, executes
commands and flies its mission kinematically, with a battery and a payload.
Imports pymavlink only; never the allocator, the mission layer or the bridge.

Endpoints follow PX4 multi-vehicle SITL: vehicle k *sends* to UDP
127.0.0.1:(base + k - 1), so a client *listens* there: ``udpin:127.0.0.1:PORT``
(pymavlink) or ``udpin://127.0.0.1:PORT`` (MAVSDK). A client may also send to
the vehicle's own address (``udpout``); a PX4 vehicle then answers only the
first address that talked to it, for the whole run (PX4's peer lock), an
ArduPilot one whoever talks to it. With ``base_port=0`` (the default) free
ports are picked, so tests can run in parallel.

Example
-------
>>> from pymavlink import mavutil
>>> from sim_stub import Swarm
>>> with Swarm(n=3, autopilot="px4", speedup=100, home=(47.3977, 8.5456)) as swarm:
...     sysid, url = swarm.endpoints[0]          # (1, "udpin:127.0.0.1:PORT")
...     conn = mavutil.mavlink_connection(url, source_system=255)
...     hb = conn.wait_heartbeat(timeout=5)
...     swarm.vehicle(2).go_silent()             # lost link, now
...     swarm.vehicle(3).refuse_uploads()        # MISSION_COUNT -> MAV_MISSION_DENIED
...     swarm.vehicle(1).set_link(loss=0.3, latency_ms=20)
...     s = swarm.state(1)                       # VehicleState snapshot
...     s.lat, s.lon, s.alt_m, s.battery_remaining, s.payload, s.mission, s.reached

The Swarm
---------
``Swarm(n, *, base_port=0, autopilot="px4"|"ardupilot", speedup=1..1000,
home=(lat, lon) or one per vehicle, home_alt_m=488, spacing_m=0, loss=0,
loss_in=None, loss_out=None, latency_ms=0, garbage=0, dropouts={sysid: s},
config=VehicleConfig(...) or one per vehicle, seed=0, tick_hz=20)``; use it as a
context manager or call ``start()`` / ``stop()``.

- ``swarm.endpoints`` / ``swarm.mavsdk_endpoints``: ``[(sysid, url), ...]``;
  ``swarm.ports``: ``{sysid: port}``.
- ``swarm.state(k)`` / ``swarm.states()``: :class:`VehicleState` snapshots
  (position, altitude above home, mode, armed, landed, battery fraction and
  percent, distance flown, energy used, payload, mission as a download returns
  it, current item, items reached, kits released, refills, failsafe, sim time).
- ``swarm.vehicle(k)``: a :class:`VehicleHandle` with ``set_link(loss=,
  loss_in=, loss_out=, latency_ms=, garbage=)``, ``go_silent(after_s=None)``,
  ``resume()``, ``refuse_uploads(True)``, ``set_battery(fraction)``,
  ``set_payload(kits)``, ``refill()``, ``statustexts()``, ``link_stats()``, ``url``,
  ``mavsdk_url``, ``port``, ``address`` (the vehicle's own UDP address).
- ``swarm.wait_until(predicate, timeout)``: poll ``predicate(swarm)``.

Time
----
Flight, battery, payload turnaround (PX4 flavour; ArduPilot vehicles refill
only on MAV_CMD_BATTERY_RESET and a DO_GRIPPER grab command) and dropouts run
in *simulated* time (wall-clock x speedup). What faces a client runs in wall-clock time: telemetry
rates, mission-protocol timeouts, link latency, ArduPilot's position-estimate
delay and its auto-disarm delay (a client's reactions do not speed up).

Behaviour on the wire (details in each module)
----------------------------------------------
- :mod:`sim_stub.flavour`: PX4 vs ArduCopter (modes, home at seq 0, legacy
  MISSION_REQUEST, frames on download, streams off until asked, arming checks,
  PX4's peer lock, repeated MISSION_ITEM_REACHED, IN_PROGRESS gripper ACK,
  battery rounding, MISSION_CURRENT total 65535 without a mission).
- :mod:`sim_stub.mission_protocol`: upload / download / clear / errors.
- :mod:`sim_stub.commands`: COMMAND_LONG / COMMAND_INT and their refusals.
- :mod:`sim_stub.flight`: kinematics, payload, battery use;
  :mod:`sim_stub.mission_run`: mission execution (what is reported reached,
  ArduPilot's in-place uploads and restarts); :mod:`sim_stub.gripper`:
  ArduPilot's servo gripper and its STATUSTEXTs.
- :mod:`sim_stub.battery`: range-calibrated battery (ArduPilot's default pack
  drains like ArduCopter SITL's, 0.22 %/s airborne).
- :mod:`sim_stub.streams`: telemetry rates.
- :mod:`sim_stub.link`: loss, latency, corruption, silence.
- :mod:`sim_stub.cli`: ``mrta stub`` / ``python -m sim_stub``.
"""

from sim_stub.battery import BatteryPack
from sim_stub.config import VehicleConfig
from sim_stub.flavour import ARDUPILOT, PX4, Flavour
from sim_stub.flight import Release
from sim_stub.link import LinkFaults
from sim_stub.mission_store import MissionItem
from sim_stub.swarm import DEFAULT_HOME, Swarm, VehicleHandle, free_udp_ports
from sim_stub.vehicle import VehicleState

__all__ = [
    "ARDUPILOT",
    "DEFAULT_HOME",
    "PX4",
    "BatteryPack",
    "Flavour",
    "LinkFaults",
    "MissionItem",
    "Release",
    "Swarm",
    "VehicleConfig",
    "VehicleHandle",
    "VehicleState",
    "free_udp_ports",
]
