"""The simulator's own sections of a fleet file: ``[sim]``, ``[wind]``, ``[airframe]``, ``[sitl]``.

Kept apart from :mod:`companion.config` so a companion computer never needs to know about the
simulated world, while ``fleet check`` still validates every key of the file.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from enum import StrEnum

from companion.config import ConfigError, FleetConfig, TableReader
from companion.config.files import read_small_file, user_path


class PlantKind(StrEnum):
    SIX_DOF = "six_dof"
    """Rigid body, rotors, PX4-like cascade (the default)."""
    REDUCED = "reduced"
    """The paper's reduced tracking model (eqs. 10-13): ideal attitude, double integrator."""


class WindModel(StrEnum):
    NONE = "none"
    VON_KARMAN = "von_karman"


@dataclass(frozen=True)
class SimSection:
    plant: PlantKind = PlantKind.SIX_DOF
    """Which plant ``fleet sim`` flies."""
    physics_hz: float = 1000.0
    """Rigid-body integration and rate-loop frequency."""
    record_hz: float = 50.0
    """Rows per vehicle per second in ``states.csv``."""
    settle_s: float = 10.0
    """Steady-state metrics (``*_rms_m``) skip the first ``settle_s`` seconds of convergence."""
    airborne_altitude_m: float = 0.05
    """A vehicle counts as airborne above this height (separation is scored only then)."""
    state_noise_m: float = 0.0
    """Standard deviation of white position noise added to what controllers see (0 = truth)."""
    seed: int = 0
    """Seed for everything random in a run that ``[wind]`` does not seed itself."""
    mesh_loss: float = 0.0
    """Probability that one tick's packet of a vehicle is lost to one receiver (independently
    per sender, receiver and tick): each vehicle's safety filter then hears its own view, the
    older state of a lost packet aged. 0 with no ``silent_vehicle``: every packet arrives."""
    silent_vehicle: str = ""
    """Id of a vehicle whose companion dies at ``silent_from_s`` ("" = none): it sends nothing
    more, its autopilot flies the last setpoint for ``[link] offboard_loss_timeout_s``, then the
    ``[link] offboard_loss_action`` failsafe (``sitl_bridge.fleet.silent``)."""
    silent_from_s: float = 0.0
    """Mission time the ``silent_vehicle``'s companion dies, s."""


@dataclass(frozen=True)
class WindSection:
    model: WindModel = WindModel.NONE
    """``von_karman`` or ``none``."""
    start_s: float = 0.0
    """Mission time the wind switches on (the paper: 45 s)."""
    ramp_s: float = 0.0
    """Fade-in time of the mean wind and gusts (0 = a step, as the paper)."""
    intensity: str = "light"
    """MIL-F-8785C level ``light`` | ``moderate`` | ``severe`` (W20 = 15 / 30 / 45 kt)."""
    sigma_m_s: tuple[float, float, float] | None = None
    """Explicit gust intensities (u, v, w), overriding ``intensity``."""
    scale_length_m: tuple[float, float, float] | None = None
    """Explicit scale lengths (L_u, L_v, L_w), MIL-F-8785C convention, overriding altitude."""
    mean_speed_m_s: float | None = None
    """Mean wind at the vehicles; None = the MIL log profile of the intensity's W20."""
    mean_from_deg: float = 270.0
    """Compass direction the mean wind blows from (0 = north, 90 = east)."""
    reference_altitude_m: float = 1.5
    """Altitude at which scale lengths and intensities are evaluated for the fleet's field."""
    shared_field: bool = True
    """One frozen field advected past the whole fleet (correlated gusts) vs one per vehicle."""
    seed: int = 2025
    """Seed of the turbulence (same seed -> same gusts)."""


class ClockMode(StrEnum):
    REALTIME = "realtime"
    """Wall clock: physics stepped at ``realtime_rate_hz``, streams at PX4's rates."""
    LOCKSTEP = "lockstep"
    """Simulated time advances when every attached companion has answered (docs/lockstep.md)."""


class LocalOrigin(StrEnum):
    SPAWN = "spawn"
    """Each autopilot's LOCAL_POSITION_NED starts at its own spawn point, as a real PX4's EKF
    origin does (GPS_GLOBAL_ORIGIN says where that is)."""
    FLEET = "fleet"
    """Every autopilot's local frame is the fleet's world frame (origin at ``[fleet.origin]``)."""


Endpoint = tuple[str, int]


@dataclass(frozen=True)
class SitlEndpoints:
    """Per-vehicle overrides of the UDP endpoints (``[sitl.endpoints.<id>]``)."""

    bind: Endpoint | None = None
    """Where the API link listens (default bind_host:bind_base_port + index)."""
    peer: Endpoint | None = None
    """Where the API link sends (default: from the vehicle's ``mavlink`` URL)."""
    no_peer: bool = False
    """``peer = "none"``: only answer whoever sends to the link."""
    gcs_bind: Endpoint | None = None
    """Where the GCS link listens (default bind_host:gcs_bind_base_port + index)."""
    gcs_peer: Endpoint | None = None
    """Where the GCS link sends (default ``[sitl] gcs_peer``)."""


@dataclass(frozen=True)
class SitlSection:
    """``[sitl]``: how ``sitl-bridge`` exposes the emulated autopilots."""

    clock: ClockMode = ClockMode.REALTIME
    """Default clock when the command line names none."""
    realtime_rate_hz: float = 100.0
    """Bridge ticks per second in real time (physics, commander and streams); divides physics_hz."""
    bind_host: str = "127.0.0.1"
    """Address the vehicles' UDP endpoints bind (PX4 SITL binds every interface: "0.0.0.0")."""
    bind_base_port: int = 14580
    """Vehicle k's API link binds bind_base_port + k (PX4 SITL: 14580 + instance)."""
    companion_host: str = "127.0.0.1"
    """Where to send when a vehicle's ``mavlink`` URL listens on every interface (udpin:0.0.0.0)."""
    gcs: bool = False
    """Also open PX4's GCS link per vehicle (``--gcs`` turns it on too)."""
    gcs_bind_base_port: int = 18570
    """Vehicle k's GCS link binds gcs_bind_base_port + k."""
    gcs_peer: Endpoint = ("127.0.0.1", 14550)
    """Where every GCS link sends (QGroundControl's port)."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key of every vehicle at boot (from ``signing_key`` hex or
    ``signing_key_file``); None = unsigned until a SETUP_SIGNING."""
    unsigned_allowed: tuple[str, ...] = ("RADIO_STATUS", "ADSB_VEHICLE", "COLLISION")
    """Messages accepted unsigned once a key is set (PX4's list: HEARTBEAT is not on it)."""
    local_origin: LocalOrigin = LocalOrigin.SPAWN
    """Where each autopilot's local NED frame is anchored."""
    lockstep_timeout_s: float = 2.0
    """Wall time a lockstep companion may take to answer a tick before it is detached."""
    lockstep_start_timeout_s: float = 60.0
    """Wall time the first tick waits for every vehicle's companion to attach and answer."""
    lockstep_resend_s: float = 0.25
    """While waiting, the unanswered tick is re-sent this often (wall time)."""
    params: dict[str, float] = field(default_factory=dict)
    """``[sitl.params]``: boot values of PX4 parameters, for every vehicle."""
    px4_params: dict[str, int | float] = field(default_factory=dict)
    """``[sitl.px4_params]``: boot values only a real PX4 takes (``--autopilot px4``): its
    estimator and simulated sensors, which the emulated PX4 does not model. Any PX4 name."""
    endpoints: dict[str, SitlEndpoints] = field(default_factory=dict)
    """``[sitl.endpoints.<id>]``: per-vehicle endpoint overrides."""
    boot_offsets_s: dict[str, float] = field(default_factory=dict)
    """``[sitl.boot_offsets_s]``: vehicle id -> how much further its autopilot's boot clock
    reads than the bridge's (seconds, whole ms; real PX4 instances boot seconds apart). With
    ``--autopilot px4`` the real PX4s start that far apart (the largest offset first)."""
    home_alt_offsets_m: dict[str, float] = field(default_factory=dict)
    """``[sitl.home_alt_offsets_m]``: vehicle id -> its home (and EKF origin) this much above
    ``[fleet.origin]`` altitude (PX4 SIH's 489.4 m against a file's 488 m is 1.4)."""
    commander_delay_s: float = 0.0
    """Every autopilot decides mode changes and arming this long (simulated) after the
    request, as a loaded PX4 did (~3 s); 0 = at once."""
    missed_param_echoes: int = 0
    """Every autopilot loses its first this many parameter answers (a loaded PX4)."""
    refused_lands: int = 0
    """Every autopilot refuses its first this many LAND requests (a companion must retry)."""
    companion_nice: int = 5
    """``fleet sitl`` starts each companion this much nicer than itself (0-19). The bridge is the
    world (physics, autopilots): on drones they have their own hardware, so here it must not be
    starved by the companions; a companion that cannot keep up must say so and hold. At 0 on
    the 2-core box the paper fleet's companions starved the bridge for up to 0.9 s."""


@dataclass(frozen=True)
class SimulationConfig:
    sim: SimSection
    wind: WindSection
    airframe: dict[str, float]
    """Overrides of :class:`sitl_bridge.vehicle.params.QuadrotorParams` fields."""
    sitl: SitlSection = field(default_factory=SitlSection)
    """How ``sitl-bridge`` exposes the fleet."""


def load_simulation_config(config: FleetConfig) -> SimulationConfig:
    tables = config.subsystem_tables
    sim = _sim(TableReader(tables.get("sim", {}), "sim"), config)
    return SimulationConfig(
        sim,
        _wind(TableReader(tables.get("wind", {}), "wind")),
        _airframe(TableReader(tables.get("airframe", {}), "airframe")),
        _sitl(TableReader(tables.get("sitl", {}), "sitl"), config, sim),
    )


def _sim(r: TableReader, config: FleetConfig) -> SimSection:
    d = SimSection()
    plant = PlantKind(r.string("plant", d.plant.value, choices=[p.value for p in PlantKind]))
    physics = r.number("physics_hz", d.physics_hz, minimum=200.0, maximum=5000.0)
    out = SimSection(
        plant=plant,
        physics_hz=physics,
        record_hz=r.number("record_hz", d.record_hz, positive=True, maximum=physics),
        settle_s=r.number("settle_s", d.settle_s, non_negative=True),
        airborne_altitude_m=r.number("airborne_altitude_m", d.airborne_altitude_m, positive=True),
        state_noise_m=r.number("state_noise_m", d.state_noise_m, non_negative=True),
        seed=r.integer("seed", d.seed, minimum=0),
        mesh_loss=r.number("mesh_loss", d.mesh_loss, non_negative=True, maximum=0.99),
        silent_vehicle=r.string(
            "silent_vehicle", d.silent_vehicle, choices=["", *config.ids], non_empty=False
        ),
        silent_from_s=r.number("silent_from_s", d.silent_from_s, non_negative=True),
    )
    r.done()
    return out


def _wind(r: TableReader) -> WindSection:
    d = WindSection()
    model = WindModel(r.string("model", d.model.value, choices=[m.value for m in WindModel]))
    out = WindSection(
        model=model,
        start_s=r.number("start_s", d.start_s, non_negative=True),
        ramp_s=r.number("ramp_s", d.ramp_s, non_negative=True),
        intensity=r.string("intensity", d.intensity, choices=["light", "moderate", "severe"]),
        sigma_m_s=r.vector("sigma_m_s", 3, None, non_negative=True),  # type: ignore[arg-type]
        scale_length_m=r.vector("scale_length_m", 3, None, positive=True),  # type: ignore[arg-type]
        mean_speed_m_s=r.number("mean_speed_m_s", None, non_negative=True),
        mean_from_deg=r.number("mean_from_deg", d.mean_from_deg, minimum=-360.0, maximum=360.0),
        reference_altitude_m=r.number(
            "reference_altitude_m", d.reference_altitude_m, positive=True
        ),
        shared_field=r.boolean("shared_field", d.shared_field),
        seed=r.integer("seed", d.seed, minimum=0),
    )
    r.done()
    return out


def _airframe(r: TableReader) -> dict[str, float]:
    from sitl_bridge.vehicle.params import QuadrotorParams  # plain dataclass, no numba

    names = [f.name for f in dataclasses.fields(QuadrotorParams)]
    out = {}
    for name in names:
        if r.has(name):
            out[name] = r.number(name, positive=True)
    try:
        r.done()
    except ConfigError as exc:
        raise ConfigError(f"{exc}; airframe keys are QuadrotorParams fields") from None
    try:
        QuadrotorParams(**out)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"airframe: {exc}") from None
    return out


def _endpoint(r: TableReader, name: str, default=None) -> Endpoint | None:
    if not r.has(name):
        r.raw(name, None)
        return default
    text = r.string(name)
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        r.fail(name, f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _sitl(r: TableReader, config: FleetConfig, sim: SimSection) -> SitlSection:
    d = SitlSection()
    clock = ClockMode(r.string("clock", d.clock.value, choices=[c.value for c in ClockMode]))
    rate = r.number("realtime_rate_hz", d.realtime_rate_hz, minimum=20.0, maximum=1000.0)
    ratio = sim.physics_hz / rate
    if abs(ratio - round(ratio)) > 1e-9:
        r.fail("realtime_rate_hz", f"{rate:g} Hz must divide sim.physics_hz ({sim.physics_hz:g})")
    origin = LocalOrigin(
        r.string("local_origin", d.local_origin.value, choices=[o.value for o in LocalOrigin])
    )
    out = SitlSection(
        clock=clock,
        realtime_rate_hz=rate,
        bind_host=r.string("bind_host", d.bind_host),
        bind_base_port=r.integer("bind_base_port", d.bind_base_port, minimum=1024, maximum=65000),
        companion_host=r.string("companion_host", d.companion_host),
        gcs=r.boolean("gcs", d.gcs),
        gcs_bind_base_port=r.integer(
            "gcs_bind_base_port", d.gcs_bind_base_port, minimum=1024, maximum=65000
        ),
        gcs_peer=_endpoint(r, "gcs_peer", d.gcs_peer),  # type: ignore[arg-type]
        signing_key=_signing_key(r, config),
        unsigned_allowed=_unsigned_allowed(r, d.unsigned_allowed),
        local_origin=origin,
        lockstep_timeout_s=r.number(
            "lockstep_timeout_s", d.lockstep_timeout_s, minimum=0.05, maximum=600.0
        ),
        lockstep_start_timeout_s=r.number(
            "lockstep_start_timeout_s", d.lockstep_start_timeout_s, minimum=0.0, maximum=3600.0
        ),
        lockstep_resend_s=r.number(
            "lockstep_resend_s", d.lockstep_resend_s, minimum=0.01, maximum=60.0
        ),
        params=_sitl_params(r.table("params")),
        px4_params=_px4_params(r.table("px4_params")),
        endpoints=_sitl_endpoints(r.table("endpoints"), config),
        boot_offsets_s=_per_vehicle(r.table("boot_offsets_s"), config, 3600.0),
        home_alt_offsets_m=_per_vehicle(r.table("home_alt_offsets_m"), config, 1000.0),
        commander_delay_s=r.number("commander_delay_s", 0.0, non_negative=True, maximum=60.0),
        missed_param_echoes=r.integer("missed_param_echoes", 0, minimum=0, maximum=1000),
        refused_lands=r.integer("refused_lands", 0, minimum=0, maximum=1000),
        companion_nice=r.integer("companion_nice", d.companion_nice, minimum=0, maximum=19),
    )
    r.done()
    return out


def _per_vehicle(r: TableReader, config: FleetConfig, bound: float) -> dict[str, float]:
    """A table of numbers keyed by vehicle id, each within ±bound."""
    out = {vid: r.number(vid, minimum=-bound, maximum=bound) for vid in config.ids if r.has(vid)}
    try:
        r.done()
    except ConfigError as exc:
        raise ConfigError(f"{exc}; its keys are vehicle ids") from None
    return out


def _signing_key(r: TableReader, config: FleetConfig) -> bytes | None:
    from sitl_bridge.autopilot.signing import parse_key

    text = r.string("signing_key", None)
    path = r.string("signing_key_file", None)
    if text is not None and path is not None:
        r.fail("signing_key_file", "give signing_key or signing_key_file, not both")
    if path is not None:
        base = config.source.parent if config.source is not None else None
        file = user_path(r, "signing_key_file", path, base)
        data, _ = read_small_file(r, "signing_key_file", file)
        if len(data) == 32:
            return data
        text = data.decode("ascii", errors="replace")
        name = "signing_key_file"
    else:
        name = "signing_key"
    if text is None:
        return None
    try:
        return parse_key(text)
    except ValueError as exc:
        r.fail(name, str(exc))


def _unsigned_allowed(r: TableReader, default: tuple[str, ...]) -> tuple[str, ...]:
    from sitl_bridge.autopilot.signing import message_ids

    names = r.string_list("unsigned_allowed", list(default))
    for k, name in enumerate(names):
        try:
            message_ids([name])
        except KeyError:
            r.fail(f"unsigned_allowed[{k}]", f"unknown MAVLink message {name!r}")
    return tuple(n.upper() for n in names)


def _sitl_params(r: TableReader) -> dict[str, float]:
    from sitl_bridge.autopilot.params import ParamError, ParamStore, param_specs

    specs = param_specs()
    out = {}
    for spec in specs:
        if r.has(spec.name):
            if spec.name == "MAV_SYS_ID":
                r.fail(spec.name, "is the vehicle's index + 1 (its position in the file)")
            out[spec.name] = r.number(spec.name)
            try:
                ParamStore(specs, {spec.name: out[spec.name]})
            except ParamError as exc:
                r.fail(spec.name, str(exc).split(": ", 1)[-1])
    try:
        r.done()
    except ConfigError as exc:
        hint = "[sitl.params] keys are PX4 parameter names the bridge serves"
        raise ConfigError(f"{exc}; {hint}") from None
    return out


_PX4_PARAM_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")


def _px4_params(r: TableReader) -> dict[str, int | float]:
    """PX4 parameter names (upper case, at most 16 characters) to integers or finite floats;
    an integer stays an integer, as PX4's ``param set`` of an INT32 parameter needs."""
    out: dict[str, int | float] = {}
    for name in r.names():
        if not _PX4_PARAM_NAME.fullmatch(name):
            r.fail(name, "not a PX4 parameter name (upper case, digits, '_', at most 16)")
        if name == "MAV_SYS_ID":
            r.fail(name, "is the vehicle's index + 1 (its position in the file)")
        value = r.raw(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            r.fail(name, f"expected a number, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            r.fail(name, f"expected a finite number, got {value!r}")
        out[name] = value
    r.done()
    return out


def _sitl_endpoints(r: TableReader, config: FleetConfig) -> dict[str, SitlEndpoints]:
    out = {}
    for vid in config.ids:
        if not r.has(vid):
            continue
        t = r.table(vid)
        peer_text = t.raw("peer", None) if t.has("peer") else None
        no_peer = isinstance(peer_text, str) and peer_text.strip().lower() == "none"
        out[vid] = SitlEndpoints(
            bind=_endpoint(t, "bind"),
            peer=None if no_peer else _endpoint(t, "peer"),
            no_peer=no_peer,
            gcs_bind=_endpoint(t, "gcs_bind"),
            gcs_peer=_endpoint(t, "gcs_peer"),
        )
        t.done()
    try:
        r.done()
    except ConfigError as exc:
        raise ConfigError(f"{exc}; [sitl.endpoints] tables are named by vehicle id") from None
    return out
