"""CLI plumbing shared by the four console scripts: lazily loaded click subcommands.

Each subcommand lives in its own module (one concept per module); the group imports it only
when it runs, so ``--help`` is fast and a broken optional dependency cannot break other
commands.
"""

from __future__ import annotations

import importlib
import math
import re
from collections.abc import Callable
from typing import Any, TypeVar

import click

from contract.net import DEFAULT_ENDPOINT

F = TypeVar("F", bound=Callable)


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


def zenoh_options(*, listen: bool = False) -> Callable[[F], F]:
    """The ``--mode`` / ``--connect`` (and, with ``listen``, ``--listen``) options of a tool
    that joins the fleet's zenoh network as a client of its router (or as a peer)."""

    def deco(fn: F) -> F:
        if listen:
            fn = click.option("--listen", multiple=True, help="Zenoh endpoint(s) to listen on.")(fn)
        fn = click.option(
            "--connect",
            multiple=True,
            default=[DEFAULT_ENDPOINT],
            show_default=True,
            help="Zenoh endpoint(s) to connect to.",
        )(fn)
        return click.option(
            "--mode",
            type=click.Choice(["client", "peer"]),
            default="client",
            show_default=True,
            help="Zenoh mode: client of the fleet's router, or peer.",
        )(fn)

    return deco


def security_options(default_identity: str) -> Callable[[F], F]:
    """``--security DIR`` (a ``sma-supervisor security init`` bundle) and ``--identity``
    (default ``default_identity``): the tool joins the secured router as that identity.
    Without ``--security`` the tool prints the insecure warning. The conversion is
    ``contract.credentials.tool_settings``."""

    def deco(fn: F) -> F:
        fn = click.option(
            "--identity",
            "identity_name",
            default=default_identity,
            show_default=True,
            help="Identity in the security bundle.",
        )(fn)
        return click.option(
            "--security",
            "security_dir",
            type=click.Path(file_okay=False),
            default=None,
            help="Security bundle (per-identity credentials, ACL): join the secured router.",
        )(fn)

    return deco


def json_null(x: Any) -> Any:
    """NaN / inf -> None, recursively through dicts, lists and tuples: what a CLI prints with
    ``--json`` stays valid JSON when a figure was never reached."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_null(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_null(v) for v in x]
    return x
