"""The CLI's error boundary: known errors (:class:`PfslamError`) are one line and exit 2, an
interrupt exits 130, anything else is a bug: a traceback and exit 1. The global ``--debug`` (or
``PFSLAM_DEBUG=1``) prints the traceback of a known error too."""

from __future__ import annotations

import os
import sys
import traceback
from typing import TYPE_CHECKING, Any

import typer
from typer.core import TyperGroup

from pfslam.errors import PfslamError, RunInterrupted

if TYPE_CHECKING:
    import click


def _passthrough() -> tuple[type[BaseException], ...]:
    """Exceptions that click / typer turn into usage messages and exit codes themselves. Recent
    typer releases carry their own copy of click (``typer._click``) whose exceptions are not the
    ``click`` package's: both kinds must pass (else ``pfslam run --bogus`` reports a bug). The
    ``click`` package's own are looked up only if something imported it (a plugin's command can
    raise them then, and only then); importing it for the check would cost every start-up."""
    kinds: list[type[BaseException]] = [typer.Exit]
    if hasattr(typer, "Abort"):
        kinds.append(typer.Abort)
    for name in ("click.exceptions", "typer._click.exceptions"):
        module = sys.modules.get(name)
        if module is None and name.startswith("typer."):
            try:
                from typer._click import exceptions as module  # typer >= 0.2x
            except ImportError:
                continue
        if module is not None:
            kinds += [getattr(module, n) for n in ("ClickException", "Exit", "Abort")
                      if hasattr(module, n)]
    return tuple(kinds)


def _debug_traceback(ctx: click.Context) -> None:
    if ctx.meta.get("pfslam.debug") or os.environ.get("PFSLAM_DEBUG", "") not in ("", "0"):
        traceback.print_exc()


class Boundary(TyperGroup):
    """Turns PfslamError into one clear line (exit 2) and bugs into a traceback (exit 1); the
    global ``--debug`` (or ``PFSLAM_DEBUG=1``) prints the traceback of a known error too."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        """Take ``--debug`` from the options before the command name (``pfslam --debug run``).

        It is read here rather than declared as a click option because typer's groups parse
        with their own copy of click in recent releases, whose option classes differ."""
        rest = list(args)
        i = 0
        while i < len(rest) and rest[i].startswith("-"):
            if rest[i] == "--debug":
                del rest[i]
                ctx.meta["pfslam.debug"] = True
            else:
                i += 1
        return super().parse_args(ctx, rest)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except RunInterrupted as e:
            # Ctrl-C and SIGTERM alike: 128 + SIGINT, as a shell reports an interrupted command
            typer.echo(f"interrupted: {str(e).removeprefix('interrupted').lstrip(' :;')}"
                       if str(e) != "interrupted" else "interrupted", err=True)
            raise typer.Exit(130) from None
        except PfslamError as e:
            _debug_traceback(ctx)
            for line in str(e).splitlines() or [type(e).__name__]:
                typer.echo(f"error: {line}", err=True)
            raise typer.Exit(2) from None
        except MemoryError:  # a guard missed an allocation: still one line, not a traceback
            _debug_traceback(ctx)
            typer.echo("error: out of memory: an allocation failed that no guard refused (a lower "
                       "--max-memory makes the guards refuse it by name; --debug shows where)",
                       err=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None
        except Exception as e:
            if isinstance(e, _passthrough()):
                raise
            typer.echo("pfslam: unexpected error (a bug; please report it with this traceback):", err=True)
            traceback.print_exc()
            raise typer.Exit(1) from None
