"""sim.background: a background number cruncher gives up numpy's huge pages, CPU priority and
all but one BLAS thread."""

from __future__ import annotations

import os
import subprocess
import sys

CHILD = """
import os
from numpy._core import multiarray
from sim.background import background_numerics
before = os.nice(0)
assert multiarray._set_madvise_hugepage(True) in (True, False)  # on, whatever the default
assert background_numerics(5) is True
import scipy.linalg  # loads scipy's own OpenBLAS after the call
from threadpoolctl import threadpool_info
blas = {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
print(multiarray._set_madvise_hugepage(False), os.nice(0) - before, ",".join(map(str, blas)))
"""


def test_background_numerics_turns_huge_pages_off_and_nices() -> None:
    out = subprocess.run(
        [sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60, check=True
    )
    was_on, niced, blas = out.stdout.split()
    assert was_on == "False"  # background_numerics had switched them off
    assert int(niced) == min(5, 19 - os.nice(0))  # +5, capped at 19 when run niced
    assert blas == "1"  # every BLAS library numpy/scipy loaded, on one thread
