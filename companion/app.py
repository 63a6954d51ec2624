"""One drone's companion process: link, mesh, control loop, flight sequence, recorder, bus.

Everything runs in one asyncio loop under one TaskGroup: receiving MAVLink, a 1 Hz heartbeat,
the control loop, the flight director and, when ``[mqtt]`` is configured, telemetry and operator
commands. The director finishing (mission done) or failing ends the group; any task failing
cancels the rest. SIGINT/SIGTERM hand the vehicle to the configured autopilot mode (hold or
land) before the process exits. Flight never depends on the broker: the bus reconnects in the
background and a missing broker only costs telemetry.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from companion.bus import OperatorBus, parse_mqtt_section
from companion.bus.messages import Command, CommandKind, exit_summary
from companion.clock import MissionClock, Pacer
from companion.config import (
    ConfigError,
    FleetConfig,
    Role,
    build_graph,
    build_mission,
    load_fleet_config,
)
from companion.control.formation_containment import FormationContainmentController
from companion.flight import (
    FleetStart,
    FlightDirector,
    FlightError,
    FlightPhase,
    FrameMismatch,
    TakeoverRefused,
)
from companion.health import HEALTH_COLUMNS, LoopHealth, freeze_startup_heap, health_telemetry
from companion.link.connection import MavlinkConnection
from companion.link.handshake import schedules
from companion.link.px4 import Px4Autopilot
from companion.link.telemetry import wind_telemetry
from companion.link.url import LinkError, parse_link_url
from companion.loop import ControlLoop
from companion.mesh import DegradationPolicy, MeshNode
from companion.mesh.report import summary_line, write_mesh_stats
from companion.mesh.settings import MeshSettings, parse_mesh_section
from companion.recorder import FlightRecorder, parse_recorder_section
from companion.safety_settings import parse_safety_section
from companion.settings import (
    AutopilotAction,
    LinkSettings,
    parse_link_section,
)
from companion.wiring import (
    all_loopback,
    expected_home,
    known_local_frame,
    latency_samples,
    safety_filter,
)

log = logging.getLogger("companion")

EXIT_OK = 0
EXIT_FLIGHT = 1
EXIT_USAGE = 2
EXIT_LINK = 3
EXIT_REFUSED = 4
"""Refused to take over an armed vehicle; systemd must not restart (RestartPreventExitStatus)."""
EXIT_FRAME = 5
"""The autopilot's home disagrees with the fleet file: fix the file, do not restart."""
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
    """Flight recorder directory (overrides ``[recorder] dir``; None and no section = off)."""
    lockstep: bool = False
    """Follow ``sitl-bridge --lockstep`` (docs/lockstep.md)."""


@dataclass
class Companion:
    """The assembled process, kept for inspection by tests and the harness."""

    config: FleetConfig
    settings: LinkSettings
    mesh_settings: MeshSettings
    options: CompanionOptions
    autopilot: Px4Autopilot | None = None
    director: FlightDirector | None = None
    loop: ControlLoop | None = None
    mesh: MeshNode | None = None
    bus: OperatorBus | None = None

    async def run(self) -> int:
        config, options = self.config, self.options
        vehicle = config.vehicle(options.vehicle)
        url = parse_link_url(options.mavlink or vehicle.mavlink_url)
        graph, mission = build_graph(config), build_mission(config)
        controller = FormationContainmentController(
            graph, mission, config.controller, agents=[vehicle.index]
        )
        clock = MissionClock(lockstep=options.lockstep)
        system_id = vehicle.index + 1
        async with contextlib.AsyncExitStack() as stack:
            link = await stack.enter_async_context(
                MavlinkConnection(
                    url,
                    system_id,
                    signing_key=self.settings.signing_key,
                    link_timeout_s=self.settings.link_timeout_s,
                )
            )
            ap = self._autopilot(link, vehicle)
            director = FlightDirector(
                ap,
                self.settings,
                clock,
                mission.duration_s,
                config.controller.rate_hz,
                expected_home=expected_home(self.settings, vehicle),
            )
            mesh = await self._mesh(stack, vehicle, director)
            policy = None
            if mesh is not None and vehicle.role is Role.FOLLOWER:
                policy = DegradationPolicy.for_vehicle(config, vehicle.id, self.mesh_settings)
            recorder = self._recorder(stack)
            loop = ControlLoop(
                index=vehicle.index,
                n_vehicles=len(config.vehicles),
                controller=controller,
                autopilot=ap,
                director=director,
                rate_hz=config.controller.rate_hz,
                lockstep=options.lockstep,
                mesh=mesh,
                policy=policy,
                recorder=recorder,
                safety=safety_filter(config, lockstep=options.lockstep),
                health=LoopHealth.for_fleet(config),
            )
            mqtt = parse_mqtt_section(config)
            bus = None
            if mqtt is not None:
                bus = await stack.enter_async_context(
                    OperatorBus(mqtt, config, vehicle.id, auto_ack=False)
                )
            self.autopilot, self.director, self.loop = ap, director, loop
            self.mesh, self.bus = mesh, bus
            result = await self._supervise(mission, policy)
            if mesh is not None and recorder is not None:
                write_mesh_stats(mesh, recorder)
            return result

    def _autopilot(self, link: MavlinkConnection, vehicle) -> Px4Autopilot:
        """PX4 on ``link``, with the companion's pacer and the [link] handshake schedules."""
        ap = Px4Autopilot(
            link,
            target_system=vehicle.index + 1,
            fleet_origin=self.config.fleet.origin,
            local_frame=known_local_frame(self.settings, vehicle),
        )
        ap.pacer = Pacer(lockstep=self.options.lockstep)
        ap.backoff, ap.param_backoff = schedules(
            self.settings.handshake_deadline_s,
            self.settings.handshake_first_wait_s,
            self.settings.handshake_max_wait_s,
            self.settings.param_deadline_s,
        )
        return ap

    async def _mesh(
        self, stack: contextlib.AsyncExitStack, vehicle, director: FlightDirector
    ) -> MeshNode | None:
        """The mesh node of a fleet of more than one (None alone); the director reads the
        start agreement's announcements from it."""
        config = self.config
        director.fleet = FleetStart(vehicle.index, tuple(config.ids))
        if len(config.vehicles) <= 1:
            return None
        mesh = await stack.enter_async_context(
            MeshNode(
                config,
                vehicle.id,
                clock=director.mesh_time,
                settings=self.mesh_settings,
                latency_samples=latency_samples(config, self.mesh_settings),
            )
        )
        director.fleet = FleetStart(vehicle.index, tuple(config.ids), mesh.stage_times)
        return mesh

    def _recorder(self, stack: contextlib.AsyncExitStack) -> FlightRecorder | None:
        section = self.config.subsystem_tables.get("recorder")
        if self.options.log_dir is None and section is None:
            return None
        settings = parse_recorder_section(self.config)
        if not settings.enabled:
            return None
        kwargs = {} if self.options.log_dir is None else {"directory": self.options.log_dir}
        recorder = FlightRecorder.for_vehicle(
            self.config, self.options.vehicle, settings, extra_columns=SAFETY_COLUMNS, **kwargs
        )
        stack.enter_context(recorder)
        return recorder

    async def _supervise(self, mission, policy) -> int:
        ap, director, loop = self.autopilot, self.director, self.loop
        stop = asyncio.Event()
        running = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                running.add_signal_handler(sig, stop.set)
        log.info("gc: %d start-up objects frozen", freeze_startup_heap())
        result = EXIT_OK
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [
                    tg.create_task(ap.receive()),
                    tg.create_task(_heartbeats(ap)),
                    tg.create_task(loop.run()),
                    tg.create_task(self._events()),
                ]
                if self.bus is not None:
                    helpers += [
                        tg.create_task(self._telemetry()),
                        tg.create_task(self._commands(mission, policy)),
                    ]
                flight = tg.create_task(director.run())
                stopped = tg.create_task(stop.wait())
                await asyncio.wait({flight, stopped}, return_when=asyncio.FIRST_COMPLETED)
                result = await self._ended(flight, stopped, result)
                for task in (*helpers, stopped):
                    task.cancel()
        except* TakeoverRefused as group:
            log.error("%s", group.exceptions[0])
            result = EXIT_REFUSED
        except* FrameMismatch as group:
            log.error("%s", group.exceptions[0])
            result = EXIT_FRAME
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
        if self.loop is not None and self.loop.recorder is not None:
            self.loop.recorder.event(
                self.director.mission_time() or math.nan, "exit", f"code {result}"
            )
        if self.mesh is not None:
            self._mesh_summary()
        self._bus_summary()
        return result

    def _bus_summary(self) -> None:
        """At exit, one line of the operator commands received and refused, once any came."""
        line = None if self.bus is None else exit_summary(self.bus.stats())
        if line is not None:
            log.log(logging.WARNING if line[1] else logging.INFO, "%s", line[0])

    async def _ended(self, flight: asyncio.Task, stopped: asyncio.Task, result: int) -> int:
        """The exit code once the flight ended or a signal came (then PX4 gets the vehicle)."""
        if stopped.done() and not flight.done():
            log.warning(
                "signal received: handing the vehicle to %s", self.settings.on_shutdown.value
            )
            flight.cancel()
            with contextlib.suppress(Exception):
                async with asyncio.timeout(5.0):  # not wait_for (3.11, see px4._next)
                    await self.director.shutdown()
            return EXIT_INTERRUPTED
        if flight.done() and not flight.cancelled() and flight.exception() is None:
            return EXIT_OK if flight.result() is FlightPhase.DONE else EXIT_FLIGHT
        return result

    def _mesh_summary(self) -> None:
        """At exit, one line of what the mesh received and dropped (docs/mesh.md): in the log
        (a warning when anything was dropped: forged, replayed, foreign or broken datagrams)
        and as a ``mesh_summary`` event of the flight recorder."""
        line, drops = summary_line(self.mesh)
        log.log(logging.WARNING if drops else logging.INFO, "mesh at exit: %s", line)
        if self.loop is not None:
            self.loop.log_lockstep_waits()
        recorder = self.loop.recorder if self.loop is not None else None
        if recorder is not None:
            recorder.event(self.director.mission_time() or math.nan, "mesh_summary", line)

    async def _events(self) -> None:
        """Phase changes (and mesh losses) into the recorder's event log and the journal."""
        recorder = self.loop.recorder

        async def phases():
            while True:
                what = await self.director.events.get()
                if recorder is not None:
                    recorder.event(self.director.mission_time() or math.nan, "phase", what)
                if self.bus is not None:
                    await self.bus.set_status(mode=self.director.phase.value)

        async def mesh_events():
            async for event in self.mesh.events():
                log.info("mesh: %s %s", event.vehicle, event.kind.value)
                if recorder is not None:
                    recorder.event(
                        self.director.mission_time() or math.nan,
                        f"mesh_{event.kind.value}",
                        event.vehicle,
                    )

        async with asyncio.TaskGroup() as tg:
            tg.create_task(phases())
            if self.mesh is not None:
                tg.create_task(mesh_events())

    async def _telemetry(self) -> None:
        period = 1.0 / self.bus.settings.telemetry_hz
        while True:
            await asyncio.sleep(period)
            with contextlib.suppress(Exception):  # telemetry must never take the vehicle down
                await self.bus.publish_telemetry(self._telemetry_payload())

    def _telemetry_payload(self) -> dict:
        """Keys of ``TELEMETRY_SCHEMA`` only: an unknown key makes the bus refuse the message."""
        step, ap, loop = self.loop.last, self.autopilot, self.loop
        out: dict = {"t": self.director.mission_time() or 0.0, "mode": self.director.phase.value}
        errors: list[str] = []
        if step is not None:
            out["position"] = [float(x) for x in step.own.position]
            out["velocity"] = [float(x) for x in step.own.velocity]
            out["yaw"] = float(step.own.yaw)
            out["yaw_rate"] = float(step.own.yaw_rate)
            if step.output is not None:
                o = step.output
                out["desired"] = [float(x) for x in o.desired[0]]
                out["error"] = [float(x) for x in o.error[0]]
                out["sigma"] = [float(x) for x in o.sigma[0]]
                out["gains"] = [float(x) for x in o.gains[0]]
                out["command"] = [*(float(x) for x in step.acceleration), float(o.command[0][3])]
            if step.degradation is not None:
                out["degradation"] = step.degradation.action.value
                if step.degradation.degraded:
                    errors.append(f"degradation: {step.degradation.reason}")
        p50, p99 = loop.stats.percentiles()
        out["link"] = {
            "autopilot_mode": ap.telemetry.mode.name,
            "armed": ap.telemetry.armed,
            "received": ap.link.counters.received,
            "bad": ap.link.counters.bad_data + ap.link.counters.bad_signature,
            "dropped": dict(ap.link.counters.dropped),
            "latency_p50_ms": 1e3 * p50 if math.isfinite(p50) else None,
            "latency_p99_ms": 1e3 * p99 if math.isfinite(p99) else None,
            "deadline_misses": loop.stats.deadline_misses,
        }
        if loop.health is not None:  # the watchdog (companion/health.py), real time only
            out["loop"] = {"health": health_telemetry(loop.health, self.director)}
        if self.mesh is not None:
            lost = sorted(self.mesh.lost)
            out["mesh"] = {"lost": lost, **self.mesh.receive_counters()}
            out["mesh"]["peers"] = self.mesh.peer_counts()  # per-neighbour loss (fleet view)
            if step is not None:  # neighbour ages for the ground station (fleet view)
                ages = dict(zip(self.config.ids, step.ages.tolist(), strict=False))
                out["mesh"]["ages"] = {v: a for v, a in ages.items() if v != self.options.vehicle}
            errors += [f"mesh: {vid} lost" for vid in lost]
            errors += [
                f"mesh: {vid}'s clock outside the freshness window"
                for vid in sorted(self.mesh.clock_warnings)
            ]
        s, pending = self.bus.stats(), self.director.operator_pending
        got = s.commands_delivered + s.commands_rejected - s.refused.get("overflow", 0)
        out["bus"] = {"received": got, "queued": s.queued, "pending": pending, "refused": s.refused}
        if loop.stats.non_finite_commands:
            errors.append(f"control: {loop.stats.non_finite_commands} non-finite commands replaced")
        state = ap.state
        wind = wind_telemetry(ap.telemetry, time.monotonic(), state and state.received_monotonic)
        if wind is not None:  # absent = the autopilot sends no estimate (not a calm)
            out["wind"] = wind
        out["errors"] = errors
        out["extra"] = {"safety_interventions": loop.stats.safety_interventions}
        return out

    async def _commands(self, mission, policy) -> None:
        async for command in self.bus.commands():
            self._apply(command, mission, policy)

    def _apply(self, command: Command, mission, policy) -> None:
        """To the director without waiting; its verdict (done/refused/superseded) is the ack."""
        director = self.director
        log.info("operator: %s %s", command.kind.value, command.id)

        def reply(ok: bool, error: str | None) -> None:
            if ok and command.kind is CommandKind.START and policy is not None:
                policy.reset()
            self.bus.ack_nowait(command, ok, error)

        if command.kind is CommandKind.START:
            director.request_start(command.at_unix, reply)
        elif command.kind is CommandKind.HOLD:
            director.request(AutopilotAction.HOLD, reply)
        elif command.kind is CommandKind.LAND:
            director.request(AutopilotAction.LAND, reply)
        elif command.kind is CommandKind.FORMATION:
            now = max(director.mission_time() or 0.0, 0.0)
            at = now if command.at_s is None else max(command.at_s, now)
            mission.formation.switch_to(command.formation, at)
            reply(True, None)


SAFETY_COLUMNS = ("safety_intervened", "safety_correction", "safety_fallback", *HEALTH_COLUMNS)
"""Recorder columns written from the safety filter's verdict each step."""


async def _heartbeats(ap: Px4Autopilot) -> None:
    while True:
        ap.heartbeat()
        await asyncio.sleep(1.0)


def build_companion(options: CompanionOptions) -> Companion:
    """Load and check everything before any socket opens (raises ConfigError / LinkError)."""
    config = load_fleet_config(options.config)
    vehicle = config.vehicle(options.vehicle)
    parse_link_url(options.mavlink or vehicle.mavlink_url)
    mesh_settings = parse_mesh_section(config)
    if mesh_settings.key_is_default and len(config.vehicles) > 1 and not all_loopback(config):
        raise ConfigError(
            "mesh: no [mesh] key or key_file: the built-in development key is "
            "only allowed when every mesh address is on loopback (SITL)"
        )
    parse_mqtt_section(config)
    parse_recorder_section(config)
    parse_safety_section(config)
    return Companion(config, parse_link_section(config), mesh_settings, options)
