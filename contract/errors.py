"""The one error root: every error class this project raises on purpose derives from it.

``except SmaError`` catches a bad file, a bad message or a bad configuration from any package
while letting programming errors through. Most subclasses also derive from ``ValueError`` (or
``RuntimeError`` for the DAQ), so existing ``except ValueError`` handlers keep working.
"""

from __future__ import annotations

__all__ = ["SmaError"]


class SmaError(Exception):
    """Root of every error this project raises on purpose."""
