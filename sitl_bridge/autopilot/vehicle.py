"""One emulated PX4: receiver, commander, navigator, offboard, params and streams for one row
of the shared plant.

Everything a vehicle owns (links, parser state, signing key, parameters, modes, counters) lives
here, and it writes only its own plant row, so nothing one vehicle receives can touch another.
The bridge drives it once per step: :meth:`process_inbox` (messages since the last step, in
arrival order), :meth:`update` (setpoint and arming into the plant), the physics step,
:meth:`after_step` (land detector, failsafes, mode hand-overs) and :meth:`emit` (streams).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from sitl_bridge.autopilot import offboard, receiver, signing, telemetry
from sitl_bridge.autopilot.commander import Commander
from sitl_bridge.autopilot.commands import COMMANDS
from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.link import Address, Link
from sitl_bridge.autopilot.mission import MissionService
from sitl_bridge.autopilot.modes import NavState
from sitl_bridge.autopilot.navigator import Navigator
from sitl_bridge.autopilot.param_protocol import ParamService
from sitl_bridge.autopilot.params import ParamStore, param_specs
from sitl_bridge.autopilot.receiver import (
    Command,
    CommandIntent,
    Counted,
    Handle,
    Reply,
    Unflown,
    ack,
)
from sitl_bridge.autopilot.setup import Battery, Quirks, VehicleSetup
from sitl_bridge.autopilot.snapshot import Snapshot
from sitl_bridge.autopilot.streams import StreamSchedule
from sitl_bridge.autopilot.timesync import TimeBase, timesync_reply
from sitl_bridge.autopilot.wind_estimate import WindEstimate

STATUSTEXT_REPEAT_S = 1.0
"""The same refusal STATUSTEXT goes out at most once per this many (simulated) seconds."""
MAX_INBOX = 5000
"""Messages queued for one step beyond this are dropped and counted (``rx_overflow``)."""

__all__ = ["MAX_INBOX", "Battery", "EmulatedPx4", "Quirks", "VehicleSetup"]


SLOW_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    }
)
"""What a busy commander decides late (``Quirks.commander_delay_s``)."""


class EmulatedPx4:
    """PX4 as MAVLink shows it, for plant row ``setup.slot``."""

    def __init__(self, setup: VehicleSetup, plant, clock: TimeBase) -> None:
        self.setup = setup
        self.plant = plant
        self.slot = setup.slot
        self.sysid = setup.sysid
        self.clock = clock
        lift = setup.quirks.home_alt_offset_m
        self.alt_lift = lift
        """Metres added to every altitude this autopilot reports (its own datum)."""
        self.geodetic = (
            dataclasses.replace(setup.geodetic, alt_m=setup.geodetic.alt_m + lift)
            if lift
            else setup.geodetic
        )
        self.local = frames.LocalFrame(setup.local_origin_enu)
        self.origin_lla = tuple(frames.enu_to_geodetic(self.geodetic, setup.local_origin_enu))
        start = np.array(plant.position[self.slot])
        self.home_enu = np.array([start[0], start[1], 0.0])
        self.battery = Battery()
        self.counters = Counters()
        self.links: list[Link] = []
        self.schedules: dict[int, StreamSchedule] = {}
        self.inbox: deque[tuple[object, Link, Address]] = deque()
        self.router: Callable[[EmulatedPx4, object, Link, Address], bool] | None = None
        self.applied_setpoint = np.full(11, math.nan)
        self.ping_seq = 0
        self.now = 0.0
        self.now_us = 0
        self.last_snapshot: Snapshot | None = None
        self.signing_key = setup.signing_key
        self._deferred_acks: list[tuple[Link, Command, int]] = []
        quirks = setup.quirks
        self.boot_offset_ms = round(quirks.boot_offset_s * 1000.0)
        self._slow: list[tuple[float, Command, Link]] = []
        self.lands_to_refuse = quirks.refused_lands
        self._text_seen: dict[str, float] = {}
        self._text_id = 0
        self.takeoff_request: float | None = None
        """NAV_TAKEOFF's altitude above home, for the Takeoff mode it starts (None: default)."""
        self.hold_target: np.ndarray | None = None
        """Where the next Hold goes (DO_REPOSITION, or the takeoff altitude after Takeoff)."""
        self.hold_direct = False
        self.wind_estimate = WindEstimate()

        overrides = {"MAV_SYS_ID": float(self.sysid), **setup.param_overrides}
        self.params = ParamStore(param_specs(plant.params), overrides, self._param_changed)
        self.params_service = ParamService(
            self.params, self.counters, self.statustext, quirks.missed_param_echoes
        )
        self.mission_service = MissionService(self.sysid, self.counters, self.statustext)
        self.offboard = offboard.OffboardSignal()
        self.navigator = Navigator(self.params)
        self.commander = Commander(
            self.params,
            on_mode=self._mode_changed,
            on_armed=self._armed_changed,
            notify=self.statustext,
            armed=bool(plant.armed[self.slot]),
        )
        self._enter_mode(self.commander.nav_state)

    # -- wiring ---------------------------------------------------------------------------

    def add_link(self, link: Link, rates_hz, phase_us: int = 0) -> None:
        """Attach a link (API first) with its default stream table (first due at ``phase_us``)."""
        self.links.append(link)
        self.schedules[id(link)] = StreamSchedule(rates_hz, telemetry.STREAMABLE, phase_us)
        signing.apply_key(link.mav, self.signing_key, self.setup.unsigned_allowed)

    def boot_us(self, now_us: int) -> int:
        """The autopilot's boot time (µs) at bridge time ``now_us``."""
        return now_us + 1000 * self.boot_offset_ms

    def refuse_land(self) -> bool:
        """True while ``Quirks.refused_lands`` LAND requests remain to be refused."""
        if self.lands_to_refuse <= 0:
            return False
        self.lands_to_refuse -= 1
        self.counters.inc("land_refused")
        return True

    def counter_values(self) -> dict[str, int]:
        """Every counter of this vehicle, including messages sent on its links."""
        out = self.counters.as_dict()
        out["tx_messages"] = sum(link.sent for link in self.links)
        return out

    def receive(self, msg, link: Link, addr: Address) -> None:
        """A decoded message arrived (from the link, any time): queue it for the next step."""
        if len(self.inbox) >= MAX_INBOX:
            self.counters.inc("rx_overflow")
            return
        if self.router is None or self.router(self, msg, link, addr):
            self.inbox.append((msg, link, addr))

    # -- the step -------------------------------------------------------------------------

    def offboard_valid(self, now: float | None = None) -> bool:
        t = self.now if now is None else now
        return self.offboard.valid(t, self.params["COM_OF_LOSS_T"])

    def process_inbox(self, now_us: int) -> None:
        self.now_us, self.now = now_us, now_us / 1e6
        for link, cmd, result in self._deferred_acks:
            ack(link, cmd, result)
        self._deferred_acks.clear()
        if self._slow:
            due = [item for item in self._slow if item[0] <= self.now]
            self._slow = [item for item in self._slow if item[0] > self.now]
            for _, cmd, link in due:
                self._decide(cmd, link, immediate_ack=False)
        while self.inbox:
            msg, link, addr = self.inbox.popleft()
            try:
                self.dispatch(msg, link, addr)
            except Exception:  # a bug must not let one message take the bridge down
                self.counters.inc("rx_handler_error")

    def update(self, dt: float) -> None:
        """Write this vehicle's arming and setpoint into the plant for the coming step."""
        plant, i = self.plant, self.slot
        if not self.commander.armed:
            plant.armed[i] = False
            plant.setpoint.clear(i)
            self.applied_setpoint = np.full(11, math.nan)
            return
        plant.armed[i] = True
        if self.commander.nav_state is NavState.OFFBOARD and self.offboard.setpoint is not None:
            sp = self.offboard.setpoint
            row = np.array([*sp.position, *sp.velocity, *sp.acceleration, sp.yaw, sp.yaw_rate])
        else:
            row = self.navigator.setpoint(np.array(plant.position[i]), dt)
        sp_view = plant.setpoint
        sp_view.position[i] = row[0:3]
        sp_view.velocity[i] = row[3:6]
        sp_view.acceleration[i] = row[6:9]
        sp_view.yaw[i] = row[9]
        sp_view.yaw_rate[i] = row[10]
        self.applied_setpoint = row

    def after_step(self, now_us: int) -> None:
        self.now_us, self.now = now_us, now_us / 1e6
        landed = bool(self.plant.landed[self.slot])
        nav = self.navigator
        if self.commander.nav_state is NavState.TAKEOFF and nav.takeoff_complete:
            pos = np.array(self.plant.position[self.slot])
            self.hold_target = np.array([pos[0], pos[1], nav.takeoff_altitude])
            self.hold_direct = True
            self.commander.mode_done(NavState.HOLD)
        self.commander.update(self.now, landed, self.offboard_valid())
        self.wind_estimate.update(landed, self.params["EKF2_DRAG_CTRL"] >= 1)

    def emit(self, snap: Snapshot, tick_link: Link | None = None) -> None:
        """Send what is due at ``snap.now_us``; with ``tick_link``, end with the lockstep tick."""
        self.params_service.pump()
        self.mission_service.pump(self.now)
        for link in self.links:
            due = self.schedules[id(link)].due(snap.now_us)
            is_tick = link is tick_link
            for name in due:
                if is_tick and name in ("LOCAL_POSITION_NED", "ATTITUDE"):
                    continue
                link.send(telemetry.BUILDERS[name](self, snap, self.slot))
            if is_tick:  # ATTITUDE, then LOCAL_POSITION_NED: the last message of the tick
                link.send(telemetry.attitude(self, snap, self.slot))
                link.send(telemetry.local_position_ned(self, snap, self.slot))

    def send_tick(self, snap: Snapshot, link: Link, heartbeat: bool = False) -> None:
        """Re-send the current lockstep tick (a companion that attached late or lost it)."""
        if heartbeat:
            link.send(telemetry.heartbeat(self, snap, self.slot))
        link.send(telemetry.attitude(self, snap, self.slot))
        link.send(telemetry.local_position_ned(self, snap, self.slot))

    def send_state(self, snap: Snapshot, link: Link) -> None:
        """Every stream once, then the tick: what a companion attaching to a waiting lockstep
        clock needs before it can answer (GPS_GLOBAL_ORIGIN, HOME_POSITION, health, ...)."""
        skip = {"PING", "TIMESYNC", "ATTITUDE", "LOCAL_POSITION_NED"}
        for name in sorted(telemetry.STREAMABLE - skip):
            link.send(telemetry.BUILDERS[name](self, snap, self.slot))
        self.send_tick(snap, link)

    def send_heartbeat(self, snap: Snapshot) -> None:
        """HEARTBEAT on every link now (a lockstep bridge waiting at t = 0 keeps announcing
        itself, so a companion on ``udpin`` learns where it is, as PX4's 1 Hz heartbeat would)."""
        msg = telemetry.heartbeat(self, snap, self.slot)
        for link in self.links:
            link.send(msg)

    # -- state hooks ----------------------------------------------------------------------

    def landed_state(self, landed: bool) -> int:
        if not self.commander.armed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.navigator.taking_off and self.commander.nav_state is NavState.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.navigator.landing:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _state(self):
        i = self.slot
        return (
            np.array(self.plant.position[i]),
            np.array(self.plant.velocity[i]),
            float(self.plant.yaw[i]),
        )

    def _enter_mode(self, mode: NavState) -> None:
        pos, vel, yaw = self._state()
        self.navigator.enter(mode, pos, vel, yaw, self.home_enu, self.takeoff_request)
        if mode is not NavState.TAKEOFF:
            self.takeoff_request = None
        if mode is NavState.HOLD and self.hold_target is not None:
            if self.hold_direct:
                self.navigator.hold_at(self.hold_target)
            else:
                self.navigator.reposition(pos, self.hold_target)
        self.hold_target = None
        self.hold_direct = False

    def _mode_changed(self, mode: NavState) -> None:
        self.plant.reset_controller(self.slot)
        self._enter_mode(mode)

    def _armed_changed(self, armed: bool) -> None:
        i = self.slot
        if armed:
            if self.plant.landed[i]:
                pos = np.array(self.plant.position[i])
                self.home_enu = pos.copy()
            self.plant.reset_controller(i)
            self._enter_mode(self.commander.nav_state)
        else:
            self.plant.armed[i] = False
            self.plant.setpoint.clear(i)

    def _param_changed(self, spec, value: float) -> None:
        if spec.flight:
            self.plant.set_flight_param(self.slot, spec.name, value)

    # -- acting on what the receiver routes -----------------------------------------------

    def dispatch(self, msg, link: Link, addr: Address) -> None:
        """Act on one message as :func:`receiver.route` decodes it."""
        intent = receiver.route(self.sysid, msg)
        match intent:
            case None:
                return
            case Counted(counter):
                self.counters.inc(counter)
            case Reply(message, counter):
                if counter:
                    self.counters.inc(counter)
                link.send(message)
            case CommandIntent(cmd):
                self.counters.inc("commands")
                self.handle_command(cmd, link)
            case Unflown(kind, why):
                self._unflown(kind, why)
            case Handle(kind, m):
                self._service(kind, m, link)

    def _service(self, kind: str, msg, link: Link) -> None:
        if kind == "setpoint":
            self.handle_setpoint(msg)
        elif kind == "param":
            self.params_service.handle(msg, link)
        elif kind == "timesync":
            reply = timesync_reply(msg, self.boot_us(self.now_us))
            if reply is not None:
                link.send(reply)
        elif kind == "heartbeat":
            self.counters.inc("rx_heartbeats")
        elif kind == "signing":
            self.handle_setup_signing(msg, bool(getattr(msg, "_signed", False)))
        elif kind == "mission":
            if not self.mission_service.addressed(msg):
                self.counters.inc("rx_foreign")
                return
            self.mission_service.handle(msg, link, self.now)

    def _unflown(self, kind: str, why: str) -> None:
        counter = f"setpoint_unsupported.{kind.lower()}"
        first = self.counters[counter] == 0
        self.counters.inc(counter)
        if first:
            hint = "use SET_POSITION_TARGET_LOCAL_NED"
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{kind} ignored: {why}; {hint}")

    def handle_setpoint(self, msg) -> None:
        i = self.slot
        result = offboard.decode(
            msg, self.local, np.array(self.plant.position[i]), float(self.plant.yaw[i])
        )
        if isinstance(result, offboard.Rejected):
            self.counters.inc(result.reason)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, result.text, once_per_s=True)
            return
        self.counters.inc("setpoints")
        self.offboard.refresh(result, self.now)

    def handle_command(self, cmd: Command, link: Link) -> None:
        delay = self.setup.quirks.commander_delay_s
        if delay > 0.0 and cmd.command in SLOW_COMMANDS:
            self.counters.inc("command_delayed")
            if cmd.command == mavlink.MAV_CMD_DO_SET_MODE:
                ack(link, cmd, mavlink.MAV_RESULT_ACCEPTED)  # the receiver's ack, at once
            self._slow.append((self.now + delay, cmd, link))
            return
        self._decide(cmd, link, immediate_ack=True)

    def _decide(self, cmd: Command, link: Link, immediate_ack: bool) -> None:
        handler = COMMANDS.get(cmd.command)
        if handler is None:
            self.counters.inc("command_unsupported")
            ack(link, cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        outcome = handler(self, cmd, link)
        if outcome.result != mavlink.MAV_RESULT_ACCEPTED:
            self.counters.inc(f"command_result_{outcome.result}")
        if outcome.text:
            severity = (
                mavlink.MAV_SEVERITY_INFO
                if outcome.result == mavlink.MAV_RESULT_ACCEPTED
                else mavlink.MAV_SEVERITY_CRITICAL
            )
            self.statustext(severity, outcome.text)
        if cmd.command == mavlink.MAV_CMD_DO_SET_MODE and immediate_ack:
            # PX4: the receiver acks at once, the commander's verdict follows (next tick here).
            ack(link, cmd, mavlink.MAV_RESULT_ACCEPTED)
            self._deferred_acks.append((link, cmd, outcome.result))
        else:
            ack(link, cmd, outcome.result)

    def handle_setup_signing(self, msg, signed: bool) -> None:
        refusal = signing.setup_signing_refusal(self.signing_key, signed, self.commander.armed)
        if refusal is not None:
            self.counters.inc("signing_refused")
            self.statustext(mavlink.MAV_SEVERITY_WARNING, refusal)
            return
        key = bytes(msg.secret_key)
        new_key = None if not any(key) and msg.initial_timestamp == 0 else key
        self.signing_key = new_key
        for link in self.links:
            signing.apply_key(link.mav, new_key, self.setup.unsigned_allowed)
            link.mav.signing.timestamp = max(link.mav.signing.timestamp, msg.initial_timestamp)
        self.counters.inc("signing_setup")
        self.statustext(mavlink.MAV_SEVERITY_INFO, "signing key set" if new_key else "signing off")

    # -- output helpers -------------------------------------------------------------------

    def statustext(self, severity: int, text: str, once_per_s: bool = False) -> None:
        """Send STATUSTEXT on every link (chunked beyond 50 characters, as MAVLink 2 allows)."""
        if once_per_s:
            last = self._text_seen.get(text, -math.inf)
            if self.now - last < STATUSTEXT_REPEAT_S:
                return
            self._text_seen[text] = self.now
        data = text.encode("ascii", errors="replace")
        chunks = [data[k : k + 50] for k in range(0, len(data), 50)] or [b""]
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 65535 + 1
            text_id = self._text_id
        for seq, chunk in enumerate(chunks):
            msg = mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
            for link in self.links:
                link.send(msg)
