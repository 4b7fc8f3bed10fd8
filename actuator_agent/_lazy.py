"""Lazy package exports (PEP 562): a subpackage names its public API without importing it.

``from actuator_agent.control import Controller`` works, but importing the package itself
loads nothing else, so a light module on the control path (``control.output_stage``, say)
never pays for numba, scipy or zenoh through its package ``__init__``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(
    package: str, exports: dict[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` exporting ``name -> submodule`` lazily."""

    def __getattr__(name: str) -> Any:
        sub = exports.get(name)
        if sub is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{sub}"), name)

    def __dir__() -> list[str]:
        return sorted(exports)

    return __getattr__, __dir__
