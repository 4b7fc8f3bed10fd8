"""The simulator's kernel engine: numba's ``njit``, or the kernels left as plain Python.

:mod:`sim.plant_kernel` and :mod:`sim.fleet_kernel` decorate their kernels with :func:`njit`
from here. With the engine ``"numba"`` (the default) that is numba's ``njit`` with the same
arguments. With ``"python"`` the function is returned unchanged and numba (with LLVM) is
never loaded: ``sma-sim fleet``'s plant process then steps its plants with the ahead-of-time
compiled ``fleet_run`` (:mod:`sim.fleet_aot`) and runs only the few per-change helpers
(rest state, stiffness) as Python. The same choice exists for the agents' kernels in
``actuator_agent/_jit.py``; this one sits below it (layering) and has its own switch, so a
host with interpreted hysteresis kernels still gets compiled plants on the sim backend.

The engine is chosen once per process, before the first kernel module is imported: the
environment variable ``SMA_SIM_KERNELS`` (``numba`` | ``python``), or :func:`use_engine`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

ENV = "SMA_SIM_KERNELS"
ENGINES = ("numba", "python")

_built_with: str | None = None


def engine() -> str:
    """The engine this process's simulator kernels are (or will be) built with."""
    if _built_with is not None:
        return _built_with
    name = os.environ.get(ENV, "numba").strip().lower() or "numba"
    if name not in ENGINES:
        raise ValueError(f"{ENV}={name!r}: expected one of {', '.join(ENGINES)}")
    return name


def built_with() -> str | None:
    """The engine kernels were already built with in this process (None: none built yet)."""
    return _built_with


def use_engine(name: str) -> None:
    """Choose the engine for this process; refused once a kernel was built with another one
    (the modules already hold those kernels). Not inherited by child processes."""
    global _built_with
    if name not in ENGINES:
        raise ValueError(f"kernel engine {name!r}: expected one of {', '.join(ENGINES)}")
    if _built_with is not None and _built_with != name:
        raise RuntimeError(
            f"simulator kernel engine {name!r} refused: kernels were already built with "
            f"{_built_with!r}"
        )
    _built_with = name


def njit(*args: Any, **kwargs: Any) -> Any:
    """``numba.njit`` (engine numba) or the undecorated function (engine python); used as
    ``@njit`` or ``@njit(cache=True, ...)``."""
    global _built_with
    _built_with = engine()
    if _built_with == "numba":
        from numba import njit as numba_njit

        return numba_njit(*args, **kwargs)
    if len(args) == 1 and callable(args[0]) and not kwargs:
        return args[0]

    def identity(fn: Callable[..., Any]) -> Callable[..., Any]:
        return fn

    return identity
