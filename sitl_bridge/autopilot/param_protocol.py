"""The MAVLink parameter protocol over a :class:`~sitl_bridge.autopilot.params.ParamStore`.

PARAM_REQUEST_LIST queues ``_HASH_CHECK`` and then every index, sent a few per tick as PX4 paces
them; PARAM_REQUEST_READ answers by name (index -1) or by index; PARAM_SET validates, stores and
echoes PARAM_VALUE (also when refused, with the unchanged value and a STATUSTEXT, so the sender
sees what the vehicle holds). Unknown names get no answer, as on PX4.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.params import HASH_CHECK, ParamError, ParamStore, int32_to_wire

if TYPE_CHECKING:
    from sitl_bridge.autopilot.link import Link

PARAMS_PER_TICK = 25
"""PARAM_VALUEs a list request sends per bridge tick (2500/s at 100 Hz)."""
_HASH_TYPE = mavlink.MAV_PARAM_TYPE_UINT32
_HASH_INDEX = 65535  # -1 as uint16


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
        name = self.store.name_at(msg.param_index) if msg.param_index >= 0 else msg.param_id
        if name == HASH_CHECK:
            link.send(self._hash_message())
        elif name is not None and name in self.store:
            self._answer(name, link)
        else:
            self._counters.inc("param_unknown")

    def _set(self, msg, link: Link) -> None:
        name = msg.param_id
        if name not in self.store:
            self._counters.inc("param_refused")
            return
        try:
            value = self.store.decode_set(name, msg.param_value, msg.param_type)
            self.store.set(name, value)
            self._counters.inc("param_set")
        except ParamError as exc:
            self._counters.inc("param_refused")
            self._notify(mavlink.MAV_SEVERITY_WARNING, f"Param set refused: {exc}")
        self._answer(name, link)

    def _answer(self, name: str, link: Link) -> None:
        if self.missed_echoes > 0:
            self.missed_echoes -= 1
            self._counters.inc("param_echo_missed")
            return
        link.send(self.value_message(name))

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
