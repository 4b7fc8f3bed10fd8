"""Helpers for benchmark modules: median timing and result reporting."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Result:
    """One benchmark figure. ``target`` with ``better`` ('lower'/'higher') gives the ratio column."""

    name: str
    value: float
    unit: str
    target: float | None = None
    better: str = "lower"
    note: str = ""

    @property
    def ratio(self) -> float | None:
        """value/target for 'lower is better', target/value for 'higher'; <= 1 meets the target."""
        if self.target is None or self.value is None:
            return None
        if self.better == "lower":
            return self.value / self.target if self.target else None
        return self.target / self.value if self.value else float("inf")


def median_time_s(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)
