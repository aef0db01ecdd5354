"""Errors that the CLI turns into one clear line and exit code 2.

Anything else that escapes a command is a bug: the CLI prints its traceback and exits with 1.
"""

from __future__ import annotations

from pathlib import Path


class PfslamError(Exception):
    """A known, user-facing error: bad input, bad config, a faulty plugin."""


class ConfigError(PfslamError):
    """A config file or override is invalid; the message names the file and the key path."""


class DataError(PfslamError):
    """A dataset file is missing or malformed; the message names the file and the row."""

    def __init__(self, path: Path | str | None, message: str, row: int | None = None):
        where = str(path) if path is not None else "<data>"
        if row is not None:
            where += f":{row}"
        super().__init__(f"{where}: {message}")
        self.path = path
        self.row = row


class PluginError(PfslamError):
    """A plugin is misregistered or a component misbehaved; the message names the plugin."""


class RunInterrupted(PfslamError):
    """The run was interrupted (Ctrl-C); what was computed so far was written."""
