"""Make a process a polite background number cruncher beside real-time control loops.

It also keeps BLAS on one thread: a number cruncher that spreads over every core leaves none
for the loops.

The membrane worker of ``sma-sim fleet`` and the supervisor's flatness recompute share the
host with up to 20 agents whose loops run under SCHED_FIFO. Niceness and even SCHED_IDLE do
not keep a big numerical job from delaying those loops: the agents' missed deadlines come in
bursts where every agent's tick starts late at once, i.e. both vCPUs were unavailable to
them. On this VM (kernel ``PREEMPT_NONE``) one cause is numpy asking for transparent huge
pages (``madvise``) for large arrays: the first touch of each 2 MB page is zeroed in the
kernel. Switching them off in the worker lowered the missed deadlines; hypervisor steal time
takes the rest, and no setting inside the VM removes that (the A/B runs are in
bench/NOTES.md).
"""

from __future__ import annotations

import contextlib
import os


def single_blas_thread() -> bool:
    """BLAS on one thread for the rest of this process (best effort; threadpoolctl). On 2
    cores OpenBLAS's default two threads made each membrane solve take both cores (twice
    the CPU) and no less wall time (figures: bench/NOTES.md). The environment covers BLAS
    libraries loaded later (scipy brings its own OpenBLAS). Returns whether it applied."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return False
    threadpool_limits(limits=1, user_api="blas")
    return True


def background_numerics(nice: int = 0) -> bool:
    """No transparent huge pages for this process's numpy arrays, BLAS on one thread, and
    ``nice`` added to its niceness (best effort). Returns whether huge pages were switched
    off."""
    if nice > 0:
        with contextlib.suppress(OSError):
            os.nice(nice)
    single_blas_thread()
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy < 2
        from numpy.core import multiarray  # type: ignore[no-redef]
    setter = getattr(multiarray, "_set_madvise_hugepage", None)
    if setter is None:
        return False
    setter(False)
    return True
