"""Operator kinds -> classes, and each operator's inverse: the one place that maps model files.

``OPERATORS = {kind: cls}``; ``operator_from_dict(d)`` builds an operator from its ``to_dict``
form; ``inverse_for(op)`` returns the matching streaming inverse (``step``/``reset``/``sync``).
"""

from __future__ import annotations

import importlib.util
from typing import Any

from actuator_agent.hysteresis.base import ModelDictError, require_keys
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.maxwell_inverse import MaxwellInverse
from actuator_agent.hysteresis.prandtl_ishlinskii import (
    PrandtlIshlinskiiInverse,
    PrandtlIshlinskiiModel,
)

OPERATORS: dict[str, type] = {
    MaxwellModel.KIND: MaxwellModel,
    PrandtlIshlinskiiModel.KIND: PrandtlIshlinskiiModel,
}
INVERSES: dict[str, type] = {
    MaxwellModel.KIND: MaxwellInverse,
    PrandtlIshlinskiiModel.KIND: PrandtlIshlinskiiInverse,
}


def _register_preisach() -> None:
    """ENGINEER 2 (PREISACH): PreisachModel / PreisachInverse are registered HERE.

    The import is conditional so this registry works before preisach.py exists; once the
    module exists, an error inside it is raised (not hidden). preisach.py must not import this
    registry at module level (circular import).
    """
    if importlib.util.find_spec("actuator_agent.hysteresis.preisach") is None:
        return
    from actuator_agent.hysteresis.preisach import PreisachInverse, PreisachModel

    OPERATORS[PreisachModel.KIND] = PreisachModel  # ENGINEER 2: Preisach registration line
    INVERSES[PreisachModel.KIND] = PreisachInverse


_register_preisach()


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
