"""The ``pfslam`` app's plugin commands, collected only when needed.

``pfslam --version`` and the built-in commands must not import the plugins, and ``pfslam --help``
must not import a plugin command's module (the simulator's imports Open3D): the root group asks the
plugins for their commands (``pfslam_add_commands``) the first time it lists its commands or looks
up one that is not built in, and a command added with ``add_lazy_command`` is listed by name and
help line and imported when it runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import typer
from typer.core import TyperCommand, TyperGroup

from pfslam.errors import PfslamError, PluginError

if TYPE_CHECKING:  # annotations only: typer parses with its own copy of click
    import click


class LazyCommand(TyperCommand):
    """A plugin command listed by name and one-line help; its module is imported only when it runs
    (or shows its own --help). ``target`` is ``"module:function"``, a function that adds the command
    to a typer app (as a ``pfslam_add_commands`` implementation would)."""

    def __init__(self, name: str, target: str, help: str) -> None:
        super().__init__(name=name, help=help, short_help=help)
        self.target = target

    def real(self) -> Any:
        import importlib

        modname, _, func = self.target.partition(":")
        tmp = typer.Typer()
        try:
            getattr(importlib.import_module(modname), func)(tmp)
            return typer.main.get_group(tmp).commands[self.name]
        except Exception as e:
            raise PluginError(f"command {self.name!r} ({self.target}) failed to load: "
                              f"{type(e).__name__}: {e}") from e

    def make_context(self, info_name: str | None, args: list[str], parent: Any = None,
                     **extra: Any) -> Any:
        return self.real().make_context(info_name, args, parent=parent, **extra)


def add_lazy_command(app: typer.Typer, name: str, target: str, help: str) -> None:
    """Add command ``name`` to pfslam's ``app`` without importing its module: ``target``
    (``"module:function"``) adds the real command to a typer app when it runs; ``help`` is its line
    in ``pfslam --help``. On any other typer app the command is added at once."""
    lazy = getattr(app, "_pfslam_lazy", None)
    if lazy is None:
        import importlib

        modname, _, func = target.partition(":")
        getattr(importlib.import_module(modname), func)(app)
    else:
        lazy[name] = (target, help)


class PluginCommands(TyperGroup):
    """A mixin for the root group (before the error boundary in its bases). The plugins' commands (``pfslam_add_commands``) are collected the first time
    a command that is not built in is looked up, or the commands are listed (--help): so
    ``pfslam --version`` and the built-in commands load no plugin. ``_pfslam_plugins`` (set per app
    by ``make_app``) is the loaded plugins to ask, or None to load them then."""

    _pfslam_plugins: Any = None

    def _plugin_commands(self) -> None:
        if getattr(self, "_pfslam_loaded", False):
            return
        self._pfslam_loaded = True
        tmp = typer.Typer()
        tmp._pfslam_lazy = {}
        try:
            plugins = self._pfslam_plugins
            if plugins is None:
                from pfslam.manager import load_plugins

                plugins = load_plugins(components=False)
            plugins.call("pfslam_add_commands", app=tmp)
        except PfslamError:
            # a broken plugin must not take the whole CLI down (--help, --version, eval still work);
            # every command that loads the plugins reports the error itself, once
            pass
        if tmp.registered_commands or tmp.registered_groups:
            for name, cmd in typer.main.get_group(tmp).commands.items():
                self.commands.setdefault(name, cmd)
        for name, (target, help_) in tmp._pfslam_lazy.items():
            self.commands.setdefault(name, LazyCommand(name, target, help_))

    def list_commands(self, ctx: click.Context) -> list[str]:
        self._plugin_commands()
        return super().list_commands(ctx)

    def get_command(self, ctx: click.Context, cmd_name: str) -> Any:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is None:
            self._plugin_commands()
            cmd = super().get_command(ctx, cmd_name)
        return cmd

