"""The bridge's world: one batched plant, the fleet's wind, one emulated PX4 per served vehicle.

:meth:`Bridge.step` is the only place simulated time advances, in whole ticks of ``tick_us``;
the clock drivers (:mod:`.realtime`, :mod:`.lockstep`) decide *when* to call it. Per tick: every
vehicle handles what it received since the last tick, writes its setpoint into the plant, the
plant and wind advance together, each vehicle's commander reacts (land detector, failsafes), the
ground truth is sampled, and, when asked, telemetry goes out.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence

import numpy as np

from companion.config import ConfigError, FleetConfig, VehicleEntry
from sitl_bridge.autopilot import signing
from sitl_bridge.autopilot.link import Link
from sitl_bridge.autopilot.streams import GCS_RATES_HZ, ONBOARD_RATES_HZ
from sitl_bridge.autopilot.telemetry import Snapshot
from sitl_bridge.autopilot.timesync import TimeBase
from sitl_bridge.autopilot.vehicle import EmulatedPx4, Quirks, VehicleSetup
from sitl_bridge.bridge.endpoints import VehicleEndpoints
from sitl_bridge.bridge.mission_clock import default_mission_zero
from sitl_bridge.bridge.truth import TruthWriter
from sitl_bridge.config import ClockMode, LocalOrigin, PlantKind, SimulationConfig
from sitl_bridge.wind.field import CalmAir
from sitl_bridge.world import build_plant, build_wind

log = logging.getLogger("sitl_bridge")


def tick_us_for(config: FleetConfig, sim: SimulationConfig, clock: ClockMode) -> int:
    """Microseconds per tick: the control period in lockstep, 1/realtime_rate_hz otherwise."""
    if clock is ClockMode.LOCKSTEP:
        period_us = 1e6 / config.controller.rate_hz
        steps = sim.sim.physics_hz / config.controller.rate_hz
        if abs(period_us / 1000 - round(period_us / 1000)) > 1e-6:
            raise ConfigError(
                f"controller.rate_hz: lockstep needs a whole number of milliseconds per step, "
                f"{config.controller.rate_hz:g} Hz gives {period_us / 1000:g} ms"
            )
        if abs(steps - round(steps)) > 1e-9:
            raise ConfigError(
                f"controller.rate_hz: {config.controller.rate_hz:g} Hz must divide "
                f"sim.physics_hz ({sim.sim.physics_hz:g} Hz) evenly for lockstep"
            )
        return round(period_us)
    return round(1e6 / sim.sitl.realtime_rate_hz)


class Bridge:
    """The simulated fleet behind the emulated autopilots (no sockets, no clock of its own)."""

    def __init__(
        self,
        config: FleetConfig,
        sim: SimulationConfig,
        served: Sequence[VehicleEntry],
        clock: ClockMode,
        truth: TruthWriter | None = None,
    ) -> None:
        self.config = config
        self.sim = sim
        self.clock = clock
        self.served = tuple(served)
        self.tick_us = tick_us_for(config, sim, clock)
        self.dt = self.tick_us / 1e6
        subset = dataclasses.replace(config, vehicles=self.served)
        self.plant = build_plant(subset, sim, PlantKind.SIX_DOF)
        self.wind_field = build_wind(subset, sim)
        self.wind = np.zeros((len(self.served), 3))
        self.mission_zero_s: float | None = default_mission_zero(config)
        """Bridge time of mission time 0, which the wind's schedule counts from
        (:mod:`sitl_bridge.bridge.mission_clock`); None: not known yet, the air stays calm."""
        self._zero_told = False
        self.now_us = 0
        self.truth = truth
        self.ticks = 0
        time_base = TimeBase.lockstep() if clock is ClockMode.LOCKSTEP else TimeBase.wall()
        self.unix_at_boot_s = time_base.unix_at_boot_us / 1e6
        """Unix time of bridge time 0 (logged by the runner once its sockets are bound)."""
        allowed = signing.message_ids(sim.sitl.unsigned_allowed)
        self.vehicles: list[EmulatedPx4] = []
        for slot, entry in enumerate(self.served):
            x, y = entry.initial[0], entry.initial[1]
            origin = (x, y, 0.0) if sim.sitl.local_origin is LocalOrigin.SPAWN else (0, 0, 0)
            setup = VehicleSetup(
                vehicle_id=entry.id,
                index=entry.index,
                slot=slot,
                geodetic=config.fleet.origin,
                local_origin_enu=tuple(float(c) for c in origin),  # type: ignore[arg-type]
                param_overrides=dict(sim.sitl.params),
                signing_key=sim.sitl.signing_key,
                unsigned_allowed=allowed,
                role=entry.role.value,
                quirks=Quirks(
                    boot_offset_s=sim.sitl.boot_offsets_s.get(entry.id, 0.0),
                    home_alt_offset_m=sim.sitl.home_alt_offsets_m.get(entry.id, 0.0),
                    commander_delay_s=sim.sitl.commander_delay_s,
                    missed_param_echoes=sim.sitl.missed_param_echoes,
                    refused_lands=sim.sitl.refused_lands,
                ),
            )
            self.vehicles.append(EmulatedPx4(setup, self.plant, time_base))
        self._errors_logged: set[str] = set()
        self.snapshot()

    def make_links(self, endpoints: Sequence[VehicleEndpoints]) -> list[tuple[Link, tuple]]:
        """Links of every vehicle (API first, then GCS), with the address each must bind."""
        out = []
        for v, e in zip(self.vehicles, endpoints, strict=True):
            phase = v.slot * self.tick_us  # spread the fleet's streams over the ticks
            api = Link("api", v.sysid, e.peer, v.receive, v.counters)
            v.add_link(api, ONBOARD_RATES_HZ, phase)
            out.append((api, e.bind))
            if e.gcs_bind is not None:
                gcs = Link("gcs", v.sysid, e.gcs_peer, v.receive, v.counters)
                v.add_link(gcs, GCS_RATES_HZ, phase)
                out.append((gcs, e.gcs_bind))
        return out

    @property
    def now(self) -> float:
        return self.now_us / 1e6

    def snapshot(self) -> Snapshot:
        origins = np.array([v.local.origin_enu for v in self.vehicles], dtype=float)
        snap = Snapshot(self.plant, self.wind, origins, self.config.fleet.origin, self.now_us)
        for v in self.vehicles:
            v.last_snapshot = snap
        return snap

    def _guard(self, v: EmulatedPx4, what: str, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:
            v.counters.inc("internal_error")
            key = f"{v.setup.vehicle_id}:{what}"
            if key not in self._errors_logged:
                self._errors_logged.add(key)
                log.exception("vehicle %s: internal error in %s", v.setup.vehicle_id, what)

    def wait_for_mission_zero(self) -> None:
        """Calm air until :meth:`set_mission_zero` (``--mission-zero stdin``)."""
        if not self._zero_told:
            self.mission_zero_s = None

    def set_mission_zero(self, bridge_s: float) -> bool:
        """Mission time 0 is bridge time ``bridge_s`` from now on; once only (the wind's clock
        must not jump). False, with a warning, when refused or too late for the wind's start."""
        if self._zero_told:
            if bridge_s != self.mission_zero_s:
                log.warning(
                    "mission zero already %.6f s; %.6f s ignored", self.mission_zero_s, bridge_s
                )
            return False
        self._zero_told = True
        self.mission_zero_s = bridge_s
        start = getattr(self.wind_field, "start_s", 0.0)
        log.info(
            "mission zero at bridge time %.6f s (wind from %.3f s)", bridge_s, bridge_s + start
        )
        late = self.now - (bridge_s + start)
        if late > 0.0 and not isinstance(self.wind_field, CalmAir):
            log.warning("mission zero came %.3f s after the wind was due: it starts now", late)
            return False
        return True

    def serve_inboxes(self) -> None:
        """Handle what arrived, at the current instant, without advancing time (lockstep waits:
        a companion setting up before its first answer gets its acks and parameters now)."""
        for v in self.vehicles:
            if v.inbox:
                self._guard(v, "receive", v.process_inbox, self.now_us)

    def step(self, emit: bool = True, tick_links: dict[int, Link] | None = None) -> None:
        """Advance one tick; ``tick_links`` (slot → link) adds the lockstep tick there."""
        before = self.now_us
        for v in self.vehicles:
            self._guard(v, "receive", v.process_inbox, before)
        for v in self.vehicles:
            self._guard(v, "update", v.update, self.dt)
        zero = self.mission_zero_s
        mission_t = -math.inf if zero is None else before / 1e6 - zero
        wind = self.wind_field.sample(mission_t, self.plant.position, self.plant.velocity)
        self.wind = np.asarray(wind, dtype=float)
        self.plant.step(self.dt, self.wind)
        self.now_us = before + self.tick_us
        self.ticks += 1
        for v in self.vehicles:
            self._guard(v, "commander", v.after_step, self.now_us)
        if self.truth is not None and self.truth.due(self.now_us):
            self.truth.record(self.now_us, self.vehicles, self.plant, self.wind)
        if emit:
            self.emit(tick_links)

    def emit(self, tick_links: dict[int, Link] | None = None) -> Snapshot:
        snap = self.snapshot()
        for v in self.vehicles:
            link = tick_links.get(v.slot) if tick_links is not None else None
            self._guard(v, "emit", v.emit, snap, link)
        return snap

    def record_initial(self) -> None:
        """The t = 0 sample of the ground truth (before the first step)."""
        if self.truth is not None and self.truth.due(self.now_us):
            self.truth.record(self.now_us, self.vehicles, self.plant, self.wind)
