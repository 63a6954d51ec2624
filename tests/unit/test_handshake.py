"""Re-asking a slow autopilot (companion/link/handshake.py): the schedule and late echoes."""

from __future__ import annotations

import asyncio
import itertools

from companion.link.handshake import Backoff, param_exchange, same_value


def test_waits_grow_by_half_up_to_the_cap():
    waits = list(itertools.islice(Backoff(15.0, 1.2, 3.0).waits(), 5))
    assert waits == [1.2, 1.2 * 1.5, 1.2 * 1.5 * 1.5, 3.0, 3.0]


def test_a_late_echo_counts_and_a_wrong_echo_is_asked_again():
    """The first request's echo is lost, the second's carries the old value, the third's
    arrives after the re-send: the exchange re-sends and takes the matching one."""

    async def main() -> tuple[object, int]:
        queue: asyncio.Queue = asyncio.Queue()
        sent = []
        loop = asyncio.get_running_loop()

        def request() -> None:
            sent.append(len(sent))
            if len(sent) == 2:
                queue.put_nowait(4)  # the old value: not what was written
            if len(sent) == 3:
                loop.call_later(0.05, queue.put_nowait, 5)

        got = await param_exchange(queue, request, 5, Backoff(5.0, 0.1, 0.2), lambda m: m)
        return got, len(sent)

    got, requests = asyncio.run(main())
    assert got == 5 and requests == 3


def test_no_answer_within_the_deadline_is_none():
    async def main():
        queue: asyncio.Queue = asyncio.Queue()
        return await param_exchange(queue, lambda: None, 5, Backoff(0.3, 0.1, 0.1), lambda m: m)

    assert asyncio.run(main()) is None


def test_echo_comparison():
    assert same_value(5, 5) and not same_value(4, 5)
    assert same_value(0.30000001192092896, 0.3)  # REAL32 round trip
    assert not same_value(0.31, 0.3)
