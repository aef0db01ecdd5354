"""Attributes of a plugin package imported on first use, so that importing the package (to register
its components) stays cheap: ``__getattr__ = lazy_attributes(__name__, {"Cls": "pkg.module"})``."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_attributes(module: str, names: dict[str, str]) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` for ``module``: ``names`` maps an attribute to the module
    that defines it, imported when the attribute is first read (PEP 562)."""

    def __getattr__(name: str) -> Any:
        if name in names:
            return getattr(importlib.import_module(names[name]), name)
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
