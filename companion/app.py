"""One drone's companion process: link, control loop, flight sequence, under one TaskGroup.

Everything runs in one asyncio loop: receiving MAVLink, a 1 Hz heartbeat, the control loop and
the flight director. The director finishing (mission done) or failing ends the group; any task
failing cancels the rest. SIGINT/SIGTERM hand the vehicle to the configured autopilot mode
(hold or land) before the process exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from dataclasses import dataclass
from pathlib import Path

from companion.clock import MissionClock
from companion.config import FleetConfig, build_graph, build_mission, load_fleet_config
from companion.control.formation_containment import FormationContainmentController
from companion.flight import FlightDirector, FlightError, FlightPhase, TakeoverRefused
from companion.link.connection import MavlinkConnection
from companion.link.px4 import Px4Autopilot
from companion.link.url import LinkError, parse_link_url
from companion.loop import ControlLoop
from companion.settings import LinkSettings, parse_link_section

log = logging.getLogger("companion")

EXIT_OK = 0
EXIT_FLIGHT = 1
EXIT_USAGE = 2
EXIT_LINK = 3
EXIT_REFUSED = 4
"""Refused to take over an armed vehicle; systemd must not restart (RestartPreventExitStatus)."""
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class CompanionOptions:
    config: Path
    """Fleet file shared by the whole fleet."""
    vehicle: str
    """This drone's id in it."""
    mavlink: str | None = None
    """Autopilot link URL overriding the vehicle's ``mavlink`` key."""
    log_dir: Path | None = None
    """Where the flight recorder writes (None = no recording)."""
    lockstep: bool = False
    """Follow ``sitl-bridge --lockstep`` (docs/lockstep.md)."""


@dataclass
class Companion:
    """The assembled process, kept for inspection by tests and the harness."""

    config: FleetConfig
    settings: LinkSettings
    options: CompanionOptions
    autopilot: Px4Autopilot | None = None
    director: FlightDirector | None = None
    loop: ControlLoop | None = None

    async def run(self) -> int:
        vehicle = self.config.vehicle(self.options.vehicle)
        url = parse_link_url(self.options.mavlink or vehicle.mavlink_url)
        graph, mission = build_graph(self.config), build_mission(self.config)
        controller = FormationContainmentController(
            graph, mission, self.config.controller, agents=[vehicle.index]
        )
        clock = MissionClock(lockstep=self.options.lockstep)
        system_id = vehicle.index + 1
        async with MavlinkConnection(url, system_id, signing_key=self.settings.signing_key) as link:
            ap = Px4Autopilot(link, target_system=system_id)
            director = FlightDirector(
                ap, self.settings, clock, mission.duration_s, self.config.controller.rate_hz
            )
            loop = ControlLoop(
                index=vehicle.index,
                n_vehicles=len(self.config.vehicles),
                controller=controller,
                autopilot=ap,
                director=director,
                rate_hz=self.config.controller.rate_hz,
                lockstep=self.options.lockstep,
            )
            self.autopilot, self.director, self.loop = ap, director, loop
            return await self._supervise(ap, director, loop)

    async def _supervise(self, ap, director, loop) -> int:
        stop = asyncio.Event()
        running = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                running.add_signal_handler(sig, stop.set)
        result = EXIT_OK
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(ap.receive()),
                    tg.create_task(_heartbeats(ap)),
                    tg.create_task(loop.run()),
                ]
                flight = tg.create_task(director.run())
                stopped = tg.create_task(stop.wait())
                await asyncio.wait({flight, stopped}, return_when=asyncio.FIRST_COMPLETED)
                if stopped.done() and not flight.done():
                    log.warning(
                        "signal received: handing the vehicle to %s",
                        self.settings.on_shutdown.value,
                    )
                    flight.cancel()
                    with contextlib.suppress(Exception):
                        await asyncio.wait_for(director.shutdown(), 5.0)
                    result = EXIT_INTERRUPTED
                elif flight.done() and not flight.cancelled() and flight.exception() is None:
                    result = EXIT_OK if flight.result() is FlightPhase.DONE else EXIT_FLIGHT
                for task in (*tasks, stopped):
                    task.cancel()
        except* TakeoverRefused as group:
            log.error("%s", group.exceptions[0])
            result = EXIT_REFUSED
        except* FlightError as group:
            log.error("%s", group.exceptions[0])
            result = EXIT_FLIGHT
        except* LinkError as group:
            log.error("%s", group.exceptions[0])
            result = EXIT_LINK
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    running.remove_signal_handler(sig)
        return result


async def _heartbeats(ap: Px4Autopilot) -> None:
    while True:
        ap.heartbeat()
        await asyncio.sleep(1.0)


def build_companion(options: CompanionOptions) -> Companion:
    """Load and check everything before any socket opens (raises ConfigError / LinkError)."""
    config = load_fleet_config(options.config)
    vehicle = config.vehicle(options.vehicle)
    parse_link_url(options.mavlink or vehicle.mavlink_url)
    return Companion(config, parse_link_section(config), options)
