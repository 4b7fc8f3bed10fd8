"""The small interface every hysteresis operator implements (streaming and batch, JSON)."""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from contract.errors import SmaError

MODEL_SCHEMA_VERSION = 1


class ModelDictError(SmaError, ValueError):
    """A model's dict form or kind is not one this code reads (the message names kind and key)."""


def check_model_dict(d: Any, kind: str, keys: tuple[str, ...] | list[str] = ()) -> None:
    """The one check of a model dict's header: an object of ``kind`` at this code's
    ``schema_version`` with every key in ``keys`` (ModelDictError saying which is wrong)."""
    if not isinstance(d, dict):
        raise ModelDictError(f"{kind}: expected an object, got {type(d).__name__}")
    if d.get("kind") != kind:
        raise ModelDictError(f"{kind}: kind must be {kind!r}, got {d.get('kind')!r}")
    if d.get("schema_version") != MODEL_SCHEMA_VERSION:
        raise ModelDictError(
            f"{kind}: unsupported schema_version {d.get('schema_version')!r} "
            f"(this code reads {MODEL_SCHEMA_VERSION})"
        )
    require_keys(d, kind, keys)


def require_keys(d: dict[str, Any], owner: str, keys: tuple[str, ...] | list[str]) -> None:
    """ModelDictError naming the first of ``keys`` missing from ``d``."""
    for key in keys:
        if key not in d:
            raise ModelDictError(f"{owner}: missing key {key!r}")


def finite_x_rest(d: dict[str, Any], kind: str) -> float:
    """The optional ``x_rest`` of a model dict (default 0), a finite number."""
    x_rest = d.get("x_rest", 0.0)
    if isinstance(x_rest, bool) or not isinstance(x_rest, int | float) or not np.isfinite(x_rest):
        raise ModelDictError(f"{kind}: x_rest must be a finite number, got {x_rest!r}")
    return float(x_rest)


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
