"""The small interface every hysteresis operator implements (streaming and batch, JSON)."""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

MODEL_SCHEMA_VERSION = 1


@runtime_checkable
class HysteresisOperator(Protocol):
    """A rate-independent operator x -> y with memory.

    ``step`` advances one sample; ``run`` advances a whole array from the current state (the
    numba path); ``reset`` returns to the initial (virgin) state. ``to_dict``/``from_dict``
    carry ``{"kind": KIND, "schema_version": 1, ...params}``. ``get_params``/``set_params``
    expose the identifiable parameters as one float vector with ``param_bounds`` for fitting.
    """

    KIND: ClassVar[str]

    def step(self, x: float) -> float: ...

    def run(self, x: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...

    def to_dict(self) -> dict[str, Any]: ...

    def get_params(self) -> np.ndarray: ...

    def set_params(self, p: np.ndarray) -> None: ...

    def param_bounds(self) -> tuple[np.ndarray, np.ndarray]: ...


class InverseResult:
    """What an inverse step returns: the input ``x`` and whether it is trustworthy."""

    __slots__ = ("ok", "reason", "x")

    def __init__(self, x: float, ok: bool = True, reason: str = "") -> None:
        self.x = x
        self.ok = ok
        self.reason = reason

    def __repr__(self) -> str:
        return f"InverseResult(x={self.x!r}, ok={self.ok}, reason={self.reason!r})"
