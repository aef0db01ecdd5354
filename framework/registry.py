"""Role -> name -> component class, filled by the ``pfslam_register_components`` hook."""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np
from pydantic import BaseModel, ValidationError

from pfslam.components import OPTIONAL_MEMBERS, PROTOCOLS, ROLE_NAMES, Component
from pfslam.errors import ConfigError, PluginError


@dataclass(frozen=True)
class Entry:
    role: str
    name: str
    cls: type
    plugin: str  # the plugin (module or distribution) that registered it
    version: str

    @property
    def summary(self) -> str:
        s = getattr(self.cls, "summary", "")
        if s:
            return s
        doc = (self.cls.__doc__ or "").strip()
        return doc.splitlines()[0] if doc else ""


def _key(part: object) -> str:
    """A key path element as text; odd keys (spaces, newlines, empty) are quoted."""
    s = str(part)
    return s if re.fullmatch(r"[\w\-\[\]]+", s) else repr(s)


def format_validation_error(err: ValidationError, prefix: str, source: str | None = None) -> str:
    """One line per field: ``file: key.path: message``."""
    lines = []
    for e in err.errors():
        loc = ".".join([prefix] * bool(prefix) + [_key(p) for p in e["loc"]])
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        where = f"{source}: " if source else ""
        lines.append(f"{where}{loc}: {msg}")
    return "\n".join(lines)


# the required methods of every role's contract (never mistaken for a misspelt optional one)
_REQUIRED = {m for proto in PROTOCOLS.values() for m in vars(proto) if not m.startswith("_")}


def _check_overrides(cls: type, role: str, plugin: str) -> None:
    """A public member whose name is one letter or two off an optional member of Component is a
    misspelt override (``corected``): the framework would never call it. Refuse it by name."""
    base = set(dir(Component)) | _REQUIRED
    for member in vars(cls):
        if member.startswith("_") or member in base:
            continue
        close = difflib.get_close_matches(member, OPTIONAL_MEMBERS, n=1, cutoff=0.85)
        if close:
            raise PluginError(
                f"plugin {plugin!r}: {role} {getattr(cls, 'name', cls.__name__)!r} defines "
                f"{member!r}, which the framework never calls; did you mean {close[0]!r}?"
            )


class Registry:
    def __init__(self) -> None:
        self._entries: dict[str, dict[str, Entry]] = {role: {} for role in ROLE_NAMES}
        self._current_plugin = "<unknown>"
        self._current_version = ""

    # The plugin manager sets who is registering, so errors and listings can name the plugin.
    def _set_plugin(self, plugin: str, version: str) -> None:
        self._current_plugin, self._current_version = plugin, version

    def add(self, role: str, cls: type) -> None:
        if role not in self._entries:
            raise PluginError(
                f"plugin {self._current_plugin!r} registers {getattr(cls, '__name__', cls)!r} "
                f"under unknown role {role!r}; roles are: {', '.join(self._entries)}"
            )
        if not (isinstance(cls, type) and issubclass(cls, Component)):
            raise PluginError(
                f"plugin {self._current_plugin!r} registers {getattr(cls, '__name__', cls)!r} as a "
                f"{role}, but it does not subclass pfslam.components.Component (the base that "
                "supplies every role's optional members)"
            )
        _check_overrides(cls, role, self._current_plugin)
        name = getattr(cls, "name", "")
        if not isinstance(name, str) or not name:
            raise PluginError(
                f"plugin {self._current_plugin!r}: {cls!r} has no `name` (a non-empty ClassVar[str])"
            )
        params = getattr(cls, "Params", None)
        if not (isinstance(params, type) and issubclass(params, BaseModel)):
            raise PluginError(
                f"plugin {self._current_plugin!r}: {role} {name!r} has no pydantic `Params` model"
            )
        if params.model_config.get("extra") != "forbid":
            raise PluginError(
                f"plugin {self._current_plugin!r}: {role} {name!r}: Params must set extra='forbid' "
                "so that typos in a config are errors"
            )
        old = self._entries[role].get(name)
        if old is not None:
            raise PluginError(
                f"duplicate {role} name {name!r}: registered by plugin {old.plugin!r} "
                f"and again by plugin {self._current_plugin!r}"
            )
        self._entries[role][name] = Entry(role, name, cls, self._current_plugin, self._current_version)

    # ------------------------------------------------------------------ queries

    def roles(self) -> list[str]:
        """Every role, in the roles table's order (roles with no component included)."""
        return list(self._entries)

    def names(self, role: str) -> list[str]:
        return sorted(self._entries[role])

    def entries(self, role: str | None = None) -> Iterator[Entry]:
        for r in ROLE_NAMES if role is None else (role,):
            for name in sorted(self._entries[r]):
                yield self._entries[r][name]

    def get(self, role: str, name: str, *, source: str | None = None) -> Entry:
        """The entry of ``name``; an unknown one is an error listing the role's names (with
        ``source``: ``file: role.name: ...``, as config errors read)."""
        if role not in self._entries:
            raise ConfigError(f"unknown role {role!r}; roles are: {', '.join(self._entries)}")
        try:
            return self._entries[role][name]
        except KeyError:
            avail = ", ".join(self.names(role)) or "(none registered)"
            where = f"{source}: {role}.name" if source else role
            raise ConfigError(f"{where}: unknown name {name!r}; available: {avail}") from None

    def params(self, role: str, name: str, values: dict[str, Any] | None, *,
               key: str | None = None, source: str | None = None) -> BaseModel:
        """Validate ``values`` against the component's Params; errors name the key path."""
        entry = self.get(role, name, source=source)
        try:
            return entry.cls.Params.model_validate(values or {})
        except ValidationError as e:
            raise ConfigError(format_validation_error(e, key or f"{role}.params", source)) from None

    def build(self, role: str, spec: Any, rng: np.random.Generator | None = None, *,
              key: str | None = None, source: str | None = None) -> Any:
        """Build a component from ``spec`` (``{"name", "params"}`` mapping or object with those)."""
        name = spec["name"] if isinstance(spec, dict) else spec.name
        values = spec.get("params", {}) if isinstance(spec, dict) else spec.params
        entry = self.get(role, name, source=source)
        params = self.params(role, name, values, key=key, source=source)
        if rng is None:
            rng = np.random.default_rng(0)
        try:
            obj = entry.cls(params, rng=rng)
        except Exception as e:  # a component's constructor is plugin code
            from pfslam.errors import PfslamError

            if isinstance(e, PfslamError):
                raise
            raise PluginError(
                f"{role} {name!r} (plugin {entry.plugin!r}) failed to build: {type(e).__name__}: {e}"
            ) from e
        proto = PROTOCOLS[role]
        if not isinstance(obj, proto):
            missing = [m for m in proto.__dict__ if not m.startswith("_") and m != "name"
                       and callable(proto.__dict__[m]) and not hasattr(obj, m)]
            raise PluginError(
                f"{role} {name!r} (plugin {entry.plugin!r}) does not implement the {role} "
                f"contract; missing: {', '.join(missing) or '?'}"
            )
        obj._pfslam_plugin = entry.plugin  # so runtime errors can name the plugin
        return obj
