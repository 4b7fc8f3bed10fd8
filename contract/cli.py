"""CLI plumbing shared by the four console scripts: lazily loaded click subcommands.

Each subcommand lives in its own module (one concept per module); the group imports it only
when it runs, so ``--help`` is fast and a broken optional dependency cannot break other
commands.
"""

from __future__ import annotations

import importlib
import re

import click


class LazyGroup(click.Group):
    """A click group whose subcommands are ``name -> (module:attr, short help)``."""

    def __init__(self, *args, lazy: dict[str, tuple[str, str]] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self.lazy:
            target = self.lazy[name][0]
            mod, attr = target.split(":")
            return getattr(importlib.import_module(mod), attr)
        return super().get_command(ctx, name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            if name in self.lazy:
                rows.append((name, self.lazy[name][1]))
            else:
                cmd = super().get_command(ctx, name)
                if cmd is not None and not cmd.hidden:
                    rows.append((name, cmd.get_short_help_str(limit=70)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def fail(message: str, code: int = 2) -> None:
    """Print a clear one-line error (no traceback) and exit non-zero."""
    click.echo(f"error: {message}", err=True)
    raise SystemExit(code)


def zenoh_reason(e: BaseException) -> str:
    """A zenoh error without the Rust source location it carries (`` at /...rs:447.``)."""
    return re.sub(r"\s+at\s+\S+\.rs:\d+\.?", "", str(e)).strip()
