"""Per-vehicle event counters: every dropped, refused or clamped input is counted, never silent."""

from __future__ import annotations

from collections import Counter


class Counters:
    """Named non-negative counts for one vehicle (a plain mutable tally, not configuration)."""

    __slots__ = ("_counts",)

    def __init__(self) -> None:
        self._counts: Counter[str] = Counter()

    def inc(self, name: str, n: int = 1) -> None:
        self._counts[name] += n

    def __getitem__(self, name: str) -> int:
        return self._counts[name]

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self._counts.items()))

    def problems(self) -> int:
        """Total of the counters that record bad or refused input (names in :data:`PROBLEMS`)."""
        return sum(v for k, v in self._counts.items() if k.split(".")[0] in PROBLEMS)


PROBLEMS = frozenset(
    {
        "rx_bad_frame",
        "rx_truncated",
        "rx_bad_signature",
        "rx_unsigned_refused",
        "rx_foreign",
        "rx_handler_error",
        "rx_overflow",
        "setpoint_frame",
        "setpoint_force",
        "setpoint_empty",
        "setpoint_nonfinite",
        "setpoint_out_of_range",
        "command_invalid",
        "command_unsupported",
        "param_refused",
        "param_unknown",
        "param_out_of_range",
        "setpoint_unsupported",
        "mission_item_refused",
        "signing_refused",
        "tx_error",
    }
)
"""Counter names that mean "input was dropped, refused or clamped" (summed in the stats)."""
