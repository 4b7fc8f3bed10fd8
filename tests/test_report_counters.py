"""Report counters survive agent restarts (issue 16): cumulative per-process counters are
summed per process lifetime."""

from __future__ import annotations

import numpy as np

from logs.report import counter_resets, lifetime_increase, lifetime_total


def test_counters_summed_per_process_lifetime():
    # one process counts 5 -> 9, is restarted, the new one counts 0 -> 4
    c = np.array([5, 6, 9, 0, 2, 4])
    assert lifetime_increase(c) == 4 + 4  # last - first would say -1
    assert lifetime_total(c) == 9 + 4
    assert counter_resets(c, np.array([1, 1, 1, 0, 0, 0])) == 1


def test_counters_without_restart_are_last_minus_first():
    c = np.array([3, 3, 7, 10])
    assert lifetime_increase(c) == 7 and lifetime_total(c) == 10 and counter_resets(c) == 0
    assert lifetime_increase(np.array([], np.int64)) == 0 and lifetime_total(np.array([])) == 0
