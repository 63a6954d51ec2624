"""PX4's mission transfer protocol: missions, geofences and rally points are stored, never flown.

PX4's mission manager answers MISSION_REQUEST_LIST with MISSION_COUNT, then serves each item on
MISSION_REQUEST(_INT); answers MISSION_COUNT by requesting every item in turn (re-requesting after
0.25 s of silence, giving up after 5 s) and ends with MISSION_ACK; MISSION_CLEAR_ALL is acked.
One transfer runs at a time per vehicle; a second partner, an unexpected sequence or a busy
manager gets PX4's MAV_MISSION_ERROR. This emulator keeps what is uploaded so a ground station
reads back what it wrote, but it flies no mission and enforces no fence (AUTO.MISSION is refused,
as on a PX4 without a valid mission). AUTOPILOT_VERSION advertises MISSION_INT and MISSION_FLOAT
(the transfer encodings; MAVSDK refuses to transfer without MISSION_INT), not FENCE or RALLY.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.counters import Counters

if TYPE_CHECKING:
    from sitl_bridge.autopilot.link import Link

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
MAX_ITEMS = {
    mavlink.MAV_MISSION_TYPE_MISSION: 10000,  # PX4 SITL's CONFIG_NUM_MISSION_ITMES_SUPPORTED
    mavlink.MAV_MISSION_TYPE_FENCE: 64,
    mavlink.MAV_MISSION_TYPE_RALLY: 32,
}
"""Items PX4's dataman holds per mission type; other types hold none."""
RETRY_S = 0.25
"""An upload re-requests the awaited item after this long without it (PX4's retry timeout)."""
TIMEOUT_S = 5.0
"""A transfer with no traffic from its partner for this long is dropped (PX4's protocol timeout)."""

_GLOBAL_FRAMES = frozenset({0, 3, 5, 6})  # GLOBAL, GLOBAL_RELATIVE_ALT and their _INT forms
_MISSION_FRAME = 2  # MAV_FRAME_MISSION: no coordinates (DO_ commands)
_MISSION_PLANNER = 190  # MAV_COMP_ID_MISSIONPLANNER, accepted as a target like PX4


@dataclass(frozen=True)
class Item:
    """One stored item, in MISSION_ITEM_INT's encoding (lat/lon in degrees × 1e7)."""

    frame: int
    """MAV_FRAME."""
    command: int
    """MAV_CMD."""
    autocontinue: int
    """Continue to the next item when done."""
    params: tuple[float, float, float, float]
    """param1..param4."""
    x: int
    """Latitude × 1e7 (global frames) or param5 as an integer."""
    y: int
    """Longitude × 1e7 (global frames) or param6 as an integer."""
    z: float
    """Altitude (m) or param7."""


@dataclass
class _Transfer:
    upload: bool
    mission_type: int
    partner: tuple[int, int]
    link: Link
    count: int
    int_mode: bool
    seq: int = 0
    items: list[Item] | None = None
    last_sent: float = 0.0
    last_heard: float = 0.0


def _scale(frame: int) -> float:
    return 1e7 if frame in _GLOBAL_FRAMES else 1.0


def _item_from(msg, int_mode: bool) -> Item | int:
    """The stored form of a MISSION_ITEM(_INT), or the MAV_MISSION_RESULT that refuses it."""
    frame = msg.frame
    if frame not in _GLOBAL_FRAMES and frame != _MISSION_FRAME:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    scale = _scale(frame)
    x, y = (msg.x, msg.y) if int_mode else (msg.x * scale, msg.y * scale)
    if frame in _GLOBAL_FRAMES:
        if not (math.isfinite(x) and abs(x) <= 90e7):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not (math.isfinite(y) and abs(y) <= 180e7):
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if not all(math.isfinite(v) for v in (x, y)) or abs(x) >= 2**31 or abs(y) >= 2**31:
        return mavlink.MAV_MISSION_INVALID
    params = (msg.param1, msg.param2, msg.param3, msg.param4)
    return Item(frame, msg.command, msg.autocontinue, params, round(x), round(y), msg.z)


class MissionService:
    """One vehicle's mission, fence and rally stores and its one transfer at a time."""

    def __init__(self, sysid: int, counters: Counters, notify: Callable[[int, str], None]):
        self._sysid = sysid
        self._counters = counters
        self._notify = notify
        self._stores: dict[int, tuple[Item, ...]] = {t: () for t in MAX_ITEMS}
        self._transfer: _Transfer | None = None

    def items(self, mission_type: int) -> tuple[Item, ...]:
        return self._stores.get(mission_type, ())

    def addressed(self, msg) -> bool:
        return msg.target_system == self._sysid and msg.target_component in (
            0, 1, _MISSION_PLANNER,
        )  # fmt: skip

    def handle(self, msg, link: Link, now: float) -> None:
        kind = msg.get_type()
        self._counters.inc(f"mission_rx.{kind.lower()}")
        hdr = msg.get_header()
        sender = (hdr.srcSystem, hdr.srcComponent)
        if kind == "MISSION_REQUEST_LIST":
            self._request_list(msg, link, sender, now)
        elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            self._request_item(msg, sender, kind == "MISSION_REQUEST_INT", now)
        elif kind == "MISSION_COUNT":
            self._count(msg, link, sender, now)
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self._item(msg, link, sender, kind == "MISSION_ITEM_INT", now)
        elif kind == "MISSION_ACK":
            self._ack_received(msg, sender)
        elif kind == "MISSION_CLEAR_ALL":
            self._clear(msg, link, sender)
        elif kind == "MISSION_SET_CURRENT" and msg.seq >= len(self._stores[MISSION]):
            self._notify(mavlink.MAV_SEVERITY_CRITICAL, "WPM: WP CURR CMD: Not in list")

    # -- download -------------------------------------------------------------------------

    def _request_list(self, msg, link: Link, sender, now: float) -> None:
        t = self._transfer
        if t is not None and not t.upload and (t.partner == sender or t.seq >= t.count):
            t = None  # a repeated request, or every item was sent and the final ack was lost
        if t is not None:
            self._notify(mavlink.MAV_SEVERITY_INFO, "Mission download request ignored, busy")
            return
        items = self.items(msg.mission_type)
        self._transfer = None
        if items:
            self._transfer = _Transfer(False, msg.mission_type, sender, link, len(items), True)
            self._transfer.items = list(items)
            self._transfer.last_heard = now
        link.send(mavlink.MAVLink_mission_count_message(*sender, len(items), msg.mission_type))

    def _request_item(self, msg, sender, int_mode: bool, now: float) -> None:
        t = self._transfer
        if t is None or t.upload or t.partner != sender or t.mission_type != msg.mission_type:
            return  # PX4 ignores requests outside a download (buggy OSDs send them)
        t.last_heard = now
        if msg.seq not in (t.seq, t.seq - 1) or msg.seq >= t.count:
            self._abort(mavlink.MAV_MISSION_ERROR, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        t.seq = max(t.seq, msg.seq + 1)
        item = t.items[msg.seq]
        cls = mavlink.MAVLink_mission_item_int_message
        x, y = item.x, item.y
        if not int_mode:
            cls = mavlink.MAVLink_mission_item_message
            x, y = x / _scale(item.frame), y / _scale(item.frame)
        t.link.send(
            cls(*sender, msg.seq, item.frame, item.command, 0, item.autocontinue, *item.params,
                x, y, item.z, t.mission_type)
        )  # fmt: skip

    def _ack_received(self, msg, sender) -> None:
        t = self._transfer
        if t is not None and not t.upload and t.partner == sender:
            self._transfer = None  # the download is over, whatever the partner says

    # -- upload ---------------------------------------------------------------------------

    def _count(self, msg, link: Link, sender, now: float) -> None:
        t = self._transfer
        if t is not None:
            if t.upload and t.partner == sender and t.seq == 0:
                t.last_heard = now  # our first request was lost: ask again
                self._send_request(t, now)
                return
            self._notify(mavlink.MAV_SEVERITY_CRITICAL, "WPM: IGN MISSION_COUNT: Busy")
            self._ack(link, sender, mavlink.MAV_MISSION_ERROR, msg.mission_type)
            return
        capacity = MAX_ITEMS.get(msg.mission_type, 0)
        if msg.count > capacity:
            self._ack(link, sender, mavlink.MAV_MISSION_NO_SPACE, msg.mission_type)
            return
        if msg.count == 0:
            if msg.mission_type in self._stores:
                self._stores[msg.mission_type] = ()
            self._ack(link, sender, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)
            return
        t = _Transfer(True, msg.mission_type, sender, link, msg.count, True, items=[])
        t.last_heard = now
        self._transfer = t
        self._send_request(t, now)

    def _item(self, msg, link: Link, sender, int_mode: bool, now: float) -> None:
        t = self._transfer
        if t is None or not t.upload or t.partner != sender:
            if t is None:
                self._notify(mavlink.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: No transfer")
            self._ack(link, sender, mavlink.MAV_MISSION_ERROR, msg.mission_type)
            return
        if msg.mission_type != t.mission_type:
            self._ack(link, sender, mavlink.MAV_MISSION_ERROR, msg.mission_type)
            return
        t.last_heard = now
        if msg.seq != t.seq:
            return  # PX4 ignores an item out of sequence and re-requests on its timer
        t.int_mode = int_mode
        item = _item_from(msg, int_mode)
        if isinstance(item, int):
            self._counters.inc("mission_item_refused")
            self._abort(item, "IGN MISSION_ITEM: Invalid item")
            return
        t.items.append(item)
        t.seq += 1
        if t.seq < t.count:
            self._send_request(t, now)
            return
        self._stores[t.mission_type] = tuple(t.items)
        self._transfer = None
        self._counters.inc("mission_uploads")
        self._ack(t.link, sender, mavlink.MAV_MISSION_ACCEPTED, t.mission_type)

    def _send_request(self, t: _Transfer, now: float) -> None:
        cls = mavlink.MAVLink_mission_request_int_message
        if not t.int_mode:
            cls = mavlink.MAVLink_mission_request_message
        t.link.send(cls(*t.partner, t.seq, t.mission_type))
        t.last_sent = now

    # -- clear, timers, acks --------------------------------------------------------------

    def _clear(self, msg, link: Link, sender) -> None:
        if self._transfer is not None:
            self._notify(mavlink.MAV_SEVERITY_CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        kinds = tuple(MAX_ITEMS) if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL else (
            msg.mission_type,
        )  # fmt: skip
        for kind in kinds:
            if kind in self._stores:
                self._stores[kind] = ()
        self._ack(link, sender, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)

    def pump(self, now: float) -> None:
        """Re-request an awaited upload item, or drop a transfer whose partner went silent."""
        t = self._transfer
        if t is None:
            return
        if now - t.last_heard > TIMEOUT_S:
            self._transfer = None
            self._counters.inc("mission_timeouts")
            self._notify(mavlink.MAV_SEVERITY_CRITICAL, "Operation timeout")
        elif t.upload and now - t.last_sent > RETRY_S:
            self._send_request(t, now)

    def _abort(self, result: int, text: str) -> None:
        t = self._transfer
        self._transfer = None
        self._notify(mavlink.MAV_SEVERITY_CRITICAL, text)
        self._ack(t.link, t.partner, result, t.mission_type)

    @staticmethod
    def _ack(link: Link, to: tuple[int, int], result: int, mission_type: int) -> None:
        link.send(mavlink.MAVLink_mission_ack_message(*to, result, mission_type))
