"""The fleet file of a topology: same keys, with each vehicle's endpoints in its namespace.

For vehicle k (keys preserved otherwise; written with the sweep's TOML writer):

- ``mesh = "<198.18.0.(k+1)>:<its port>"``: the companion's mesh socket on the impaired link;
- ``mavlink = "udpin:<ns end of its autopilot link>:<its port>"`` and
  ``[sitl.endpoints.<id>] bind = "<root end>:<bridge port>"``: sitl-bridge, in the root
  namespace, serves that vehicle on its own point-to-point link (``udpout`` is mirrored);
- ``[mesh] delay_ms / jitter_ms / seed`` from the topology's :class:`Impairment` (the delay
  stage: this kernel has no netem);
- a loopback ``[mqtt] url`` is pointed at :attr:`MeshTopology.host_address` (loopback inside a
  namespace is the namespace's own); the broker must listen there or on 0.0.0.0;
- relative ``*_file`` paths become absolute, so the copy reads the same keys.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit, urlunsplit

from companion.config import ConfigError, parse_fleet_config
from companion.link.url import LinkError, parse_link_url
from companion.mesh import parse_mesh_section
from sitl_bridge.config import load_simulation_config
from sitl_bridge.impairment.impair import Impairment
from sitl_bridge.impairment.system import ImpairmentError


class TopologyView(Protocol):
    """What a fleet file needs to know of the namespaces it is derived for.

    :class:`sitl_bridge.impairment.topology.MeshTopology` provides it; the topology writes its
    fleet files through this module, never the other way round (no import cycle).
    """

    vehicles: tuple[str, ...]
    impairment: Impairment
    autopilot_link: bool
    run_id: str | None
    mesh_net: Any

    def mesh_ip(self, vehicle: str | int) -> str: ...
    def autopilot_ip(self, vehicle: str | int) -> str: ...
    def root_ip(self, vehicle: str | int) -> str: ...
    @property
    def host_address(self) -> str: ...


PATH_KEYS = {"key_file", "password_file", "ca_file", "cert_file", "signing_key_file"}
_LOOPBACK = {"127.0.0.1", "localhost", "::1"}
_BRIDGE_BASE_PORT = 14580  # SitlSection.bind_base_port's default (PX4 SITL's)


def derive_fleet(topo: TopologyView, data: dict, base_dir: Path | None = None) -> dict:
    """A copy of ``data`` (a parsed fleet TOML) for ``topo``; raises one-line errors."""
    data = copy.deepcopy(data)
    try:
        config = parse_fleet_config(copy.deepcopy(data))
    except ConfigError as exc:
        raise ImpairmentError(f"fleet file: {exc}") from None
    missing = [vid for vid in config.ids if vid not in topo.vehicles]
    if missing:
        raise ImpairmentError(f"vehicles {', '.join(missing)} are not in the topology")
    if base_dir is not None:
        _absolute_paths(data, base_dir)
    for raw, v in zip(data["vehicles"], config.vehicles, strict=True):
        raw["mesh"] = f"{topo.mesh_ip(v.id)}:{v.mesh_address[1]}"
        if topo.autopilot_link:
            _autopilot(topo, data, raw, v.id, v.index, v.mavlink_url)
    mesh = data.setdefault("mesh", {})
    imp = topo.impairment
    mesh["delay_ms"], mesh["jitter_ms"], mesh["seed"] = imp.delay_ms, imp.jitter_ms, imp.seed
    mqtt = data.get("mqtt")
    if topo.autopilot_link and isinstance(mqtt, dict) and isinstance(mqtt.get("url"), str):
        mqtt["url"] = _off_loopback(mqtt["url"], topo.host_address)
    try:
        check = parse_fleet_config(copy.deepcopy(data))
        parse_mesh_section(check)
        load_simulation_config(check)  # [sitl.endpoints] as the bridge will read them
    except ConfigError as exc:
        raise ImpairmentError(f"derived fleet file: {exc}") from None
    return data


def write_fleet_file(topo: TopologyView, source: Path | dict, target: Path) -> Path:
    """Derive from a fleet file (or its parsed dict) and write it to ``target``."""
    from sitl_bridge.toml_write import dumps

    if isinstance(source, dict):
        data, base, origin = source, None, "a generated fleet"
    else:
        source = Path(source)
        data, base, origin = tomllib.loads(source.read_text()), source.parent, str(source)
    derived = derive_fleet(topo, data, base)
    header = (
        f"{origin} for network namespaces of run {topo.run_id} (sitl_bridge.impairment); "
        f"mesh {topo.mesh_net}, impairment {topo.impairment}"
    )
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(dumps(derived, header=header))
    return target


def _autopilot(topo: TopologyView, data: dict, raw: dict, vid: str, k: int, url_text: str) -> None:
    try:
        url = parse_link_url(url_text)
    except LinkError as exc:
        raise ImpairmentError(f"vehicle {vid}: {exc}") from None
    sitl = data.setdefault("sitl", {})
    endpoint = sitl.setdefault("endpoints", {}).setdefault(vid, {})
    if url.scheme == "udpin":  # the companion listens in its namespace, the bridge sends there
        raw["mavlink"] = f"udpin:{topo.autopilot_ip(vid)}:{url.port}"
        bind = endpoint.get("bind")
        port = int(str(bind).rpartition(":")[2]) if bind else None
        port = port or int(sitl.get("bind_base_port", _BRIDGE_BASE_PORT)) + k
    elif url.scheme == "udpout":  # the companion sends to the bridge, which answers
        raw["mavlink"] = f"udpout:{topo.root_ip(vid)}:{url.port}"
        port = url.port
    else:
        raise ImpairmentError(
            f"vehicle {vid}: mavlink {url_text!r} is not UDP; a namespaced companion reaches "
            "sitl-bridge over UDP only"
        )
    endpoint["bind"] = f"{topo.root_ip(vid)}:{port}"
    peer = endpoint.get("peer")
    if isinstance(peer, str) and peer.strip().lower() != "none":
        endpoint["peer"] = f"{topo.autopilot_ip(vid)}:{peer.rpartition(':')[2]}"


def _off_loopback(url: str, host: str) -> str:
    parts = urlsplit(url)
    if parts.hostname not in _LOOPBACK:
        return url
    netloc = host if parts.port is None else f"{host}:{parts.port}"
    if parts.username:
        netloc = f"{parts.username}{':' + parts.password if parts.password else ''}@{netloc}"
    return urlunsplit(parts._replace(netloc=netloc))


def _absolute_paths(node: Any, base: Path) -> None:
    if isinstance(node, dict):
        for key, value in node.items():
            if key in PATH_KEYS and isinstance(value, str):
                path = Path(value).expanduser()
                if not path.is_absolute():
                    node[key] = str((base / path).resolve())
            else:
                _absolute_paths(value, base)
    elif isinstance(node, list):
        for item in node:
            _absolute_paths(item, base)
