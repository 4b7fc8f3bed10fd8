"""The tracking RMS, defined once: the report and the supervisor's end-of-run table use it.

Definition (:data:`RMS_DEFINITION`): per set, sqrt(mean((tension_n - setpoint_n)^2)) over
every State sample whose mode is ``active`` and whose t_ns (the agent's sample time) lies
inside the plan: from the first phase's start to the plan's end. A sample belongs to the phase
whose start (t0_ns of the supervisor's phase event) is the last one at or before its t_ns.
Samples in safe, fault or idle, and samples before the plan or after its end, are not counted.

Both sides feed :meth:`TrackingRms.add` with State samples: the supervisor every State it
received (in batches, once per tick), the report every State in the recording. Phase starts
come from the supervisor (it registers each phase as it begins, with the t0_ns it publishes);
the report reads the same t0_ns back from the phase events (or infers them, and says so).
Only numpy is imported here, so any package may use it (logs must not import supervisor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

RMS_DEFINITION = (
    "RMS error = sqrt(mean((tension_n - setpoint_n)^2)) over the State samples in mode "
    "'active' with t_ns inside the plan (first phase start <= t_ns < plan end), per phase by "
    "t_ns against the phase start times; safe/fault/idle samples are not counted"
)


@dataclass
class SetTracking:
    """Sums of one set: per phase index [samples, sum of squares] and the max |error|."""

    n: dict[int, int] = field(default_factory=dict)
    sum_sq_n2: dict[int, float] = field(default_factory=dict)
    max_abs_n: float = 0.0

    @property
    def samples(self) -> int:
        return sum(self.n.values())

    def rms_n(self, phase: int | None = None) -> float | None:
        """RMS over the whole plan (``phase`` None) or one phase; None without samples."""
        if phase is None:
            n, s = self.samples, sum(self.sum_sq_n2.values())
        else:
            n, s = self.n.get(phase, 0), self.sum_sq_n2.get(phase, 0.0)
        return math.sqrt(s / n) if n else None


class TrackingRms:
    """Accumulates the tracking error of many sets by phase (see the module docstring)."""

    def __init__(self) -> None:
        self.starts_ns: list[int] = []
        self.names: list[str] = []
        self.end_ns: int | None = None
        self.sets: dict[int, SetTracking] = {}

    def start_phase(self, name: str, t0_ns: int) -> int:
        """Register the next phase (starts must not go back in time); returns its index."""
        if self.starts_ns and t0_ns < self.starts_ns[-1]:
            raise ValueError(f"phase {name!r} starts at {t0_ns}, before the previous phase")
        self.starts_ns.append(int(t0_ns))
        self.names.append(name)
        return len(self.starts_ns) - 1

    def end(self, t_ns: int) -> None:
        """The plan ended at ``t_ns``: later samples are not counted."""
        self.end_ns = int(t_ns)

    def add(self, set_id: int, t_ns: np.ndarray, err_n: np.ndarray, active: np.ndarray) -> int:
        """Count State samples of one set (t_ns, tension - setpoint, mode == active); returns
        how many were counted."""
        t = np.asarray(t_ns, np.int64)
        e = np.asarray(err_n, np.float64)
        if t.size == 0 or not self.starts_ns:
            return 0
        idx = np.searchsorted(np.asarray(self.starts_ns, np.int64), t, side="right") - 1
        keep = np.asarray(active, bool) & (idx >= 0) & np.isfinite(e)
        if self.end_ns is not None:
            keep &= t < self.end_ns
        if not keep.any():
            return 0
        idx, e = idx[keep], e[keep]
        st = self.sets.setdefault(set_id, SetTracking())
        k = len(self.starts_ns)
        counts = np.bincount(idx, minlength=k)
        sums = np.bincount(idx, weights=e * e, minlength=k)
        for i in np.flatnonzero(counts).tolist():
            st.n[i] = st.n.get(i, 0) + int(counts[i])
            st.sum_sq_n2[i] = st.sum_sq_n2.get(i, 0.0) + float(sums[i])
        st.max_abs_n = max(st.max_abs_n, float(np.abs(e).max()))
        return int(keep.sum())

    def rms_n(self, set_id: int, phase: int | None = None) -> float | None:
        st = self.sets.get(set_id)
        return None if st is None else st.rms_n(phase)
