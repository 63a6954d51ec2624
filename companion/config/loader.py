"""TOML -> :class:`FleetConfig`, checking everything a vehicle will rely on in flight."""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any, TypeVar

from companion.config.reader import ConfigError, TableReader
from companion.config.schema import (
    AsmcGains,
    CommandLimits,
    ControllerKind,
    ControllerSection,
    FleetConfig,
    FleetSection,
    MeshSection,
    MissionSection,
    NeighbourFeedforward,
    PidGains,
    Role,
    SgasmcGains,
    VehicleEntry,
)
from companion.control import mission as m
from companion.control.graph import InteractionGraph
from companion.frames import GeodeticOrigin

SUBSYSTEM_SECTIONS = (
    "sim",
    "wind",
    "airframe",
    "sitl",
    "mqtt",
    "safety",
    "link",
    "recorder",
    "health",
)
"""Top-level tables owned by one subsystem each, kept raw here and validated by that subsystem's
own parser (``sitl_bridge.config``, the mesh, the MQTT bus, ...); ``fleet check`` runs them all."""

PX4_SITL_COMPANION_PORT = 14540

_T = TypeVar("_T")


def load_fleet_config(path: str | Path) -> FleetConfig:
    """Read and validate a fleet file; every problem is a one-line :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    try:
        return parse_fleet_config(data, source=path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def parse_fleet_config(data: dict[str, Any], source: Path | None = None) -> FleetConfig:
    root = TableReader(data, "")
    extra: dict[str, Any] = {}
    fleet = _fleet(root.table("fleet", required=True))
    controller = _controller(root.table("controller"))
    mesh = _mesh(root.table("mesh"))
    if root.has("mesh"):
        extra["mesh"] = root.raw("mesh")
    vehicles = _vehicles(root.table_list("vehicles", required=True), mesh)
    leaders = [v.id for v in vehicles if v.role is Role.LEADER]
    mission = _mission(root.table("mission", required=True), leaders)
    for name in SUBSYSTEM_SECTIONS:
        if root.has(name):
            raw = root.raw(name)
            if not isinstance(raw, dict):
                raise ConfigError(f"{name}: expected a table")
            extra[name] = raw
    root.done()
    config = FleetConfig(source, fleet, controller, mesh, mission, vehicles, extra)
    build_graph(config)  # refuse graphs that break Assumption 1 now, not in flight
    return config


def build_graph(config: FleetConfig) -> InteractionGraph:
    return InteractionGraph.from_neighbours(
        config.ids,
        [v.id for v in config.leaders],
        {v.id: v.neighbours for v in config.vehicles},
    )


def build_mission(config: FleetConfig) -> m.Mission:
    sec = config.mission
    vl = m.VirtualLeader(sec.start, sec.yaw_rad, sec.segments, sec.duration_s)
    return m.Mission(vl, m.FormationSchedule([v.id for v in config.leaders], sec.formations))


# --- sections ------------------------------------------------------------------------------


def _fleet(r: TableReader) -> FleetSection:
    name = r.string("name")
    if not all(c.isalnum() or c in "-_" for c in name):
        r.fail(
            "name",
            f"use letters, digits, '-' and '_' only (it is an MQTT topic level), got {name!r}",
        )
    safety = r.number("safety_distance_m", positive=True)
    o = r.table("origin")
    origin = GeodeticOrigin(
        lat_deg=o.number("lat_deg", GeodeticOrigin.lat_deg, minimum=-90.0, maximum=90.0),
        lon_deg=o.number("lon_deg", GeodeticOrigin.lon_deg, minimum=-180.0, maximum=180.0),
        alt_m=o.number("alt_m", GeodeticOrigin.alt_m),
    )
    o.done()
    r.done()
    return FleetSection(name, safety, origin)


def _controller(r: TableReader) -> ControllerSection:
    d = ControllerSection()
    kind = ControllerKind(r.string("kind", d.kind.value, choices=[k.value for k in ControllerKind]))
    rate = r.number("rate_hz", d.rate_hz, minimum=1.0, maximum=500.0)
    lam = r.per_axis("lambda", list(d.sliding_lambda), positive=True)
    avoid = r.boolean("collision_avoidance", d.collision_avoidance)
    ff = NeighbourFeedforward(
        r.string(
            "neighbour_feedforward",
            d.neighbour_feedforward.value,
            choices=[k.value for k in NeighbourFeedforward],
        )
    )

    sgasmc = _numbers(r, "sgasmc", SgasmcGains, alpha=_POS, beta=_POS, k0=_NON_NEG)
    asmc = _numbers(
        r, "asmc", AsmcGains,
        adaptation_rate=_POS, epsilon=_POS, boundary_layer=_POS, k_min=_POS, k0=_NON_NEG,
    )  # fmt: skip
    pid = _numbers(
        r, "pid", PidGains,
        kp=_POS, ki=_NON_NEG, kd=_NON_NEG, derivative_filter_s=_POS, integral_limit=_POS,
    )  # fmt: skip
    limits = _numbers(
        r, "limits", CommandLimits,
        max_acc_xy_m_s2=_POS, max_acc_up_m_s2=_POS, max_acc_down_m_s2={**_POS, "maximum": 9.0},
        max_yaw_rate_rad_s=_POS, max_yaw_acc_rad_s2=_POS,
    )  # fmt: skip
    drag = r.vector("drag_compensation", 3, list(d.drag_per_s), non_negative=True)
    if max(drag) > 10.0:
        r.fail("drag_compensation", f"at most 10 /s per axis, got {list(drag)}")
    r.done()
    return ControllerSection(kind, rate, lam, avoid, ff, sgasmc, asmc, pid, limits, drag)


_POS = MappingProxyType({"positive": True})
_NON_NEG = MappingProxyType({"non_negative": True})


def _numbers(r: TableReader, name: str, cls: type[_T], **bounds: Mapping[str, Any]) -> _T:
    """Sub-table ``name`` of numbers -> ``cls``: each key defaults to ``cls()``'s field, read in
    the order given with its ``bounds``; unknown keys are errors."""
    table, default = r.table(name), cls()
    values = {key: table.number(key, getattr(default, key), **b) for key, b in bounds.items()}
    table.done()
    return cls(**values)


def _mesh(r: TableReader) -> MeshSection:
    """Addresses only; the mesh validates its other keys (key file, timeouts) itself."""
    d = MeshSection()
    return MeshSection(
        r.string("host", d.host), r.integer("base_port", d.base_port, minimum=1024, maximum=65000)
    )


def _vehicles(tables: list[TableReader], mesh: MeshSection) -> tuple[VehicleEntry, ...]:
    if not tables:
        raise ConfigError("vehicles: the fleet has no vehicles ([[vehicles]] tables)")
    seen: set[str] = set()
    out = []
    for index, r in enumerate(tables):
        vid = r.string("id")
        if not all(c.isalnum() or c in "-_" for c in vid):
            r.fail("id", f"use letters, digits, '-' and '_' only, got {vid!r}")
        if vid in seen:
            r.fail("id", f"duplicate vehicle id {vid!r}")
        seen.add(vid)
        role = Role(r.string("role", choices=[x.value for x in Role]))
        neighbours = r.string_list("neighbours", [])
        initial = r.vector("initial", (3, 4))
        if len(initial) == 3:
            initial = (*initial, 0.0)
        if initial[2] < 0.0:
            r.fail("initial", f"z must be >= 0 (ENU, up), got {initial[2]:g}")
        url = r.string("mavlink", f"udpin:0.0.0.0:{PX4_SITL_COMPANION_PORT + index}")
        _check_mavlink_url(r, url)
        mesh_addr = _mesh_address(r, mesh, index)
        r.done()
        out.append(VehicleEntry(vid, role, neighbours, initial, index, url, mesh_addr))  # type: ignore[arg-type]
    ports = {}
    for v in out:
        if v.mesh_address in ports:
            raise ConfigError(
                f"vehicle {v.id}: mesh address {v.mesh_address[0]}:{v.mesh_address[1]} "
                f"is also {ports[v.mesh_address]}'s"
            )
        ports[v.mesh_address] = v.id
    return tuple(out)


def _check_mavlink_url(r: TableReader, url: str) -> None:
    from companion.link.url import LinkError, parse_link_url

    try:
        parse_link_url(url)
    except LinkError as exc:
        r.fail("mavlink", str(exc))


def _mesh_address(r: TableReader, mesh: MeshSection, index: int) -> tuple[str, int]:
    if not r.has("mesh"):
        return mesh.host, mesh.base_port + index
    text = r.string("mesh")
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        r.fail("mesh", f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _mission(r: TableReader, leaders: list[str]) -> MissionSection:
    duration = r.number("duration_s", positive=True)
    start = r.vector("start", 3, [0.0, 0.0, 0.0])
    yaw = r.number("yaw_rad", 0.0)
    segments = tuple(_segment(s, duration) for s in r.table_list("segments"))
    for a, b in itertools.pairwise(segments):
        if b.start_s < a.start_s:
            raise ConfigError(
                "mission.segments: list segments in time order "
                f"(start_s {b.start_s:g} after {a.start_s:g})"
            )
    formation_tables = r.table_list("formations", required=True)
    if not formation_tables:
        raise ConfigError("mission.formations: at least one formation is needed")
    formations = tuple(_formation(f, leaders, len(formation_tables) > 1) for f in formation_tables)
    if formations[0].start_s != 0.0:
        raise ConfigError("mission.formations[0].start_s: the first formation must start at 0")
    for a, b in itertools.pairwise(formations):
        if b.start_s < a.start_s + a.transition_s:
            raise ConfigError(f"mission.formations: {b.name!r} starts before {a.name!r} is reached")
    r.done()
    section = MissionSection(duration, start, yaw, segments, formations)  # type: ignore[arg-type]
    _check_segment_fit(section)
    return section


def _segment(r: TableReader, duration: float) -> m.Segment:
    kind = r.string("kind", choices=["hold", "takeoff", "goto", "land", "lemniscate"])
    start = r.number("start_s", non_negative=True, maximum=duration)
    seg: m.Segment
    if kind == "hold":
        seg = m.Hold(start)
    elif kind == "takeoff":
        seg = m.Takeoff(
            start, r.number("altitude_m", positive=True), r.number("duration_s", positive=True)
        )
    elif kind == "goto":
        seg = m.Goto(start, r.vector("position_m", 3), r.number("duration_s", positive=True))  # type: ignore[arg-type]
    elif kind == "land":
        seg = m.Land(start, r.number("duration_s", positive=True))
    else:
        seg = m.Lemniscate(
            start,
            r.vector("size_m", 3, non_negative=True),  # type: ignore[arg-type]
            r.number("period_s", positive=True),
            r.number("ramp_s", 0.0, non_negative=True),
        )
    r.done()
    return seg


def _check_segment_fit(sec: MissionSection) -> None:
    """Each timed segment must finish before the next one starts."""
    for k, seg in enumerate(sec.segments):
        end = sec.segments[k + 1].start_s if k + 1 < len(sec.segments) else sec.duration_s
        need = getattr(seg, "duration_s", 0.0)
        if isinstance(seg, m.Lemniscate):
            need = 2.0 * seg.ramp_s
        if seg.start_s + need > end + 1e-9:
            raise ConfigError(
                f"mission.segments[{k}] ({type(seg).__name__.lower()}): needs "
                f"{need:g} s but only {end - seg.start_s:g} s remain before the next "
                "segment or the end"
            )


def _formation(r: TableReader, leaders: list[str], several: bool) -> m.Formation:
    name = r.string("name")
    start = r.number("start_s", non_negative=True)
    transition = r.number("transition_s", 0.0, non_negative=True)
    if r.has("offsets"):
        o = r.table("offsets")
        offsets = {}
        for lid in leaders:
            vec = o.vector(lid, (3, 4))
            offsets[lid] = (*vec, 0.0) if len(vec) == 3 else vec
        o.done()
    else:
        shape = r.string("shape", choices=["polygon", "tetrahedron"])
        radius = r.number("radius_m", positive=True)
        if shape == "tetrahedron":
            if len(leaders) != 4:
                r.fail("shape", f"a tetrahedron needs 4 leaders, the fleet has {len(leaders)}")
            arr = m.tetrahedron_offsets(radius)
        else:
            arr = m.polygon_offsets(len(leaders), radius, r.number("phase_rad", 0.0))
        offsets = {lid: tuple(float(x) for x in arr[k]) for k, lid in enumerate(leaders)}
    r.done()
    return m.Formation(name, start, transition, offsets)  # type: ignore[arg-type]
