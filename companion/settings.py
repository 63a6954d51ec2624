"""``[link]``: how a companion treats its autopilot (start rule, failsafes, signing, timeouts).

Parsed from the raw table the fleet loader keeps (``FleetConfig.subsystem_tables["link"]``) so a
bad key is one line naming it, like every other section.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from companion.config import FleetConfig, TableReader
from companion.config.files import read_small_file, user_path
from companion.link.latch import DEFAULT_LINK_TIMEOUT_S


class StartRule(StrEnum):
    AUTOPILOT_CLOCK = "autopilot_clock"
    """Mission time 0 is autopilot time ``start_at_s``: in SITL every vehicle shares the bridge's
    clock, so the whole fleet starts on the same tick."""
    COMMAND = "command"
    """Wait for an operator ``start`` command (MQTT); it may carry a wall-clock ``at_unix``."""
    IMMEDIATE = "immediate"
    """Start as soon as the vehicle is ready (bench tests of one vehicle)."""
    FLEET = "fleet"
    """Agree the start over the mesh once every vehicle is ready and armed (companion/start.py):
    mission time 0 is fleet time (Unix), never one autopilot's boot clock."""


class LocalFrameRule(StrEnum):
    """Where each autopilot's LOCAL_POSITION_NED origin sits in the fleet's world frame."""

    GPS_ORIGIN = "gps_origin"
    """From GPS_GLOBAL_ORIGIN (PX4's EKF origin) against ``[fleet] origin``: GNSS fleets, SITL."""
    SHARED = "shared"
    """Every autopilot already reports the fleet frame (motion capture, one EKF origin)."""
    INITIAL = "initial"
    """The vehicle's configured ``initial`` position is its local origin (bench setups)."""


class AutopilotAction(StrEnum):
    """What PX4 does when the companion's setpoints stop (COM_OBL_RC_ACT) or on shutdown."""

    HOLD = "hold"
    LAND = "land"
    RETURN = "return"
    POSITION = "position"


# PX4's COM_OBL_RC_ACT enumeration.
COM_OBL_RC_ACT = {
    AutopilotAction.POSITION: 0,
    AutopilotAction.RETURN: 3,
    AutopilotAction.LAND: 4,
    AutopilotAction.HOLD: 5,
}


@dataclass(frozen=True)
class LinkSettings:
    heartbeat_timeout_s: float = 15.0
    """How long to wait for the autopilot's first heartbeat before giving up with an error."""
    health_timeout_s: float = 30.0
    """How long to wait for local position and pre-arm health."""
    offboard_loss_action: AutopilotAction = AutopilotAction.HOLD
    """Set as COM_OBL_RC_ACT before flight: a PX4 without RC otherwise flies Return straight
    through the formation when this process dies. Hold (5) or land (4) keep it in place."""
    offboard_loss_timeout_s: float | None = None
    """COM_OF_LOSS_T to set (s); None leaves the autopilot's value (PX4 default 1.0 s)."""
    on_shutdown: AutopilotAction = AutopilotAction.HOLD
    """Mode to hand the vehicle to on SIGINT/SIGTERM before exiting."""
    start: StartRule = StartRule.AUTOPILOT_CLOCK
    """When mission time 0 is (see :class:`StartRule`)."""
    start_at_s: float = 5.0
    """Autopilot time (s since its boot) of mission time 0 under ``autopilot_clock``."""
    arm_lead_s: float = 3.0
    """Switch to OFFBOARD and arm this long before mission time 0. Each step is confirmed from
    PX4's 1 Hz HEARTBEAT (up to a second each, plus the acks), so keep it above 2.5 s."""
    arm_settle_s: float = 0.5
    """``start = "fleet"``: arm this long after the last vehicle became ready (READY)."""
    start_lead_s: float = 2.0
    """``start = "fleet"``: mission time 0 comes this long after the last vehicle armed, so
    every companion has heard the last PRIMED (a few mesh periods) before it."""
    fleet_ready_timeout_s: float = 120.0
    """``start = "fleet"``: give up (exit 1, naming the vehicles not heard) after this long."""
    land_at_end: bool = True
    """Hand the vehicle to PX4's LAND mode when the mission ends, then exit once disarmed."""
    stream_rate_hz: float | None = None
    """Rate to request LOCAL_POSITION_NED/ATTITUDE at; None = the control rate."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes) from ``signing_key`` (hex) or ``signing_key_file``."""
    local_frame: LocalFrameRule = LocalFrameRule.GPS_ORIGIN
    """How local positions map to the fleet's world frame (see :class:`LocalFrameRule`)."""
    handshake_deadline_s: float = 15.0
    """How long a mode change, arming, disarming, LAND or HOLD is re-asked before it counts as
    refused (a loaded PX4 confirmed OFFBOARD about 3 s after the request)."""
    handshake_first_wait_s: float = 1.2
    """Wait for the HEARTBEAT's confirmation after the first request (PX4 sends it at 1 Hz)."""
    handshake_max_wait_s: float = 3.0
    """Longest wait between two requests (each wait is 1.5 times the previous one)."""
    param_deadline_s: float = 15.0
    """How long a parameter write or read-back is re-sent before it counts as not taken."""
    frame_horizontal_tolerance_m: float = 3.0
    """Largest distance between the autopilot's home and the vehicle's ``initial`` position in
    the fleet file's frame before the companion refuses to fly (GNSS-grade; SIH's float
    latitude alone moves a home by up to 0.2 m)."""
    frame_vertical_tolerance_m: float = 10.0
    """Largest difference between the autopilot's home altitude and the fleet origin's
    altitude (plus ``initial`` z) before the companion refuses to fly. Heights are always
    taken relative to the vehicle's own home, so a smaller mismatch changes no height."""
    link_timeout_s: float = DEFAULT_LINK_TIMEOUT_S
    """Autopilot silence (wall s) after which the link may latch another autopilot address and
    its clock may restart (a reboot, which stops the mission). See docs/companion.md."""


PX4_COM_OF_LOSS_T_S = 1.0
"""PX4's default COM_OF_LOSS_T: what an autopilot does when ``offboard_loss_timeout_s`` is unset."""


def parse_link_section(config: FleetConfig, read_key: bool = True) -> LinkSettings:
    """``[link]`` -> :class:`LinkSettings`. ``read_key=False`` skips the signing-key file (the
    one part that touches the disk), for pure code that only needs the failsafe settings."""
    r = TableReader(config.subsystem_tables.get("link", {}), "link")
    d = LinkSettings()
    actions = [a.value for a in AutopilotAction]
    settings = LinkSettings(
        heartbeat_timeout_s=r.number("heartbeat_timeout_s", d.heartbeat_timeout_s, positive=True),
        health_timeout_s=r.number("health_timeout_s", d.health_timeout_s, positive=True),
        offboard_loss_action=AutopilotAction(
            r.string("offboard_loss_action", d.offboard_loss_action.value, choices=actions)
        ),
        offboard_loss_timeout_s=r.number(
            "offboard_loss_timeout_s", None, positive=True, maximum=60.0
        ),
        on_shutdown=AutopilotAction(
            r.string("on_shutdown", d.on_shutdown.value, choices=["hold", "land"])
        ),
        start=StartRule(r.string("start", d.start.value, choices=[s.value for s in StartRule])),
        start_at_s=r.number("start_at_s", d.start_at_s, non_negative=True),
        arm_lead_s=r.number("arm_lead_s", d.arm_lead_s, positive=True, maximum=30.0),
        arm_settle_s=r.number("arm_settle_s", d.arm_settle_s, non_negative=True, maximum=60.0),
        start_lead_s=r.number("start_lead_s", d.start_lead_s, positive=True, maximum=60.0),
        fleet_ready_timeout_s=r.number(
            "fleet_ready_timeout_s", d.fleet_ready_timeout_s, positive=True, maximum=3600.0
        ),
        land_at_end=r.boolean("land_at_end", d.land_at_end),
        stream_rate_hz=r.number("stream_rate_hz", None, positive=True, maximum=500.0),
        signing_key=_signing_key(r, config) if read_key else _skip_key(r),
        local_frame=LocalFrameRule(
            r.string("local_frame", d.local_frame.value, choices=[x.value for x in LocalFrameRule])
        ),
        link_timeout_s=r.number(
            "link_timeout_s", d.link_timeout_s, positive=True, minimum=0.5, maximum=600.0
        ),
        **_handshake_keys(r, d),
    )
    r.done()
    return settings


def _handshake_keys(r: TableReader, d: LinkSettings) -> dict:
    """The retry and tolerance keys (each positive and bounded)."""
    bounds = {
        "handshake_deadline_s": 300.0,
        "handshake_first_wait_s": 30.0,
        "handshake_max_wait_s": 60.0,
        "param_deadline_s": 300.0,
        "frame_horizontal_tolerance_m": 1000.0,
        "frame_vertical_tolerance_m": 1000.0,
    }
    return {k: r.number(k, getattr(d, k), positive=True, maximum=m) for k, m in bounds.items()}


def _skip_key(r: TableReader) -> None:
    for key in ("signing_key", "signing_key_file"):
        if r.has(key):
            r.raw(key)
    return None


def _signing_key(r: TableReader, config: FleetConfig) -> bytes | None:
    if r.has("signing_key") and r.has("signing_key_file"):
        r.fail("signing_key", "give signing_key or signing_key_file, not both")
    if r.has("signing_key"):
        return _hex_key(r, "signing_key", r.string("signing_key"))
    if not r.has("signing_key_file"):
        return None
    base = config.source.parent if config.source is not None else None
    path = user_path(r, "signing_key_file", r.string("signing_key_file"), base)
    data, st = read_small_file(r, "signing_key_file", path)
    text = data.decode("ascii", errors="replace").strip()
    if st.st_mode & 0o004:
        r.fail("signing_key_file", f"{path} is world-readable; chmod 600 it")
    return _hex_key(r, "signing_key_file", text)


def _hex_key(r: TableReader, key: str, text: str) -> bytes:
    try:
        value = bytes.fromhex(text)
    except ValueError:
        r.fail(key, "expected 64 hexadecimal digits (a 32-byte key)")
    if len(value) != 32:
        r.fail(key, f"expected a 32-byte key (64 hex digits), got {len(value)} bytes")
    return value
