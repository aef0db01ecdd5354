"""Role -> name -> component class, filled by the ``pfslam_register_components`` hook."""

from __future__ import annotations

import difflib
import importlib
import re
from typing import Any, Iterator

import numpy as np
from pydantic import BaseModel, ValidationError

from pfslam.components import OPTIONAL_MEMBERS, PROTOCOLS, ROLE_NAMES, Component
from pfslam.errors import ConfigError, PluginError


class Entry:
    """One registered component. A built-in registers a *lazy* entry (``"module:Class"``): its
    module, which may import numba, scipy or OpenCV, is imported the first time ``cls`` (or, when
    no ``params`` model was given, ``params`` / ``summary``) is needed, so that listing the CLI's
    commands or building one component never imports every plugin's kernels."""

    __slots__ = ("role", "name", "plugin", "version", "_cls", "_target", "_params", "_summary")

    def __init__(self, role: str, name: str, cls: type | str, plugin: str, version: str, *,
                 params: type | None = None, summary: str | None = None) -> None:
        self.role, self.name, self.plugin, self.version = role, name, plugin, version
        self._cls = cls if isinstance(cls, type) else None
        self._target = None if isinstance(cls, type) else cls
        self._params, self._summary = params, summary

    def __repr__(self) -> str:
        what = self._cls.__name__ if self._cls is not None else repr(self._target)
        return f"Entry({self.role!r}, {self.name!r}, {what}, plugin={self.plugin!r})"

    @property
    def loaded(self) -> bool:
        """True once the component's class has been imported."""
        return self._cls is not None

    @property
    def cls(self) -> type:
        """The component class (imported now if the entry is lazy, and checked as ``add`` checks
        a class: a ``Component`` with this name and, if one was given, this Params model)."""
        if self._cls is None:
            self._cls = _load_lazy(self)
        return self._cls

    @property
    def params(self) -> type[BaseModel]:
        """The component's pydantic Params model."""
        return self._params if self._params is not None else self.cls.Params

    @property
    def summary(self) -> str:
        if self._summary is not None and self._cls is None:
            return self._summary
        s = getattr(self.cls, "summary", "")
        if s:
            return s
        doc = (self.cls.__doc__ or "").strip()
        return doc.splitlines()[0] if doc else ""


def _load_lazy(entry: Entry) -> type:
    """Import ``module:Class`` of a lazy entry and check it as ``Registry.add`` checks a class."""
    modname, _, clsname = str(entry._target).partition(":")
    try:
        cls = getattr(importlib.import_module(modname), clsname)
    except (ImportError, AttributeError) as e:
        raise PluginError(f"plugin {entry.plugin!r}: {entry.role} {entry.name!r} refers to "
                          f"{entry._target!r}, which does not import: {type(e).__name__}: {e}") from e
    _check_class(cls, entry.role, entry.plugin)
    if getattr(cls, "name", None) != entry.name:
        raise PluginError(f"plugin {entry.plugin!r}: {entry._target!r} is named "
                          f"{getattr(cls, 'name', None)!r}, but was registered as {entry.name!r}")
    if entry._params is not None and cls.Params is not entry._params:
        raise PluginError(f"plugin {entry.plugin!r}: {entry.role} {entry.name!r}: the Params model "
                          f"registered is not {entry._target}.Params")
    return cls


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


def _check_params(params: Any, role: str, name: str, plugin: str) -> None:
    if not (isinstance(params, type) and issubclass(params, BaseModel)):
        raise PluginError(f"plugin {plugin!r}: {role} {name!r} has no pydantic `Params` model")
    if params.model_config.get("extra") != "forbid":
        raise PluginError(
            f"plugin {plugin!r}: {role} {name!r}: Params must set extra='forbid' "
            "so that typos in a config are errors"
        )


def _check_class(cls: Any, role: str, plugin: str) -> None:
    """What every registered class must be: a named ``Component`` with a strict Params model."""
    if not (isinstance(cls, type) and issubclass(cls, Component)):
        raise PluginError(
            f"plugin {plugin!r} registers {getattr(cls, '__name__', cls)!r} as a "
            f"{role}, but it does not subclass pfslam.components.Component (the base that "
            "supplies every role's optional members)"
        )
    _check_overrides(cls, role, plugin)
    name = getattr(cls, "name", "")
    if not isinstance(name, str) or not name:
        raise PluginError(f"plugin {plugin!r}: {cls!r} has no `name` (a non-empty ClassVar[str])")
    _check_params(getattr(cls, "Params", None), role, name, plugin)


class Registry:
    def __init__(self) -> None:
        self._entries: dict[str, dict[str, Entry]] = {role: {} for role in ROLE_NAMES}
        self._current_plugin = "<unknown>"
        self._current_version = ""

    # The plugin manager sets who is registering, so errors and listings can name the plugin.
    def _set_plugin(self, plugin: str, version: str) -> None:
        self._current_plugin, self._current_version = plugin, version

    def add(self, role: str, cls: type | str, *, name: str | None = None,
            params: type | None = None, summary: str | None = None) -> None:
        """Register ``cls`` (a ``Component`` subclass) under ``role``.

        ``cls`` may also be a lazy reference ``"package.module:ClassName"`` with its ``name``:
        the module is imported only when the component is built, validated or described. Give
        ``params`` (its Params model, from a module that imports cheaply) so that validating a
        config does not import the module either; ``summary`` is the one line ``pfslam plugins``
        shows until the class is loaded."""
        if role not in self._entries:
            raise PluginError(
                f"plugin {self._current_plugin!r} registers {getattr(cls, '__name__', cls)!r} "
                f"under unknown role {role!r}; roles are: {', '.join(self._entries)}"
            )
        if isinstance(cls, str):
            if not re.fullmatch(r"[\w.]+:\w+", cls) or not isinstance(name, str) or not name:
                raise PluginError(
                    f"plugin {self._current_plugin!r}: a lazy {role} is registered as "
                    f"'package.module:ClassName' with its name=; got {cls!r}, name={name!r}"
                )
            if params is not None:
                _check_params(params, role, name, self._current_plugin)
        else:
            _check_class(cls, role, self._current_plugin)
            name = cls.name
            params = None
        old = self._entries[role].get(name)
        if old is not None:
            raise PluginError(
                f"duplicate {role} name {name!r}: registered by plugin {old.plugin!r} "
                f"and again by plugin {self._current_plugin!r}"
            )
        self._entries[role][name] = Entry(role, name, cls, self._current_plugin, self._current_version,
                                          params=params, summary=summary)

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
            return entry.params.model_validate(values or {})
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
