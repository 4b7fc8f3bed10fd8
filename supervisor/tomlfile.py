"""TOML loading with errors that name the file, the line and the key (fleet and plan files).

tomllib reports the line of a syntax error only in its message; for semantic errors (a bad
value that parsed fine) the line is found by scanning the text for the key inside its table.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

from contract.errors import SmaError

_HEADER_RE = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
_SYNTAX_LINE_RE = re.compile(r"\(at line (\d+), column (\d+)\)")


class ConfigFileError(SmaError, ValueError):
    """A fleet or plan file that cannot be used; the message reads ``file:line: key: why``."""

    def __init__(
        self, path: str | Path, message: str, *, key: str | None = None, line: int | None = None
    ) -> None:
        self.path = str(path)
        self.key = key
        self.line = line
        self.reason = message
        where = self.path + (f":{line}" if line else "")
        super().__init__(f"{where}: {key + ': ' if key else ''}{message}")


def load_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Read and parse a TOML file; returns (data, text). Syntax errors carry the line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigFileError(p, "file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigFileError(p, f"cannot read: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = _SYNTAX_LINE_RE.search(str(e))
        line = int(m.group(1)) if m else None
        raise ConfigFileError(p, f"TOML syntax error: {e}", line=line) from None
    return data, text


def find_line(
    text: str, table: str | None = None, index: int | None = None, key: str | None = None
) -> int | None:
    """1-based line of ``key`` inside ``[table]`` (or the ``index``-th ``[[table]]``).

    ``table=None`` means top-level keys (before the first header). With ``key=None`` the line
    of the table header itself is returned. ``None`` when it cannot be located.
    """
    lines = text.splitlines()
    in_block = table is None
    count = -1
    header_line = None
    key_re = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=") if key else None
    for i, raw in enumerate(lines, start=1):
        m = _HEADER_RE.match(raw)
        if m and not raw.lstrip().startswith("#"):
            name = m.group(2).strip().strip("\"'")
            if table is None:
                if in_block:
                    in_block = False
                continue
            if name == table:
                if index is None or m.group(1) == "[[":
                    count += 1
                if index is None or count == index:
                    in_block = True
                    header_line = i
                    if key is None:
                        return i
                    continue
                in_block = False
                continue
            if in_block and not name.startswith(table + "."):
                in_block = False
            continue
        if in_block and key_re is not None and key_re.match(raw):
            return i
    return header_line


def is_number(v: Any) -> bool:
    """A TOML int or float (bools excluded)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_finite_number(v: Any) -> bool:
    return is_number(v) and math.isfinite(v)
