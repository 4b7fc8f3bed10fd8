"""Operator kinds -> classes, and each operator's inverse: the one place that maps model files.

``OPERATORS = {kind: cls}``; ``operator_from_dict(d)`` builds an operator from its ``to_dict``
form; ``inverse_for(op)`` returns the matching streaming inverse (``step``/``reset``/``sync``).
"""

from __future__ import annotations

from typing import Any

from actuator_agent.hysteresis.base import ModelDictError, require_keys
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.maxwell_inverse import MaxwellInverse
from actuator_agent.hysteresis.prandtl_ishlinskii import (
    PrandtlIshlinskiiInverse,
    PrandtlIshlinskiiModel,
)
from actuator_agent.hysteresis.preisach import PreisachInverse, PreisachModel

OPERATORS: dict[str, type] = {
    MaxwellModel.KIND: MaxwellModel,
    PrandtlIshlinskiiModel.KIND: PrandtlIshlinskiiModel,
    PreisachModel.KIND: PreisachModel,
}
INVERSES: dict[str, type] = {
    MaxwellModel.KIND: MaxwellInverse,
    PrandtlIshlinskiiModel.KIND: PrandtlIshlinskiiInverse,
    PreisachModel.KIND: PreisachInverse,
}


def operator_from_dict(d: dict[str, Any]) -> Any:
    """Build an operator from its dict form; ModelDictError (a ValueError) naming an unknown or
    missing kind."""
    if not isinstance(d, dict):
        raise ModelDictError(f"operator: expected an object, got {type(d).__name__}")
    require_keys(d, "operator", ("kind",))
    kind = d["kind"]
    cls = OPERATORS.get(kind)
    if cls is None:
        raise ModelDictError(f"operator: unknown kind {kind!r} (known: {sorted(OPERATORS)})")
    return cls.from_dict(d)


def inverse_for(op: Any) -> Any:
    """A fresh streaming inverse of ``op`` (it copies the parameters; starts at rest)."""
    cls = INVERSES.get(getattr(op, "KIND", None))
    if cls is None:
        raise ModelDictError(
            f"operator: no inverse registered for kind {getattr(op, 'KIND', None)!r}"
        )
    return cls(op)
