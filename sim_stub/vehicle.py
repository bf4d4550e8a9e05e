"""One stub vehicle: MAVLink in, MAVLink out, a flight model in between.

The vehicle owns no thread and no clock: the swarm's loop hands it datagrams
(:meth:`Vehicle.on_datagram`) and wall-clock ticks (:meth:`Vehicle.tick`); a
tick advances the flight by the elapsed wall time times the speedup, sends the
events of that step (MISSION_ITEM_REACHED, STATUSTEXT) and the telemetry that is
due. Anything a client sends, however malformed, is counted and dropped, never
raised.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import streams as st
from sim_stub.commands import handle_command
from sim_stub.config import VehicleConfig
from sim_stub.flavour import Behaviour, Flavour
from sim_stub.flight import Flight, Release
from sim_stub.link import Link
from sim_stub.mission_protocol import MissionServer
from sim_stub.mission_store import MissionItem
from sim_stub.signing import Parser, Signing
from sim_stub.telemetry_out import _AUTOPILOT_VERSION, _GPS_FIX_SHARE, _ORIGIN_SHARE, TelemetryOut

__all__ = ["Vehicle", "VehicleState"]

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class VehicleState:
    """A snapshot of one vehicle for tests and displays (not sent on the wire)."""

    sysid: int
    autopilot: str
    mode: str
    armed: bool
    landed: bool
    lat: float
    lon: float
    alt_m: float  # above home
    home: tuple[float, float, float]  # lat, lon, alt AMSL
    battery_remaining: float  # fraction in [0, 1]
    battery_percent: int
    distance_m: float  # horizontal distance since the last battery swap
    total_distance_m: float
    energy_used: float  # fraction of a full battery used since the last swap
    payload: int
    mission: tuple[MissionItem, ...]  # as a download returns it
    current_seq: int
    reached: tuple[int, ...]
    reached_at: tuple[tuple[int, float], ...]  # (seq, simulated second) per item reached
    releases: tuple[Release, ...]
    refills: int
    failsafe: bool
    sim_time_s: float
    silent: bool
    uploads_completed: int
    uploads_failed: int
    bad_frames: int
    signing: bool = False  # signs, and accepts only signed messages
    signing_rejected: int = 0  # frames dropped for no or a wrong signature


class _Out:
    """File-like sink that pymavlink's MAVLink.send writes packed frames into."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle

    def write(self, buf: bytes) -> None:
        v = self.vehicle
        if v.link is not None:
            v.link.send(bytes(buf), v.now)


class Vehicle(TelemetryOut):
    """A flyable MAVLink vehicle (system id `sysid`, component 1).

    Parameters
    ----------
    sysid : int
        MAVLink system id (1..255).
    flavour : Flavour
        PX4 or ArduPilot wire habits.
    config : VehicleConfig
        Airframe, battery, payload and timing settings.
    home : (lat, lon, alt_amsl)
        Where the vehicle boots.
    speedup : float
        Simulated seconds per wall-clock second.
    now : float
        Wall-clock time (``time.monotonic()``) of boot.
    signing_key : bytes, optional
        A signing key given before boot (ArduPilot flavour; :mod:`sim_stub.signing`).
    """

    def __init__(
        self,
        sysid: int,
        flavour: Flavour,
        config: VehicleConfig,
        home: tuple[float, float, float],
        speedup: float,
        now: float,
        signing_key: bytes | None = None,
    ) -> None:
        if signing_key is not None and not flavour.signing:
            raise ValueError(f"the {flavour.name} flavour has no MAVLink signing (nor its SITL)")
        self.sysid = sysid
        self.flavour = flavour
        self.config = config
        self.speedup = speedup
        self.now = now
        self.boot = now
        self.last_tick = now
        self.link: Link | None = None
        self.mav = mavlink.MAVLink(_Out(self), srcSystem=sysid, srcComponent=1)
        self.signing = Signing(self.mav, signing_key) if flavour.signing else None
        self._parser = self._new_parser()
        self.flight = Flight(flavour, config, home)
        # Spread over the period by system id (the golden ratio's fraction keeps
        # any run of ids apart): a swarm's vehicles boot in the same tick.
        self.streams = st.Streams(flavour.streams_by_default, phase=(sysid * 0.6180339887) % 1.0)
        self.missions = MissionServer(
            flavour,
            self.mav,
            self.send,
            self._home,
            self._load_mission,
            on_write=self.flight.edit_mission,
            max_items=config.max_items,
            item_timeout_s=flavour.mission_retry_s,
            give_up_s=flavour.mission_give_up_s,
            say=self.statustext,
        )
        self.dropout_at_sim: float | None = None
        self.resume_at_sim: float | None = None
        self.bad_frames = 0
        self.texts: list[tuple[float, int, str]] = []  # (sim time, severity, text) sent
        self._armed_on_ground_since: float | None = None
        self._position_announced = 0  # steps of _POSITION_STEPS done
        self._reached_copies: tuple[int, int, float] | None = None  # seq, left, next wall time
        self._acks_due: list[tuple[float, int, int, int, int]] = []  # sim time, cmd, result, ids
        self.gripper_open = False  # PX4 SITL boots grabbed: a first GRAB is ACCEPTED at once

    def _new_parser(self) -> mavlink.MAVLink:
        codec = Parser if self.signing is not None else mavlink.MAVLink
        parser = codec(None, srcSystem=self.sysid, srcComponent=1)
        parser.robust_parsing = True
        if self.signing is not None:
            self.signing.attach(parser)
        return parser

    def _load_mission(self, items: list[MissionItem]) -> None:
        self._reached_copies = None  # PX4 stops repeating once the mission changes
        self.flight.load_mission(items)

    def _home(self) -> tuple[float, float, float]:
        lat, lon = self.flight.home_lat_lon
        return lat, lon, self.flight.home_alt_amsl

    def position_ready(self, now: float, share: float = 1.0) -> bool:
        """ArduPilot's EKF has a position some seconds after boot; PX4 at once.

        `share` of ``position_delay_s`` instead: the GPS fix (:data:`_GPS_FIX_SHARE`)
        and the EKF origin (:data:`_ORIGIN_SHARE`) come before the estimate.
        """
        if not self.flavour.needs_position_to_arm:
            return True
        return now - self.boot >= share * self.config.position_delay_s

    # Input -----------------------------------------------------------------------------

    def on_datagram(self, data: bytes, addr: tuple, now: float) -> None:
        self.now = now
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:
            # pymavlink can raise on some malformed input even when robust.
            self.bad_frames += 1
            self._parser = self._new_parser()
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                if msg.reason != "Invalid signature":  # those are signing.rejected
                    self.bad_frames += 1
                continue
            try:
                self.handle(msg, now)
            except Exception:
                self.bad_frames += 1
                log.debug("vehicle %d: message %s not handled", self.sysid, msg, exc_info=True)

    def handle(self, msg, now: float) -> None:
        if msg.get_srcSystem() == self.sysid:
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            return
        if getattr(msg, "target_component", 0) not in (0, 1):
            return
        kind = msg.get_type()
        if self.missions.handles(kind):
            self.missions.handle(msg, now)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            handle_command(self, msg, now)
        elif kind == "MISSION_SET_CURRENT":
            if not self.flight.set_current(int(msg.seq)):
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"No mission item {msg.seq}")
            self.send_mission_current()
        elif kind == "REQUEST_DATA_STREAM":
            self.streams.request_data_stream(
                int(msg.req_stream_id), float(msg.req_message_rate), bool(msg.start_stop), now
            )
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._position_target(msg)
        elif kind == "SETUP_SIGNING" and self.signing is not None:
            self.signing.handle_setup(msg)

    def _position_target(self, msg) -> None:
        f = self.flight
        if f.behaviour is not Behaviour.GUIDED or not f.armed or f.landed:
            return
        alt = float(msg.alt)
        if msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            alt -= f.home_alt_amsl
        if math.isfinite(alt):
            f.reposition(msg.lat_int / 1e7, msg.lon_int / 1e7, max(alt, 1.0))

    # Time ------------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        self.now = now
        dt = max(0.0, now - self.last_tick)
        self.last_tick = now
        self.flight.advance(dt * self.speedup)
        self._send_events()
        self._send_later(now)
        self._timers(now)
        self.missions.tick(now)
        for msg_id in self.streams.due(now):
            self.send_message(msg_id)

    def _timers(self, now: float) -> None:
        f = self.flight
        if self.flavour.auto_disarm and f.armed and f.landed:
            if self._armed_on_ground_since is None:
                self._armed_on_ground_since = now
            elif now - self._armed_on_ground_since >= self.config.disarm_delay_s:
                f.disarm()
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Disarming motors: auto disarm")
        else:
            self._armed_on_ground_since = None
        if self.dropout_at_sim is not None and f.sim_time >= self.dropout_at_sim:
            self.dropout_at_sim = None
            if self.link is not None:
                self.link.faults.silent = True
        elif (
            self.resume_at_sim is not None
            and self.dropout_at_sim is None
            and f.sim_time >= self.resume_at_sim
        ):
            self.resume_at_sim = None
            if self.link is not None:
                self.link.faults.silent = False
        if self.flavour.needs_position_to_arm:
            # ArduCopter's own words at each step of its start (SITL).
            for k, (share, text) in enumerate(_POSITION_STEPS):
                if self._position_announced <= k and self.position_ready(now, share):
                    self._position_announced = k + 1
                    self.statustext(mavlink.MAV_SEVERITY_INFO, text)
                    if share == _ORIGIN_SHARE and st.HOME_POSITION in self.streams.intervals:
                        self.send_home()  # at once, as ArduCopter does when home is set

    def _send_events(self) -> None:
        events, self.flight.events = self.flight.events, []
        for ev in events:
            kind = ev[0]
            if kind == "reached":
                self.send(self.mav.mission_item_reached_encode(ev[1]))
                self.send_mission_current()
                if self.flavour.reached_repeats:
                    self._reached_copies = (ev[1], self.flavour.reached_repeats, self.now + 1.0)
            elif kind == "text":
                self.statustext(ev[1], ev[2])
            elif kind == "released" and not self.flavour.servo_gripper:
                self.statustext(
                    mavlink.MAV_SEVERITY_INFO,
                    f"Payload released, {self.flight.payload} left",
                )
            elif kind == "landed":
                self.send_message(st.EXTENDED_SYS_STATE)

    def ack_later(self, sim_delay_s: float, command: int, result: int, target: tuple) -> None:
        """Send COMMAND_ACK `result` for `command` to `target` (sysid, compid) after
        `sim_delay_s` simulated seconds (PX4's final ACK after IN_PROGRESS)."""
        due = self.flight.sim_time + sim_delay_s
        self._acks_due.append((due, command, result, *target))

    def ack_pending(self, command: int) -> bool:
        """A final COMMAND_ACK for `command` is still to come."""
        return any(a[1] == command for a in self._acks_due)

    def _send_later(self, now: float) -> None:
        copies = self._reached_copies
        if copies is not None and now >= copies[2]:
            seq, left, due = copies
            self.send(self.mav.mission_item_reached_encode(seq))
            self._reached_copies = (seq, left - 1, due + 1.0) if left > 1 else None
        if self._acks_due:
            t = self.flight.sim_time
            due = [a for a in self._acks_due if a[0] <= t]
            self._acks_due = [a for a in self._acks_due if a[0] > t]
            for _, command, result, sysid, compid in due:
                self.send(self.mav.command_ack_encode(command, result, 0, 0, sysid, compid))

    # Output ----------------------------------------------------------------------------

    def send(self, msg) -> None:
        self.mav.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self.texts.append((self.flight.sim_time, severity, text))
        del self.texts[:-50]
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def can_send(self, msg_id: int) -> bool:
        return self.streams.supports(msg_id) or msg_id == _AUTOPILOT_VERSION

    def send_message(self, msg_id: int) -> None:
        sender = self._SENDERS.get(msg_id)
        if sender is not None:
            sender(self)

    # Introspection ---------------------------------------------------------------------

    def state(self) -> VehicleState:
        f = self.flight
        lat, lon = f.lat_lon
        bat = f.battery
        return VehicleState(
            sysid=self.sysid,
            autopilot=self.flavour.name,
            mode=self.flavour.mode_name(f.custom_mode),
            armed=f.armed,
            landed=f.landed,
            lat=lat,
            lon=lon,
            alt_m=f.alt,
            home=self._home(),
            battery_remaining=bat.remaining,
            battery_percent=bat.percent,
            distance_m=bat.distance_m,
            total_distance_m=bat.total_distance_m,
            energy_used=bat.used,
            payload=f.payload,
            mission=tuple(self.missions.wire_items()),
            current_seq=f.current,
            reached=tuple(f.reached),
            reached_at=tuple(f.reached_at),
            releases=tuple(f.releases),
            refills=f.refills,
            failsafe=f.failsafe,
            sim_time_s=f.sim_time,
            silent=bool(self.link and self.link.faults.silent),
            uploads_completed=self.missions.uploads_completed,
            uploads_failed=self.missions.uploads_failed,
            bad_frames=self.bad_frames,
            signing=bool(self.signing and self.signing.enabled),
            signing_rejected=self.signing.rejected if self.signing else 0,
        )


_POSITION_STEPS = (
    (_GPS_FIX_SHARE, "GPS 1: detected u-blox"),
    (_ORIGIN_SHARE, "EKF3 IMU0 origin set"),
    (1.0, "EKF3 IMU0 is using GPS"),
)
