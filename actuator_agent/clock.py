"""Injected clocks: the loop never reads time itself, so tests drive it on simulated time."""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Monotonic integer-nanosecond time plus a way to wait until a deadline.

    What the loop, the node and the DAQ backends are given (``WallClock`` in an agent,
    ``SimClock`` in tests), so none of them reads time itself.
    """

    def now_ns(self) -> int: ...

    def sleep_until_ns(self, deadline_ns: int) -> None: ...


class WallClock:
    """Monotonic wall clock; sleeps coarse, then spins the last ~200 us for low jitter."""

    def __init__(self, spin_ns: int = 200_000) -> None:
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        while True:
            left = deadline_ns - time.monotonic_ns()
            if left <= 0:
                return
            if left > self.spin_ns:
                time.sleep((left - self.spin_ns) / 1e9)
            # else: spin


class SimClock:
    """Simulated time: sleeping jumps straight to the deadline."""

    def __init__(self, start_ns: int = 0) -> None:
        self._t = int(start_ns)

    def now_ns(self) -> int:
        return self._t

    def sleep_until_ns(self, deadline_ns: int) -> None:
        if deadline_ns > self._t:
            self._t = int(deadline_ns)

    def advance_ns(self, dt_ns: int) -> None:
        self._t += int(dt_ns)
