"""The process's kernel engine: numba's ``njit``, or the same kernels run by the interpreter.

Every hysteresis kernel module decorates its kernels with :func:`njit` from here instead of
numba's. With the engine ``"numba"`` (the default) that is numba's ``njit`` with the same
arguments. With ``"python"`` the decorated function is returned unchanged, and numba (with
the llvmlite/LLVM library and the scipy.linalg it imports) is never loaded: a host process at
100 Hz does not need compiled kernels for a few sets, and numba is most of its memory
(bench/NOTES.md). The semantics are numba's own ``NUMBA_DISABLE_JIT`` mode: the kernel's
source run as Python on the same arrays.

The engine is chosen once per process, before the first kernel module is imported: the
environment variable ``SMA_KERNELS`` (``numba`` | ``python``), or :func:`use_engine`, which
refuses to change an engine that kernels were already built with.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

ENV = "SMA_KERNELS"
ENGINES = ("numba", "python")

_built_with: str | None = None


def engine() -> str:
    """The engine this process's kernels are (or will be) built with."""
    if _built_with is not None:
        return _built_with
    name = os.environ.get(ENV, "numba").strip().lower() or "numba"
    if name not in ENGINES:
        raise ValueError(f"{ENV}={name!r}: expected one of {', '.join(ENGINES)}")
    return name


def use_engine(name: str) -> None:
    """Choose the engine for this process (and the processes it starts); refused once a
    kernel was built with another one, since the modules already hold those kernels."""
    if name not in ENGINES:
        raise ValueError(f"kernel engine {name!r}: expected one of {', '.join(ENGINES)}")
    if _built_with is not None and _built_with != name:
        raise RuntimeError(
            f"kernel engine {name!r} refused: kernels were already built with {_built_with!r}"
        )
    os.environ[ENV] = name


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
