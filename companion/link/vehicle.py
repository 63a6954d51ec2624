"""A MAVLink autopilot on the other end of the link: telemetry in world ENU, commands and acks,
parameters, the acceleration setpoint. What is PX4's own (its modes, byte-wise INT32 parameters)
is in :mod:`.px4`.

Rules from a real PX4 that hold for any MAVLink autopilot here (px4-facts): a command is sent 3
times, 0.5 s apart, as MAVSDK does; a state change is confirmed from the HEARTBEAT, never the
COMMAND_ACK alone; handshakes are re-asked until confirmed (:mod:`.handshake`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion import frames
from companion.clock import Pacer
from companion.link.boot_clock import BootClock, ClockRules, Verdict
from companion.link.connection import MavlinkConnection
from companion.link.constants import ACCELERATION_YAW_RATE_MASK, FRAME_LOCAL_NED
from companion.link.estimator_reset import ResetDetector
from companion.link.handshake import PARAM_BACKOFF, Backoff, decode_param, param_exchange
from companion.link.telemetry import OwnState, Telemetry, yaw_rate_from_attitude
from companion.link.url import LinkError

log = logging.getLogger("companion.link")


ACK_TIMEOUT_S = 0.5
ACK_RETRIES = 3


def _finite_attitude(att) -> bool:
    return all(
        math.isfinite(v) for v in (att.roll, att.pitch, att.yaw, att.pitchspeed, att.yawspeed)
    )


class MavlinkVehicle:
    """Talks to one autopilot over a :class:`MavlinkConnection`; run :meth:`receive` as a task."""

    unused_streams: tuple[int, ...] = ()
    """Message ids the autopilot streams by default and nothing here reads (turned off)."""

    def __init__(
        self,
        link: MavlinkConnection,
        target_system: int,
        fleet_origin: frames.GeodeticOrigin | None = None,
        local_frame: frames.LocalFrame | None = None,
    ) -> None:
        """``local_frame`` known up front (shared mocap frame, or the configured spawn point);
        otherwise it is learnt from GPS_GLOBAL_ORIGIN against ``fleet_origin``."""
        self.link = link
        self.target_system = target_system
        self.fleet_origin = fleet_origin or frames.GeodeticOrigin()
        self.local_frame = local_frame
        self.target_component = 1
        self.telemetry = Telemetry()
        self.status_texts: list[str] = []
        self._acks: dict[int, asyncio.Queue] = {}
        self._params: dict[str, asyncio.Queue] = {}
        self._state_event = asyncio.Event()
        self._state_seq = 0
        self._heartbeat_seen = asyncio.Event()
        self._state: OwnState | None = None
        self.clock = BootClock(ClockRules(restart_after_s=link.latch.timeout_s))
        """The autopilot's ``time_boot_ms`` rules (:mod:`companion.link.boot_clock`)."""
        self._learn_frame = local_frame is None
        self._frame_frozen = False
        self.resets = ResetDetector()
        """Estimator resets seen in LOCAL_POSITION_NED (absorbed once the frame is kept)."""
        self.pacer = Pacer(lockstep=False)
        """Replaced by the companion's shared pacer (lockstep: waits count ticks)."""
        self.backoff = Backoff()
        """Retry schedule of mode changes and arming ([link] handshake_*)."""
        self.param_backoff = PARAM_BACKOFF
        """Retry schedule of parameter writes and reads ([link] param_*)."""

    # -- receiving ---------------------------------------------------------------------------

    async def receive(self) -> None:
        """Consume the link forever, updating telemetry and waking waiters."""
        async for msg in self.link.messages():
            self._handle(msg)

    def ingest(
        self, chunk: bytes, source: tuple[str, int] | None = None, at: float | None = None
    ) -> int:
        """One received chunk through the whole receive path, without a socket (tests, fuzzing):
        the link's latch and signature rules, then the clock rules and telemetry. Returns how
        many messages were admitted."""
        messages = self.link.accept(chunk, source, at)
        for msg in messages:
            self._handle(msg)
        return len(messages)

    @property
    def rebooted(self) -> bool:
        """The autopilot's clock restarted (a reboot, or a clock unusable for the link timeout):
        the flight must fail safe, never fly the mission on that clock."""
        return self.clock.restarts > 0

    def _handle(self, msg) -> None:
        """Dispatch one message admitted by the link (from the latched autopilot)."""
        kind = msg.get_type()
        t = self.telemetry
        if kind in ("LOCAL_POSITION_NED", "ATTITUDE") and not self._clock_admits(msg):
            return
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return  # the latched component's other heartbeats say nothing of its mode
            t.heartbeat, t.heartbeat_at = msg, time.monotonic()
            self._heartbeat_seen.set()
        elif kind == "LOCAL_POSITION_NED":
            t.local_position = msg
            self._update_state(msg)
        elif kind == "ATTITUDE":
            if _finite_attitude(msg):  # else keep the last good one (fuzz: NaN yaw rate)
                t.attitude = msg
        elif kind == "EXTENDED_SYS_STATE":
            t.extended_state = msg
        elif kind == "SYS_STATUS":
            t.sys_status = msg
        elif kind == "SYSTEM_TIME":
            t.system_time = msg
        elif kind == "HOME_POSITION":
            t.home = msg
            self._learn_local_frame()
        elif kind == "GPS_GLOBAL_ORIGIN":
            t.gps_origin = msg
            self._learn_local_frame()
        elif kind == "COMMAND_ACK":
            queue = self._acks.get(msg.command)
            if queue is not None:
                queue.put_nowait(msg)
        elif kind == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            queue = self._params.get(name)
            if queue is not None:
                queue.put_nowait(msg)
        elif kind == "STATUSTEXT":
            text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else ""
            self.status_texts = [*self.status_texts[-49:], text]
        elif kind == "WIND_COV":  # kept as is: read (and checked) only for telemetry
            t.wind, t.wind_at = msg, self.link.received_monotonic

    def _learn_local_frame(self) -> None:
        """Once both GPS_GLOBAL_ORIGIN and HOME_POSITION are in: the local frame in the fleet's
        world, heights above this vehicle's home (frames.autopilot_local_frame). Until
        :meth:`freeze_local_frame` it follows every new home: PX4 sets home again at arming,
        after its EKF's height has moved on the ground (0.65 m once on SIH, whose GNSS altitude
        carries 0.5 m of noise), and heights must start from where the vehicle takes off."""
        t = self.telemetry
        if not self._learn_frame or self._frame_frozen or t.home is None:
            return
        o = t.gps_origin
        if o is None:
            return
        lla = (o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3)
        frame = frames.autopilot_local_frame(self.fleet_origin, lla, (0, 0, t.home.z))
        if self.local_frame is not None and frame != self.local_frame:
            moved = np.subtract(frame.origin_enu, self.local_frame.origin_enu)
            log.info("local frame follows the autopilot's home: moved %s m", np.round(moved, 3))
        self.local_frame = frame

    def _absorb_estimator_reset(self, t_s: float, values) -> None:
        """Once the frame is kept (in flight), a reset of PX4's estimate moves the frame with it,
        so positions stay continuous (:mod:`companion.link.estimator_reset`)."""
        step = self.resets.update(t_s, np.array(values[:3]), np.array(values[3:]))
        if step is None or not self._frame_frozen or self.local_frame is None:
            return
        moved = np.asarray(self.local_frame.origin_enu) - frames.ned_to_enu(step)
        self.local_frame = frames.LocalFrame(tuple(float(v) for v in moved))
        log.warning(
            "autopilot estimate reset by %s m (NED): local frame moved with it (reset %d)",
            np.round(step, 3),
            self.resets.resets,
        )

    def freeze_local_frame(self) -> None:
        """Keep the local frame from now on (the take-off begins): a home PX4 moves in the air
        (its take-off and altitude corrections) would otherwise jump every height mid-flight."""
        self._frame_frozen = True

    def _clock_admits(self, msg) -> bool:
        """The ``time_boot_ms`` rules; a rejected message is counted and has no effect."""
        verdict = self.clock.judge(msg.time_boot_ms, self.link.received_monotonic, msg.get_type())
        if verdict in (Verdict.FORWARD, Verdict.BACKWARD, Verdict.REORDERED):
            self.link.counters.drop(verdict.value)
            return False
        if verdict is Verdict.RESYNC:
            self.link.counters.resyncs += 1
        if verdict is Verdict.RESTART:
            self.link.counters.reboots += 1
            log.warning(
                "autopilot clock restarted at time_boot_ms %d (reboot?): the flight fails safe",
                msg.time_boot_ms,
            )
        return True

    def _update_state(self, lp) -> None:
        values = (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz)
        if not all(math.isfinite(v) for v in values):
            return  # keep the last good state; staleness shows up in its age
        if self.local_frame is None:
            return  # where the local frame sits in the fleet's world is not known yet
        self._absorb_estimator_reset(lp.time_boot_ms / 1000.0, values)
        att = self.telemetry.attitude
        yaw = frames.yaw_ned_to_enu(att.yaw) if att is not None else 0.0
        yaw_rate = yaw_rate_from_attitude(att) if att is not None else 0.0
        self._state = OwnState(
            time_boot_ms=int(lp.time_boot_ms),
            position=self.local_frame.to_world(np.array(values[:3])),
            velocity=frames.ned_to_enu(np.array(values[3:])),
            yaw=float(yaw),
            yaw_rate=float(yaw_rate),
            received_monotonic=self.link.received_monotonic,
        )
        self._state_seq += 1
        event, self._state_event = self._state_event, asyncio.Event()
        event.set()  # wakes next_state's waiters

    @property
    def state(self) -> OwnState | None:
        return self._state

    async def next_state(self, after_ms: int, timeout: float) -> OwnState | None:
        """The first state newer than ``after_ms`` (the lockstep tick), or None on timeout.
        After an autopilot clock restart any new state is newer."""
        seq = self._state_seq

        def ready() -> bool:
            s = self._state
            if s is None:
                return False
            return s.time_boot_ms > after_ms or (self.rebooted and self._state_seq != seq)

        # asyncio.timeout, not wait_for: on Python 3.11 wait_for swallows a cancellation that
        # arrives with the tick, and the cancelled control loop then runs on forever.
        try:
            async with asyncio.timeout(timeout):
                while not ready():
                    await self._state_event.wait()
                return self._state
        except TimeoutError:
            return None

    async def wait_heartbeat(self, timeout: float) -> None:
        try:
            async with asyncio.timeout(timeout):
                await self._heartbeat_seen.wait()
        except TimeoutError:
            raise LinkError(
                f"{self.link.url}: no heartbeat from autopilot system "
                f"{self.target_system} within {timeout:g} s"
            ) from None

    # -- sending -----------------------------------------------------------------------------

    def heartbeat(self) -> None:
        self.link.send(
            self.link.codec.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
            )
        )

    def send_acceleration(
        self, acc_enu: np.ndarray, yaw_rate_enu: float, time_boot_ms: int
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, acceleration + yaw rate, converted to NED here."""
        a = frames.enu_to_ned(np.asarray(acc_enu, dtype=float))
        r = float(frames.yaw_rate_enu_to_ned(yaw_rate_enu))
        nan = float("nan")
        self.link.send(
            self.link.codec.set_position_target_local_ned_encode(
                int(time_boot_ms) & 0xFFFFFFFF,
                self.target_system,
                self.target_component,
                FRAME_LOCAL_NED,
                ACCELERATION_YAW_RATE_MASK,
                nan,
                nan,
                nan,
                nan,
                nan,
                nan,
                float(a[0]),
                float(a[1]),
                float(a[2]),
                nan,
                r,
            )
        )

    async def command(
        self,
        command: int,
        *params: float,
        retries: int = ACK_RETRIES,
        timeout: float = ACK_TIMEOUT_S,
    ) -> int | None:
        """COMMAND_LONG with MAVSDK's retry rule; returns the first ack's result or None."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        queue: asyncio.Queue = asyncio.Queue()
        self._acks[command] = queue
        try:
            for attempt in range(retries):
                self.link.send(
                    self.link.codec.command_long_encode(
                        self.target_system, self.target_component, command, attempt, *p
                    )
                )
                try:
                    ack = await _next(queue, timeout)
                except TimeoutError:
                    continue
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    ack = await _next(queue, 5.0)
                return int(ack.result)
            return None
        finally:
            self._acks.pop(command, None)

    async def arm(self, deadline_s: float | None = None) -> bool:
        return await self._arming(True, deadline_s)

    async def disarm(self, deadline_s: float | None = None) -> bool:
        return await self._arming(False, deadline_s)

    async def _arming(self, armed: bool, deadline_s: float | None) -> bool:
        """COMPONENT_ARM_DISARM until the HEARTBEAT shows the wanted state; a rejection
        ("system not ready") is retried with the same growing wait, UNSUPPORTED is final."""
        deadline = self.pacer.deadline(deadline_s or self.backoff.deadline_s)
        for wait in self.backoff.waits():
            if self.telemetry.armed is armed:
                return True
            if self.pacer.expired(deadline):
                return False
            result = await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, int(armed))
            if result == mavlink.MAV_RESULT_UNSUPPORTED:
                return False
            # Accepted, unanswered or refused for now: watch the HEARTBEAT, then ask again.
            if await self._wait_for(lambda: self.telemetry.armed is armed, wait, deadline):
                return True
        raise AssertionError  # waits() never ends

    async def _wait_for(self, predicate, timeout: float, bound=None) -> bool:
        deadline = self.pacer.deadline(timeout)
        while not predicate():
            if self.pacer.expired(deadline) or (bound is not None and self.pacer.expired(bound)):
                return False
            await self.pacer.pause()
        return True

    async def request_interval(self, message_id: int, rate_hz: float) -> int | None:
        interval_us = -1 if rate_hz <= 0 else int(1e6 / rate_hz)
        return await self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_us)

    # -- parameters --------------------------------------------------------------------------

    async def get_param(self, name: str, backoff: Backoff | None = None) -> float | int | None:
        """PARAM_REQUEST_READ, re-sent with a growing wait until PX4 answers or the deadline."""

        msg = self.link.codec.param_request_read_encode(
            self.target_system, self.target_component, name.encode(), -1
        )
        return await self._param_exchange(name, msg, None, backoff or self.param_backoff)

    async def _param_exchange(self, name, msg, wanted, backoff: Backoff):
        queue = self._params.setdefault(name, asyncio.Queue())
        try:
            send = lambda: self.link.send(msg)  # noqa: E731 (re-sent as is: PX4 dedups nothing)
            return await param_exchange(queue, send, wanted, backoff, decode_param)
        finally:
            self._params.pop(name, None)


async def _next(queue: asyncio.Queue, timeout: float):
    """The next item, or TimeoutError. asyncio.timeout rather than wait_for: on Python 3.11
    wait_for can swallow a cancellation that arrives together with the item."""
    async with asyncio.timeout(timeout):
        return await queue.get()
