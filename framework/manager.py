"""The plugin manager (DESIGN.md's `plugins.py`; renamed because `pfslam.plugins` is the built-in plugins package).

A manager is built fresh for each command (no module-level singleton), so tests stay isolated.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, Iterable

import pluggy

from pfslam import hookspecs
from pfslam.errors import PfslamError, PluginError

if TYPE_CHECKING:  # pfslam.registry imports numpy and pydantic: only when components are needed
    from pfslam.registry import Registry

ENTRY_POINT_GROUP = "pfslam"
DISABLE_AUTOLOAD_ENV = "PFSLAM_DISABLE_PLUGIN_AUTOLOAD"
BLOCK_ENV = "PFSLAM_BLOCK_PLUGINS"  # comma-separated plugin names not to load

BUILTIN_PLUGINS: tuple[str, ...] = (
    "pfslam.plugins.datasets.kaist",
    "pfslam.plugins.datasets.sim",
    "pfslam.plugins.datasets.carmen",
    "pfslam.plugins.datasets.breezy",
    "pfslam.plugins.datasets.rosbag",
    "pfslam.plugins.motion",
    "pfslam.plugins.observation",
    "pfslam.plugins.resampling",
    "pfslam.plugins.mapping",
    "pfslam.plugins.texture",
    "pfslam.plugins.surface",
    "pfslam.plugins.loopclosure",
    "pfslam.plugins.viewer",  # skipped without rerun-sdk (the [viewer] extra)
)


@dataclass
class Plugins:
    """A loaded plugin manager and the component registry its plugins filled."""

    pm: pluggy.PluginManager
    _registry: Registry | None = None  # filled on first use when load_plugins(components=False)
    versions: dict[str, str] = field(default_factory=dict)  # plugin name -> version

    @property
    def registry(self) -> Registry:
        """The components the plugins registered (``pfslam_register_components`` runs on first
        use if ``load_plugins`` was told not to fill it)."""
        if self._registry is None:
            self._registry = _fill_registry(self.pm, self.versions)
        return self._registry

    @property
    def hook(self):
        return self.pm.hook

    def call(self, hook: str, *, after: str | None = None, **kwargs: Any) -> Any:
        """Call ``hook`` with ``kwargs``; an exception in a plugin's implementation becomes a
        :class:`PluginError` naming the plugin and the hook (``after``: what is already done,
        for the message). Known pfslam errors and interrupts pass unchanged."""
        caller = getattr(self.pm.hook, hook)
        try:
            return caller(**kwargs)
        except (PfslamError, KeyboardInterrupt, SystemExit):
            raise
        except Exception as e:
            plugin = _failing_plugin(caller, e)
            note = f" ({after})" if after else ""
            raise PluginError(f"plugin {plugin!r} failed in hook {hook}: {type(e).__name__}: {e}"
                              f"{note}") from e


def _failing_plugin(caller: Any, error: BaseException) -> str:
    """The plugin whose implementation of the hook raised ``error`` (from its traceback)."""
    codes = {impl.function.__code__: impl.plugin_name for impl in caller.get_hookimpls()
             if hasattr(impl.function, "__code__")}
    tb = error.__traceback__
    name = "?"
    while tb is not None:
        name = codes.get(tb.tb_frame.f_code, name)
        tb = tb.tb_next
    return name


def _autoload_disabled() -> bool:
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _blocked_from_env() -> set[str]:
    return {p.strip() for p in os.environ.get(BLOCK_ENV, "").split(",") if p.strip()}


# the version of a built-in plugin is pfslam's own: read from the metadata only when components
# are registered (listing the commands for --help needs no version)
_BUILTIN = "<builtin>"


def load_plugins(
    *,
    builtins: Iterable[str] = BUILTIN_PLUGINS,
    extra: Iterable[object] = (),
    autoload: bool | None = None,
    block: Iterable[str] = (),
    components: bool = True,
) -> Plugins:
    """Build a plugin manager, register plugins and fill a fresh registry.

    ``extra`` are plugin objects (modules or instances) registered after the built-ins, as a test
    would. ``autoload=None`` loads the entry-point group unless ``PFSLAM_DISABLE_PLUGIN_AUTOLOAD``
    is set. ``block`` (and ``PFSLAM_BLOCK_PLUGINS``) name plugins not to load.
    ``components=False`` defers ``pfslam_register_components`` to the first use of ``registry``
    (the CLI's app needs only ``pfslam_add_commands``, and --help must stay fast).
    """
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    blocked = set(block) | _blocked_from_env()
    for name in blocked:
        pm.set_blocked(name)
    versions: dict[str, str] = {}

    for modname in builtins:
        if pm.is_blocked(modname):
            continue
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name == modname:
                continue  # a built-in that this installation does not ship
            raise
        pm.register(mod, name=modname)
        versions[modname] = _BUILTIN  # resolved when the registry is filled (see _fill_registry)

    if autoload is None:
        autoload = not _autoload_disabled()
    if autoload:
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if pm.is_blocked(ep.name) or pm.get_plugin(ep.name) is not None:
                continue
            try:
                plugin = ep.load()
            except Exception as e:
                raise PluginError(
                    f"plugin {ep.name!r} (entry point {ep.value!r}) failed to import: "
                    f"{type(e).__name__}: {e}"
                ) from e
            pm.register(plugin, name=ep.name)
            dist = getattr(ep, "dist", None)
            versions[ep.name] = f"{dist.name} {dist.version}" if dist is not None else "?"

    for i, plugin in enumerate(extra):
        name = getattr(plugin, "__name__", None) or f"{type(plugin).__name__}-{i}"
        if pm.is_blocked(name):
            continue
        pm.register(plugin, name=name)
        versions[name] = getattr(plugin, "__version__", "local")

    try:
        pm.check_pending()
    except pluggy.PluginValidationError as e:
        known = ", ".join(sorted(n for n in dir(hookspecs) if n.startswith("pfslam_")))
        raise PluginError(f"{e}; pfslam's hooks are: {known}") from None

    plugins = Plugins(pm=pm, versions=versions)
    if components:
        plugins.registry  # noqa: B018  (registration errors surface here, from load_plugins)
    return plugins


def _fill_registry(pm: pluggy.PluginManager, versions: dict[str, str]) -> Registry:
    """A fresh registry filled by every plugin's ``pfslam_register_components``."""
    from pfslam.registry import Registry

    registry = Registry()
    for impl in pm.hook.pfslam_register_components.get_hookimpls():  # registration order
        version = versions.get(impl.plugin_name, "")
        if version == _BUILTIN:
            from pfslam import __version__

            version = f"pfslam {__version__}"
        registry._set_plugin(impl.plugin_name, version)
        try:
            impl.function(registry=registry) if _accepts(impl, "registry") else impl.function()
        except PfslamError:
            raise
        except Exception as e:
            raise PluginError(f"plugin {impl.plugin_name!r} failed in hook pfslam_register_components: "
                              f"{type(e).__name__}: {e}") from e
    registry._set_plugin("<unknown>", "")
    return registry


def _accepts(impl: pluggy.HookImpl, arg: str) -> bool:
    return arg in impl.argnames
