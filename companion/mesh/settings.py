"""The ``[mesh]`` section of a fleet file, validated into :class:`MeshSettings`.

The fleet loader reads ``host`` and ``base_port`` (it derives every vehicle's mesh address from
them); everything else is read here, with the same one-line errors naming the key.
"""

from __future__ import annotations

import hashlib
import ipaddress
import stat
from dataclasses import dataclass, field
from pathlib import Path

from companion.config import FleetConfig, TableReader
from companion.config.files import read_small_file, user_path

_MIN_KEY, _MAX_KEY = 16, 64


@dataclass(frozen=True)
class MeshSettings:
    """How a vehicle's companion talks to the others (every field has a safe default)."""

    host: str
    """Default mesh host (from the loader's ``[mesh] host``)."""
    base_port: int
    """Vehicle k listens on base_port + k unless it sets ``mesh`` (from the loader)."""
    key: bytes = field(repr=False)
    """HMAC-SHA256 fleet key, 16-64 bytes. Never printed."""
    key_source: str
    """Where the key came from, for logs: ``key``, ``key_file <path>`` or ``default``."""
    key_is_default: bool
    """True when no key was configured and the public development key is in use: fine for SITL
    on loopback, never for flight (anyone who knows the fleet name can forge packets)."""
    rate_hz: float
    """Send rate; default the control rate. Rate limiting is on mission time, so lockstep
    stays deterministic; keep it equal to the control rate under lockstep."""
    timeout_s: float = 0.5
    """A vehicle not heard for this long (mission time) is declared lost."""
    stale_after_s: float = 0.25
    """Packets whose mission time is older than the receiver's clock by more than this are
    dropped; must not exceed ``timeout_s`` (a stale packet must not revive a lost vehicle)."""
    future_tolerance_s: float = 0.1
    """Packets stamped more than this ahead of the receiver's clock are dropped (clock offset
    between vehicles plus, under lockstep, one step of skew)."""
    replay_window: int = 64
    """Sequence numbers per sender remembered against replay (reordering up to this is fine)."""
    multicast: tuple[str, int] | None = None
    """IPv4 group and port: send once to the group instead of a unicast copy per vehicle."""
    delay_ms: float = 0.0
    """Receive-path delay stage, mean added delay (emulation: this kernel has no netem)."""
    jitter_ms: float = 0.0
    """Delay stage jitter: each datagram waits delay_ms ± U(jitter_ms); may reorder them."""
    seed: int = 0
    """Seed of the delay stage (the vehicle index is added so vehicles differ)."""
    hold_before_land_s: float = 5.0
    """Degradation: a follower that lost every leader it depends on holds this long, then lands."""
    resume_after_s: float = 0.5
    """Degradation: the vehicles it depends on must be back this long before it resumes (a
    flapping link must not toggle hold and formation at the packet rate)."""


def parse_mesh_section(config: FleetConfig) -> MeshSettings:
    """Validate ``[mesh]``; raises :class:`ConfigError` with one line naming the key."""
    r = TableReader(config.subsystem_tables.get("mesh", {}), "mesh")
    r.string("host", config.mesh.host)  # read by the loader; accepted here
    r.integer("base_port", config.mesh.base_port)
    key, source, default = _key(r, config)
    timeout = r.number("timeout_s", MeshSettings.timeout_s, positive=True, maximum=60.0)
    stale = r.number("stale_after_s", MeshSettings.stale_after_s, positive=True)
    if stale > timeout:
        r.fail("stale_after_s", f"must not exceed timeout_s ({timeout:g} s), got {stale:g}")
    future = r.number("future_tolerance_s", MeshSettings.future_tolerance_s, non_negative=True)
    window = r.integer("replay_window", MeshSettings.replay_window, minimum=8, maximum=4096)
    multicast = _multicast(r)
    rate = r.number("rate_hz", config.controller.rate_hz, minimum=1.0, maximum=500.0)
    delay = r.number("delay_ms", 0.0, non_negative=True, maximum=10_000.0)
    jitter = r.number("jitter_ms", 0.0, non_negative=True)
    if jitter > delay:
        r.fail("jitter_ms", f"must not exceed delay_ms ({delay:g}), got {jitter:g}")
    seed = r.integer("seed", 0, minimum=0)
    hold = r.number("hold_before_land_s", MeshSettings.hold_before_land_s, non_negative=True)
    resume = r.number("resume_after_s", MeshSettings.resume_after_s, non_negative=True)
    r.done()
    return MeshSettings(
        host=config.mesh.host,
        base_port=config.mesh.base_port,
        key=key,
        key_source=source,
        key_is_default=default,
        rate_hz=rate,
        timeout_s=timeout,
        stale_after_s=stale,
        future_tolerance_s=future,
        replay_window=window,
        multicast=multicast,
        delay_ms=delay,
        jitter_ms=jitter,
        seed=seed,
        hold_before_land_s=hold,
        resume_after_s=resume,
    )


def development_key(fleet_name: str) -> bytes:
    """The key used when none is configured: public, derived from the fleet name."""
    return hashlib.sha256(b"quadfleet-insecure-development-key:" + fleet_name.encode()).digest()


def _key(r: TableReader, config: FleetConfig) -> tuple[bytes, str, bool]:
    if r.has("key") and r.has("key_file"):
        r.fail("key_file", "set key or key_file, not both")
    if r.has("key"):
        text = r.string("key").strip()
        key = _hex(text)
        if key is None:
            r.fail("key", f"expected {2 * _MIN_KEY}-{2 * _MAX_KEY} hex digits")
        return key, "key", False
    if r.has("key_file"):
        base = Path(config.source).parent if config.source is not None else None
        path = user_path(r, "key_file", r.string("key_file"), base)
        return read_key_file(r, path), f"key_file {path}", False
    return development_key(config.fleet.name), "default", True


def read_key_file(r: TableReader, path: Path) -> bytes:
    """Hex (any length 16-64 bytes) or exactly 32 raw bytes; refuses files others may read."""
    data, st = read_small_file(r, "key_file", path)
    if st.st_mode & (stat.S_IROTH | stat.S_IWOTH):
        r.fail(
            "key_file",
            f"{path} is accessible to every user (mode {stat.S_IMODE(st.st_mode):04o}); "
            "chmod o-rwx it",
        )
    try:
        key = _hex(data.decode("ascii").strip())
    except UnicodeDecodeError:
        key = None
    if key is None and len(data) == 32:
        key = data
    if key is None:
        r.fail(
            "key_file",
            f"{path} holds neither {2 * _MIN_KEY}-{2 * _MAX_KEY} hex digits nor 32 raw bytes",
        )
    return key


def _hex(text: str) -> bytes | None:
    if len(text) % 2 or not _MIN_KEY * 2 <= len(text) <= _MAX_KEY * 2:
        return None
    try:
        return bytes.fromhex(text)
    except ValueError:
        return None


def _multicast(r: TableReader) -> tuple[str, int] | None:
    text = r.string("multicast", None)
    if text is None:
        return None
    host, _, port = text.rpartition(":")
    try:
        group = ipaddress.IPv4Address(host)
    except ValueError:
        r.fail("multicast", f"expected GROUP:PORT with an IPv4 group, got {text!r}")
    if not group.is_multicast:
        r.fail("multicast", f"{host} is not a multicast address (224.0.0.0/4)")
    if not port.isdigit() or not 1024 <= int(port) <= 65535:
        r.fail("multicast", f"port must be 1024-65535, got {port!r}")
    return str(group), int(port)
