"""The lockstep clock (docs/lockstep.md): simulated time advances when every attached companion
has answered the current tick.

A companion attaches with a HEARTBEAT of type ONBOARD_CONTROLLER from component 191; its answer
to tick k is a SET_POSITION_TARGET_LOCAL_NED stamped ``time_boot_ms >= t_k``. Its other messages
are held and handed to the vehicle together with its next answer, so what a step processes never
depends on how the answer raced the bridge over UDP: step k+1 sees exactly what the companion
sent after its answer to k-1 and up to its answer to k. A companion silent for
``lockstep_timeout_s`` is detached (logged once); it re-attaches by answering any tick emitted
after it was dropped, and gates the clock again from the next tick on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.link import Address, Link
from sitl_bridge.autopilot.vehicle import MAX_INBOX, EmulatedPx4
from sitl_bridge.bridge.core import Bridge

log = logging.getLogger("sitl_bridge")


class Attachment(Enum):
    NONE = "none"
    ATTACHED = "attached"
    DETACHED = "detached"


@dataclass
class Companion:
    """Lockstep state of one vehicle's companion."""

    state: Attachment = Attachment.NONE
    """Whether it gates the clock."""
    addr: Address | None = None
    """Where its messages come from (its HEARTBEAT's source)."""
    link: Link | None = None
    """The vehicle link it talks on (the tick goes there)."""
    answered: bool = False
    """It has answered the current tick."""
    held: list = field(default_factory=list)
    """Its messages since its last answer, handed over with the next one."""
    detaches: int = 0
    """Times it was detached for not answering."""
    answers: int = 0
    """Ticks it answered."""
    detached_at_ms: int = 0
    """The tick it was detached at (a later answer re-attaches it)."""


class LockstepGate:
    """Routes companion traffic and waits for the answers to each tick."""

    def __init__(self, bridge: Bridge, timeout_s: float, start_timeout_s: float, resend_s: float):
        self.bridge = bridge
        self.timeout_s = timeout_s
        self.start_timeout_s = start_timeout_s
        self.resend_s = resend_s
        self.companions = {v.slot: Companion() for v in bridge.vehicles}
        self.tick_ms = 0
        self.wait_wall_s = 0.0
        self._wake = asyncio.Event()
        for v in bridge.vehicles:
            v.router = self.route

    # -- routing (called from datagram callbacks) -----------------------------------------

    def route(self, v: EmulatedPx4, msg, link: Link, addr: Address) -> bool:
        """True: deliver to the vehicle's inbox now; False: held for the companion's answer."""
        c = self.companions[v.slot]
        self._wake.set()  # a waiting clock serves what arrives (at the current instant)
        if msg.get_type() == "HEARTBEAT":
            self.heartbeat(v, msg, link, addr)
        if c.addr != addr or c.state is Attachment.NONE:
            return True
        is_answer = (
            msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
            and msg.time_boot_ms - v.boot_offset_ms >= self.tick_ms
        )
        if c.state is Attachment.DETACHED:
            # Back: it answered a tick emitted after it was dropped. The simulation ran on
            # meanwhile, so that tick may be past; it gates the clock again from the next one.
            if (
                msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                and msg.time_boot_ms - v.boot_offset_ms > c.detached_at_ms
            ):
                log.info("vehicle %s: lockstep companion re-attached", v.setup.vehicle_id)
                c.state, c.link = Attachment.ATTACHED, link
                c.answered = is_answer
            return True
        if is_answer and not c.answered:
            v.inbox.extend(c.held)
            c.held.clear()
            c.answered = True
            c.answers += 1
            return True
        if c.answers == 0:
            return True  # setting up before its first answer: served while the clock waits
        if len(c.held) >= MAX_INBOX:
            v.counters.inc("rx_overflow")
        else:
            c.held.append((msg, link, addr))
        return False

    def heartbeat(self, v: EmulatedPx4, msg, link: Link, addr: Address) -> None:
        """Attach (or follow to a new port) the companion announcing itself."""
        hdr = msg.get_header()
        if msg.type != mavlink.MAV_TYPE_ONBOARD_CONTROLLER or hdr.srcComponent != 191:
            return
        c = self.companions[v.slot]
        if c.state is Attachment.NONE:
            log.info(
                "vehicle %s: lockstep companion attached from %s:%d", v.setup.vehicle_id, *addr
            )
            c.state, c.addr, c.link, c.answered = Attachment.ATTACHED, addr, link, False
            v.send_state(v.last_snapshot, link)
        elif c.addr != addr:
            c.held.clear()
            c.addr, c.link = addr, link

    # -- the clock ------------------------------------------------------------------------

    def tick_links(self) -> dict[int, Link]:
        return {
            slot: c.link
            for slot, c in self.companions.items()
            if c.state is not Attachment.NONE and c.link is not None
        }

    def begin_tick(self) -> None:
        self.tick_ms = self.bridge.now_us // 1000
        for c in self.companions.values():
            c.answered = False

    def _pending(self, start: bool) -> list[int]:
        out = []
        for slot, c in self.companions.items():
            if (c.state is Attachment.ATTACHED and not c.answered) or (
                start and c.state is Attachment.NONE
            ):
                out.append(slot)
        return out

    async def wait(self, stop: asyncio.Event, start: bool = False) -> None:
        """Until every attached companion answered this tick (or timed out and got detached)."""
        began = time.monotonic()
        limit = self.start_timeout_s if start else self.timeout_s
        last_resend = began
        while not stop.is_set():
            pending = self._pending(start)
            if not pending:
                break
            now = time.monotonic()
            if now - began >= limit:
                self._detach(pending, start)
                break
            if now - last_resend >= self.resend_s:
                last_resend = now
                self._resend(pending, start)
            self._wake.clear()
            timeout = min(self.resend_s, limit - (now - began), 0.05)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), max(timeout, 0.001))
            self.bridge.serve_inboxes()
        self.wait_wall_s += time.monotonic() - began

    def _resend(self, pending: list[int], start: bool) -> None:
        """The unanswered tick again; at the start, also HEARTBEAT to vehicles still without a
        companion (a ``udpin`` companion only answers an autopilot it has heard)."""
        for slot in pending:
            c = self.companions[slot]
            v = self.bridge.vehicles[slot]
            if c.link is not None:
                v.send_tick(v.last_snapshot, c.link)
            elif start:
                v.send_heartbeat(v.last_snapshot)

    def _detach(self, pending: list[int], start: bool) -> None:
        for slot in pending:
            c = self.companions[slot]
            v = self.bridge.vehicles[slot]
            if c.state is Attachment.ATTACHED:
                log.warning(
                    "vehicle %s: lockstep companion did not answer t=%.3f s within %g s; detached",
                    v.setup.vehicle_id, self.bridge.now, self.start_timeout_s if start else (
                        self.timeout_s
                    ),
                )  # fmt: skip
                c.state = Attachment.DETACHED
                c.detached_at_ms = self.tick_ms
                c.detaches += 1
                v.inbox.extend(c.held)
                c.held.clear()
                v.counters.inc("lockstep_detached")
            elif start:
                log.info("vehicle %s: no lockstep companion; not waiting", v.setup.vehicle_id)

    def stats(self) -> dict:
        return {
            "wait_wall_s": round(self.wait_wall_s, 3),
            "companions": {
                self.bridge.vehicles[slot].setup.vehicle_id: {
                    "state": c.state.value,
                    "answers": c.answers,
                    "detaches": c.detaches,
                }
                for slot, c in self.companions.items()
            },
        }


async def run_lockstep(bridge: Bridge, gate: LockstepGate, stop: asyncio.Event, until_us) -> None:
    """Step 0, the start wait, then one step per set of answers until ``stop`` or ``until_us``."""
    bridge.emit(gate.tick_links())
    gate.begin_tick()
    await gate.wait(stop, start=True)
    while not stop.is_set() and (until_us is None or bridge.now_us < until_us):
        bridge.step(emit=True, tick_links=gate.tick_links())
        gate.begin_tick()
        await asyncio.sleep(0)  # let datagrams in even when nobody gates the clock
        await gate.wait(stop)
