"""The optional ``[mqtt]`` section of a fleet file, validated into :class:`MqttSettings`.

No ``[mqtt]`` table (or ``enabled = false``) means no operator bus: a companion flies without a
broker. Secrets are read here, at load time, so a bad path is one line before take-off rather
than a reconnect loop in flight.
"""

from __future__ import annotations

import stat
import string
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from urllib.parse import urlsplit

from companion.config import FleetConfig, TableReader
from companion.config.files import user_path

DEFAULT_CLIENT_ID = "quadfleet-{fleet}-{vehicle}"
_MIN_KEY, _MAX_KEY = 16, 64


class CommandAuth(StrEnum):
    """What an operator command must carry besides a valid shape."""

    NONE = "none"
    """Nothing: the broker's ACL alone decides who may command (docs/operator-bus.md)."""
    HMAC = "hmac"
    """An HMAC-SHA256 tag with the fleet's command key; unsigned or badly signed ones are
    refused with an error ack."""


@dataclass(frozen=True)
class MqttSettings:
    """How a companion reaches the operators' broker."""

    host: str
    """Broker host name or address (from ``url``)."""
    port: int
    """Broker port (from ``url``; default 1883, or 8883 for ``mqtts://``)."""
    tls: bool
    """``mqtts://``: TLS, verifying the broker's certificate (``ca_file`` or the system CAs)."""
    username: str | None = None
    """Broker user name; a template like ``client_id`` (``"{vehicle}"``: each drone logs in as
    itself, which is what the ACL in ``deploy/mosquitto.acl`` expects)."""
    password: str | None = field(default=None, repr=False)
    """Broker password (``password`` or the first line of ``password_file``). Never printed."""
    ca_file: Path | None = None
    """CA bundle that signed the broker's certificate (PEM); None = the system's CAs."""
    cert_file: Path | None = None
    """Client certificate (PEM) for brokers that require one."""
    key_file: Path | None = None
    """Client certificate's private key (PEM); refused when other users may read it."""
    telemetry_hz: float = 5.0
    """Telemetry publications per second at most (keep-latest: extra calls replace)."""
    qos: int = 0
    """QoS of telemetry. Status and acks always use QoS 1, commands are subscribed at QoS 1."""
    keepalive_s: int = 10
    """MQTT keep-alive; a dead broker is noticed after about 1.5 times this at worst."""
    client_id: str = DEFAULT_CLIENT_ID
    """Client identifier template; ``{fleet}`` and ``{vehicle}`` are substituted."""
    reconnect_min_s: float = 0.5
    """First reconnect delay; doubles per failed attempt (with jitter) up to the maximum."""
    reconnect_max_s: float = 30.0
    """Cap of the reconnect delay."""
    require_stamp: bool = True
    """Refuse commands without a ``sent_unix`` fleet-time stamp (``fleet command`` stamps)."""
    command_lifetime_s: float = 5.0
    """Lifetime of a stamped command that names none; an unstamped one (allowed only with
    ``require_stamp = false``) is remembered this long against replays of its id."""
    clock_tolerance_s: float = 1.0
    """How far in the future a stamp may be (clock offset between operator and vehicle)."""
    command_auth: CommandAuth = CommandAuth.NONE
    """``hmac``: every command must be signed with ``command_key``."""
    command_key: bytes | None = field(default=None, repr=False)
    """HMAC-SHA256 key of operator commands (``command_key``/``command_key_file`` or the
    ``[mesh]`` key); None unless ``command_auth = "hmac"``. Never printed."""

    def client_identifier(self, fleet: str, vehicle: str) -> str:
        return self.client_id.format(fleet=fleet, vehicle=vehicle)

    def user_name(self, fleet: str, vehicle: str) -> str | None:
        return None if self.username is None else self.username.format(fleet=fleet, vehicle=vehicle)


def parse_mqtt_section(config: FleetConfig) -> MqttSettings | None:
    """Validate ``[mqtt]``; None when absent or disabled. One-line :class:`ConfigError`."""
    raw = config.subsystem_tables.get("mqtt")
    if raw is None:
        return None
    r = TableReader(raw, "mqtt")
    if not r.boolean("enabled", True):
        return None  # a disabled section may be half written; nothing else is read
    base = Path(config.source).parent if config.source is not None else None
    url = r.string("url")
    host, port, tls = _url(r, url)
    username = r.string("username", None)
    if username is not None:
        _check_template(r, username, "username", need_vehicle=False)
    password = _password(r, base)
    if password is not None and username is None:
        r.fail("password", "a password needs a username")
    ca_file = _path(r, "ca_file", base)
    cert_file = _path(r, "cert_file", base)
    key_file = _path(r, "key_file", base, secret=True)
    if key_file is not None and cert_file is None:
        r.fail("key_file", "a client key needs cert_file")
    if not tls:
        for name, value in (("ca_file", ca_file), ("cert_file", cert_file)):
            if value is not None:
                r.fail(name, f"TLS files need an mqtts:// url, got {url!r}")
    d = MqttSettings(host, port, tls)
    telemetry_hz = r.number("telemetry_hz", d.telemetry_hz, positive=True, maximum=50.0)
    qos = r.integer("qos", d.qos, minimum=0, maximum=2)
    keepalive = r.integer("keepalive_s", d.keepalive_s, minimum=2, maximum=3600)
    client_id = r.string("client_id", d.client_id)
    _check_template(r, client_id, "client_id")
    lo = r.number("reconnect_min_s", d.reconnect_min_s, positive=True, maximum=60.0)
    hi = r.number("reconnect_max_s", d.reconnect_max_s, positive=True, maximum=3600.0)
    if hi < lo:
        r.fail("reconnect_max_s", f"must be >= reconnect_min_s ({lo:g}), got {hi:g}")
    commands = _command_rules(r, config, base, d)
    r.done()
    return MqttSettings(
        host=host,
        port=port,
        tls=tls,
        username=username,
        password=password,
        ca_file=ca_file,
        cert_file=cert_file,
        key_file=key_file,
        telemetry_hz=telemetry_hz,
        qos=qos,
        keepalive_s=keepalive,
        client_id=client_id,
        reconnect_min_s=lo,
        reconnect_max_s=hi,
        **commands,
    )


def _command_rules(r: TableReader, config: FleetConfig, base: Path | None, d) -> dict:
    """Stamp, lifetime and signature rules of operator commands."""
    from companion.bus.messages import MAX_LIFETIME_S

    auth = CommandAuth(r.string("command_auth", "none", choices=[a.value for a in CommandAuth]))
    require = r.boolean("require_stamp", True)
    if auth is CommandAuth.HMAC and not require:
        r.fail("require_stamp", "signed commands must be stamped (a signature alone replays)")
    lifetime = r.number(
        "command_lifetime_s", d.command_lifetime_s, positive=True, maximum=MAX_LIFETIME_S
    )
    tolerance = r.number("clock_tolerance_s", d.clock_tolerance_s, non_negative=True, maximum=60.0)
    key = _command_key(r, config, base)
    if auth is CommandAuth.NONE:
        key = None
    elif key is None:
        r.fail(
            "command_auth",
            'command_auth = "hmac" needs command_key, command_key_file or a [mesh] key',
        )
    return {
        "require_stamp": require,
        "command_lifetime_s": lifetime,
        "clock_tolerance_s": tolerance,
        "command_auth": auth,
        "command_key": key,
    }


def _command_key(r: TableReader, config: FleetConfig, base: Path | None) -> bytes | None:
    """``command_key`` (hex), ``command_key_file`` (hex or 32 raw bytes), else a configured
    ``[mesh]`` key (never the public development key)."""
    if r.has("command_key") and r.has("command_key_file"):
        r.fail("command_key_file", "set command_key or command_key_file, not both")
    if r.has("command_key"):
        key = _hex(r.string("command_key").strip())
        if key is None:
            r.fail("command_key", f"expected {2 * _MIN_KEY}-{2 * _MAX_KEY} hex digits")
        return key
    path = _path(r, "command_key_file", base, secret=True)
    if path is not None:
        try:
            data = path.read_bytes()
        except OSError as exc:
            r.fail("command_key_file", f"cannot read {path} ({exc.strerror or exc})")
        key = _hex(data.decode("ascii", "replace").strip())
        if key is None and len(data) == 32:
            key = data
        if key is None:
            r.fail("command_key_file", f"{path} holds neither hex digits nor 32 raw bytes")
        return key
    if "mesh" not in config.subsystem_tables:
        return None
    from companion.mesh.settings import parse_mesh_section

    mesh = parse_mesh_section(config)
    return None if mesh.key_is_default else mesh.key


def _hex(text: str) -> bytes | None:
    if len(text) % 2 or not _MIN_KEY * 2 <= len(text) <= _MAX_KEY * 2:
        return None
    try:
        return bytes.fromhex(text)
    except ValueError:
        return None


def _url(r: TableReader, url: str) -> tuple[str, int, bool]:
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        r.fail("url", f"expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT], got {url!r}")
    if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
        r.fail("url", f"expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT], got {url!r}")
    if parts.username or parts.password:
        r.fail("url", "put credentials in username / password_file, not in the url")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        r.fail("url", f"expected no path or query, got {url!r}")
    tls = parts.scheme == "mqtts"
    return parts.hostname, port or (8883 if tls else 1883), tls


def _password(r: TableReader, base: Path | None) -> str | None:
    if r.has("password") and r.has("password_file"):
        r.fail("password_file", "set password or password_file, not both")
    if r.has("password"):
        return r.string("password", non_empty=False)
    path = _path(r, "password_file", base, secret=True)
    if path is None:
        return None
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        r.fail("password_file", f"cannot read {path} ({getattr(exc, 'strerror', None) or exc})")
    lines = text.splitlines()
    return lines[0] if lines else ""


def _path(r: TableReader, name: str, base: Path | None, *, secret: bool = False) -> Path | None:
    text = r.string(name, None)
    if text is None:
        return None
    path = user_path(r, name, text, base)
    try:
        st = path.stat()
    except OSError as exc:
        r.fail(name, f"cannot read {path} ({exc.strerror or exc})")
    if not stat.S_ISREG(st.st_mode):
        r.fail(name, f"{path} is not a regular file")
    if secret and st.st_mode & (stat.S_IROTH | stat.S_IWOTH):
        r.fail(
            name,
            f"{path} is accessible to every user (mode {stat.S_IMODE(st.st_mode):04o}); "
            "chmod o-rwx it",
        )
    return path


def _check_template(r: TableReader, template: str, key: str, need_vehicle: bool = True) -> None:
    try:
        fields = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
    except ValueError as exc:
        r.fail(key, f"bad template {template!r} ({exc})")
    unknown = fields - {"fleet", "vehicle"}
    if unknown:
        r.fail(
            key,
            f"unknown placeholder {{{sorted(unknown)[0]}}} (use {{fleet}}, {{vehicle}})",
        )
    if need_vehicle and "vehicle" not in fields:
        r.fail(key, "must contain {vehicle}: two vehicles with one id would evict each other")
