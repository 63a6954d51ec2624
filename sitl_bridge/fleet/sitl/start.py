"""Before ``fleet sitl`` starts a process: refusals, the effective fleet file, ports, mission 0.

:func:`start_run` refuses everything refusable (unknown ``--kill`` vehicle, a start rule the
harness cannot line up, ports in use) before the run directory is created.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import re
import socket
import tomllib
from pathlib import Path

from companion.config import ConfigError, FleetConfig, load_fleet_config
from companion.settings import StartRule, parse_link_section
from sitl_bridge.fleet.sitl.run import _PATH_KEYS, SitlError, SitlOptions, SitlRun


def effective_config(
    source: Path, out: Path, overrides: tuple[tuple[str, str, object], ...] = ()
) -> Path:
    """The fleet file the processes read: the source, or a copy with ``overrides`` in ``out``.

    Relative secret paths are made absolute so the copy reads the same keys.
    """
    if not overrides:
        return source
    from sitl_bridge.toml_write import dumps

    data = tomllib.loads(source.read_text())
    for section, key, value in overrides:
        data.setdefault(section, {})[key] = value
    for table in (
        data.get("mesh", {}),
        data.get("mqtt", {}),
        data.get("link", {}),
        data.get("sitl", {}),
    ):
        for key in _PATH_KEYS & set(table):
            path = Path(table[key]).expanduser()
            if not path.is_absolute():
                table[key] = str((source.parent / path).resolve())
    target = out / "fleet.toml"
    changed = ", ".join(f"[{section}] {key} = {value!r}" for section, key, value in overrides)
    target.write_text(dumps(data, header=f"fleet sitl: {source} with {changed}"))
    return target


def mission_offset_s(config: FleetConfig) -> float | None:
    """Bridge time of mission time 0: ``start_at_s`` on the autopilot clock; None when the
    companions agree it over the mesh (``start = "fleet"``: :func:`agreed_offset_s`)."""
    link = parse_link_section(config)
    if link.start is StartRule.FLEET:
        return None
    if link.start is not StartRule.AUTOPILOT_CLOCK:
        raise ConfigError(
            'link.start: fleet sitl needs start = "autopilot_clock" or "fleet" so every '
            "companion starts on the same simulated tick"
        )
    return link.start_at_s


_AGREED = re.compile(r"fleet start agreed: mission time 0 at fleet time ([0-9.]+)")


def agreed_offset_s(run: SitlRun) -> float | None:
    """``start = "fleet"``: bridge time of the start the companions agreed. Lockstep: the first
    companion's log line against the bridge's fixed epoch (exact). Real time: the first flying
    row of a flight log, its state's boot stamp less the autopilot's boot offset minus its
    mission time (the bridge's clock may lag the wall clock under load, so no Unix base)."""
    from sitl_bridge.autopilot.timesync import LOCKSTEP_EPOCH_UNIX_US

    if not run.options.lockstep:
        return _offset_from_flight_logs(run)
    for child in run.children.values():
        with contextlib.suppress(OSError):
            match = _AGREED.search(child.log.read_text(errors="replace"))
            if match:
                return float(match.group(1)) - LOCKSTEP_EPOCH_UNIX_US / 1e6
    return None


def _offset_from_flight_logs(run: SitlRun) -> float | None:
    from sitl_bridge.config import load_simulation_config

    boot = load_simulation_config(run.config).sitl.boot_offsets_s
    for vid, child in run.children.items():
        for path in sorted(child.flight_log_dir.glob(f"{vid}-*.csv")):
            if path.name.endswith(".events.csv"):
                continue
            with contextlib.suppress(OSError, ValueError, KeyError), path.open() as fh:
                for row in csv.DictReader(fh):
                    if row["mode"] == "flying":
                        bridge_s = float(row["state_boot_ms"]) / 1000.0 - boot.get(vid, 0.0)
                        return bridge_s - float(row["t"])
    return None


def fleet_ports(config: FleetConfig) -> dict[str, dict[str, tuple[str, int]]]:
    """Per vehicle, the UDP ports of a run as the bridge resolves them: its API (and GCS) link,
    the companion's ``udpin`` port, the mesh port."""
    from sitl_bridge.bridge.endpoints import resolve_endpoints
    from sitl_bridge.config import load_simulation_config

    sitl = load_simulation_config(config).sitl
    endpoints = {
        e.vehicle_id: e for e in resolve_endpoints(config, sitl, config.vehicles, sitl.gcs)
    }
    out: dict[str, dict[str, tuple[str, int]]] = {}
    for v in config.vehicles:
        e = endpoints[v.id]
        ports = {"bridge": (e.bind[0], e.bind[1])}
        if e.gcs_bind is not None:
            ports["gcs"] = (e.gcs_bind[0], e.gcs_bind[1])
        scheme, _, rest = v.mavlink_url.partition(":")
        if scheme in ("udpin", "udp"):
            host, _, port = rest.rpartition(":")
            ports["companion"] = (host, int(port))
        ports["mesh"] = (v.mesh_address[0], v.mesh_address[1])
        out[v.id] = ports
    return out


def ports_in_use(config: FleetConfig) -> list[str]:
    """UDP ports of the fleet still bound by someone (after teardown there should be none),
    resolved as the bridge does (per-vehicle endpoints, ``udpout`` links, the GCS links)."""
    busy = []
    for vid, ports in fleet_ports(config).items():
        for host, port in ports.values():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind((host, port))
                except OSError as exc:
                    if exc.errno != errno.EADDRNOTAVAIL:  # a namespace's address, gone with it
                        busy.append(f"{vid} {host}:{port}")
    return busy


def start_run(config_path: Path, options: SitlOptions) -> SitlRun:
    # Everything that can be refused is refused before the run directory is created.
    source = load_fleet_config(config_path)
    if options.autopilot == "px4":
        from sitl_bridge.fleet.sitl.px4 import check_options

        check_options(source, options)
    else:
        mission_offset_s(source)
    known = set(source.ids)
    for vid, _ in options.kill:
        if vid not in known:
            raise ConfigError(
                f"--kill: unknown vehicle {vid!r} (vehicles: {', '.join(source.ids)})"
            )
    busy = ports_in_use(source)
    if busy:
        raise SitlError(f"ports already in use: {', '.join(busy)}")
    options.out.mkdir(parents=True, exist_ok=True)
    overrides = options.overrides
    if options.mqtt_url is not None:
        overrides = (*overrides, ("mqtt", "url", options.mqtt_url))
    path = effective_config(config_path, options.out, overrides)
    config = load_fleet_config(path) if path != config_path else source
    if options.autopilot != "px4":
        mission_offset_s(config)
    return SitlRun(config, path, options)
