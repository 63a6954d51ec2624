"""The start half of the flight director: each start rule, and ``start = "fleet"``'s agreement.

A mixin of :class:`companion.flight.FlightDirector` (moved here as is, to keep each module
short); it uses the director's ``ap``, ``settings``, ``clock``, ``fleet_clock``, ``pacer``,
``fleet``, ``ready_us``/``primed_us``, ``_start_request``, ``_enter`` and ``_until``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from companion.flight_phase import FlightError, FlightPhase
from companion.link.px4 import Px4Mode
from companion.link.url import LinkError
from companion.settings import StartRule
from companion.start import agreed_us, missing

log = logging.getLogger("companion.flight")


@dataclass(frozen=True)
class FleetStart:
    """Who takes part in ``start = "fleet"`` and where their announcements are read."""

    index: int = 0
    """This vehicle's index in the fleet file."""
    ids: tuple[str, ...] = ("",)
    """Every vehicle's id, fleet order."""
    stages: Callable[[], list[tuple[int | None, int | None]]] = lambda: [(None, None)]
    """Per vehicle (READY, PRIMED) fleet µs heard (MeshNode.stage_times)."""

    @property
    def others(self) -> list[str]:
        return [vid for k, vid in enumerate(self.ids) if k != self.index]


class StartSequence:
    """Wait for the start the rule gives (``[link] start``), agreeing it with the fleet if so."""

    async def _wait_for_start(self) -> None:
        rule = self.settings.start
        lead = self.settings.arm_lead_s
        if rule is StartRule.FLEET:
            await self._fleet_start()
            return
        if rule is StartRule.AUTOPILOT_CLOCK:
            # Mission time follows the autopilot's own clock, in real time too: in SITL that is
            # the simulator's clock, which may run slower than the wall clock on a loaded host
            # (a wall-clock mapping then ran the mission ahead of the physics: tracking RMS
            # 0.6 m at a bridge real-time factor of 0.88). States arrive drained, so their
            # stamps are not late; fleets of independent autopilots use start = "fleet".
            self.clock.start_at_autopilot_s = self.settings.start_at_s
        elif rule is StartRule.IMMEDIATE and self.pacer.lockstep:
            self.clock.start_at_autopilot_s = self.pacer.now() + lead
        elif rule is StartRule.IMMEDIATE:
            self.clock.start_at_monotonic = time.monotonic() + lead
        else:
            await self._start_request.wait()
            if self.clock.start_at_unix is None:
                self.clock.start_at_monotonic = time.monotonic() + lead
        await self._until(lambda: (self.mission_time() or -1e9) >= -lead)

    async def _fleet_start(self) -> None:
        """OFFBOARD, READY; arm once the whole fleet is ready; PRIMED; mission time 0 at the
        latest arming plus ``start_lead_s`` (companion/start.py)."""
        s = self.settings
        if not await self.ap.set_mode(Px4Mode.OFFBOARD):
            raise FlightError(f"autopilot refused OFFBOARD (mode {self.ap.telemetry.mode.name})")
        self.ready_us = await self._fleet_now_us()
        log.info("ready: waiting for %s", ", ".join(self.fleet.others) or "nobody")
        arm_at = await self._agreed(0, s.arm_settle_s, "READY")
        await self._until(lambda: self._now_us() >= arm_at or self._someone_primed())
        self._enter(FlightPhase.ARMING)
        if not await self.ap.arm():
            texts = "; ".join(self.ap.status_texts[-2:])
            raise FlightError(f"autopilot refused to arm{': ' + texts if texts else ''}")
        self.primed_us = self._now_us()
        start_us = await self._agreed(1, s.start_lead_s, "PRIMED")
        if self.pacer.lockstep:
            self.clock.start_at_autopilot_s = self.fleet_clock.boot_s(start_us)
        else:
            self.clock.start_at_unix = start_us / 1e6
        log.info(
            "fleet start agreed: mission time 0 at fleet time %.6f (%.2f s from now)",
            start_us / 1e6,
            (start_us - self._now_us()) / 1e6,
        )

    async def _fleet_now_us(self) -> int:
        """Fleet time now, once it is known (lockstep: after the first SYSTEM_TIME)."""
        deadline = self.pacer.deadline(self.settings.health_timeout_s)
        while not self.fleet_clock.ready:
            self.fleet_clock.learn(self.ap.telemetry.system_time)
            if self.fleet_clock.ready:
                break
            if self.pacer.expired(deadline):
                raise LinkError(f"{self.ap.link.url}: no SYSTEM_TIME from the autopilot")
            await self.pacer.pause()
        return self._now_us()

    def _now_us(self) -> int:
        state = self.ap.state
        return self.fleet_clock.now_us(0 if state is None else state.time_boot_ms)

    def _someone_primed(self) -> bool:
        return any(primed is not None for _, primed in self.fleet.stages())

    async def _agreed(self, column: int, lead_s: float, what: str) -> int:
        """Wait until every vehicle's ``what`` time is known; the agreed instant (fleet µs)."""
        deadline = self.pacer.deadline(self.settings.fleet_ready_timeout_s)
        while True:
            rows = self.fleet.stages()
            own = self.ready_us if column == 0 else self.primed_us
            times = [own if k == self.fleet.index else row[column] for k, row in enumerate(rows)]
            if column == 0:  # PRIMED implies READY: a vehicle already armed was ready
                times = [
                    t if t is not None or row[1] is None else row[1]
                    for t, row in zip(times, rows, strict=True)
                ]
            agreed = agreed_us(times, lead_s)
            if agreed is not None:
                return agreed
            if self.pacer.expired(deadline):
                raise FlightError(
                    f"fleet not {what} within {self.settings.fleet_ready_timeout_s:g} s: "
                    f"not heard from {', '.join(missing(times, self.fleet.ids))}"
                )
            await self.pacer.pause()
