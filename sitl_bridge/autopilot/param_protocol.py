"""The MAVLink parameter protocol over a :class:`~sitl_bridge.autopilot.params.ParamStore`.

PARAM_REQUEST_LIST queues ``_HASH_CHECK`` and then every index, sent a few per tick as PX4 paces
them; PARAM_REQUEST_READ answers by name (index -1) or by index; PARAM_SET stores and echoes
PARAM_VALUE, out-of-range values included, as PX4 does. What PX4 refuses gets PX4's PARAM_ERROR
to the sender and no PARAM_VALUE: an unknown name or index (DOES_NOT_EXIST), a type other than
INT32/REAL32 (TYPE_UNSUPPORTED), a type that is not the parameter's (TYPE_MISMATCH), a set of
``_HASH_CHECK`` (READ_ONLY, which also stops a list in progress). A non-finite value, which PX4
would store, is refused here (VALUE_OUT_OF_RANGE and a STATUSTEXT): it would break the physics.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.params import (
    HASH_CHECK,
    PX4_CLAMPS,
    ParamError,
    ParamStore,
    ParamType,
    int32_to_wire,
)

if TYPE_CHECKING:
    from sitl_bridge.autopilot.link import Link

PARAMS_PER_TICK = 25
"""PARAM_VALUEs a list request sends per bridge tick (2500/s at 100 Hz)."""
_HASH_TYPE = mavlink.MAV_PARAM_TYPE_UINT32
_HASH_INDEX = 65535  # -1 as uint16
TYPE_UNSUPPORTED, TYPE_MISMATCH = 6, 7
"""MAV_PARAM_ERROR values PX4 sends that pymavlink 2.4's enum predates (common.xml: 6, 7)."""


class ParamService:
    """Answers one vehicle's parameter traffic, on the link each request came from."""

    def __init__(
        self,
        store: ParamStore,
        counters: Counters,
        notify: Callable[[int, str], None],
        missed_echoes: int = 0,
    ) -> None:
        """``missed_echoes``: the first this many single answers are lost (a loaded PX4)."""
        self.missed_echoes = missed_echoes
        self.store = store
        self._counters = counters
        self._notify = notify
        self._queue: deque[tuple[Link, str]] = deque()

    def handle(self, msg, link: Link) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._counters.inc("param_list_requests")
            self._queue = deque(item for item in self._queue if item[0] is not link)
            self._queue.append((link, HASH_CHECK))
            self._queue.extend((link, name) for name, _ in self.store.items())
        elif kind == "PARAM_REQUEST_READ":
            self._read(msg, link)
        elif kind == "PARAM_SET":
            self._set(msg, link)

    def _read(self, msg, link: Link) -> None:
        by_index = msg.param_index >= 0
        name = self.store.name_at(msg.param_index) if by_index else msg.param_id
        if name == HASH_CHECK:
            link.send(self._hash_message())
        elif name is not None and name in self.store:
            self._answer(name, link)
        else:
            self._counters.inc("param_unknown")
            index = msg.param_index if by_index else -1
            self._error(msg, link, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, index)

    def _set(self, msg, link: Link) -> None:
        name = msg.param_id
        error = self._set_refusal(name, msg.param_type)
        if name == HASH_CHECK:
            self._queue = deque(item for item in self._queue if item[0] is not link)
        if error is not None:
            self._counters.inc("param_refused")
            self._error(msg, link, error)
            return
        wanted = self.store.decode_set(name, msg.param_value)
        try:
            stored = self.store.set(name, wanted, strict=False)
        except ParamError as exc:
            self._counters.inc("param_refused")
            self._notify(mavlink.MAV_SEVERITY_WARNING, f"Param set refused: {exc}")
            self._error(msg, link, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            return
        self._counters.inc("param_set")
        spec = self.store.spec(name)
        if not spec.minimum <= stored <= spec.maximum:
            self._counters.inc("param_out_of_range")
        if stored != wanted:
            self._notify(mavlink.MAV_SEVERITY_CRITICAL, PX4_CLAMPS[name][1])
        self._answer(name, link)

    def _answer(self, name: str, link: Link) -> None:
        if self.missed_echoes > 0:
            self.missed_echoes -= 1
            self._counters.inc("param_echo_missed")
            return
        link.send(self.value_message(name))

    def _set_refusal(self, name: str, wire_type: int) -> int | None:
        if name == HASH_CHECK:
            return mavlink.MAV_PARAM_ERROR_READ_ONLY
        if name not in self.store:
            return mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
        if wire_type not in (ParamType.INT32, ParamType.REAL32):
            return TYPE_UNSUPPORTED
        if wire_type != self.store.spec(name).type:
            return TYPE_MISMATCH
        return None

    @staticmethod
    def _error(msg, link: Link, error: int, index: int = -1) -> None:
        hdr = msg.get_header()
        name = b"" if index >= 0 else msg.param_id.encode()[:16]
        link.send(
            mavlink.MAVLink_param_error_message(hdr.srcSystem, hdr.srcComponent, name, index, error)
        )

    def value_message(self, name: str):
        store = self.store
        return mavlink.MAVLink_param_value_message(
            name.encode(), store.wire_value(name), int(store.spec(name).type), len(store),
            store.index_of(name),
        )  # fmt: skip

    def _hash_message(self):
        return mavlink.MAVLink_param_value_message(
            HASH_CHECK.encode(), int32_to_wire(self.store.hash_value()), _HASH_TYPE,
            len(self.store), _HASH_INDEX,
        )  # fmt: skip

    def pump(self) -> None:
        """Send the next few queued PARAM_VALUEs of any list request (once per tick)."""
        for _ in range(min(PARAMS_PER_TICK, len(self._queue))):
            link, name = self._queue.popleft()
            link.send(self._hash_message() if name == HASH_CHECK else self.value_message(name))
