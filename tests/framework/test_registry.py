"""Registry and plugin manager: names, duplicates, typos, entry points, blocking."""

from __future__ import annotations

import types

import numpy as np
import pytest
from pydantic import Field

from pfslam import hookimpl
from pfslam.components import Component, Params, ResamplerBase
from pfslam.errors import ConfigError, PluginError
from pfslam.manager import load_plugins


class Dummy(ResamplerBase):
    name = "dummy"
    summary = "test resampler"

    class Params(Params):
        neff_threshold: float = Field(0.5, ge=0, le=1)
        k: int = 1

    def indices(self, weights):
        return np.zeros(weights.shape[0], dtype=np.int64)


def plugin_module(name: str, *classes, role: str = "resampler"):
    mod = types.ModuleType(name)

    @hookimpl
    def pfslam_register_components(registry):
        for c in classes:
            registry.add(role, c)

    mod.pfslam_register_components = pfslam_register_components
    return mod


def test_builtin_components_by_role(plugins):
    reg = plugins.registry
    # every role the design names exists, even if a plugin fills it later
    assert set(reg.roles()) == {"dataset", "motion", "observation", "resampler", "mapper", "stereo", "texture",
                                 "loop_closure", "surface"}


def test_register_and_build_validates_params(plugins):
    p = load_plugins(autoload=False, extra=[plugin_module("t1", Dummy)])
    obj = p.registry.build("resampler", {"name": "dummy", "params": {"k": 3}}, np.random.default_rng(0))
    assert obj.params.k == 3 and obj._pfslam_plugin == "t1"
    with pytest.raises(ConfigError, match=r"resampler\.params\.kk: unknown key"):
        p.registry.build("resampler", {"name": "dummy", "params": {"kk": 3}})
    with pytest.raises(ConfigError, match=r"resampler\.params\.k: Input should be a valid integer"):
        p.registry.build("resampler", {"name": "dummy", "params": {"k": "many"}})


def test_duplicate_name_names_both_plugins():
    with pytest.raises(PluginError, match=r"duplicate resampler name 'dummy'.*'first'.*'second'"):
        load_plugins(autoload=False, builtins=(), extra=[plugin_module("first", Dummy),
                                                         plugin_module("second", Dummy)])


def test_unknown_name_lists_available():
    p = load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", Dummy)])
    with pytest.raises(ConfigError, match=r"unknown name 'nope'; available: dummy"):
        p.registry.get("resampler", "nope")


def test_unknown_role_and_bad_component_class():
    class NoName(Component):
        class Params(Params):
            pass

    with pytest.raises(PluginError, match="unknown role 'resamplr'"):
        load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", Dummy, role="resamplr")])
    with pytest.raises(PluginError, match="has no `name`"):
        load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", NoName)])

    class Loose(Dummy):
        name = "loose"

        class Params(Dummy.Params):
            model_config = {"extra": "allow"}

    with pytest.raises(PluginError, match="extra='forbid'"):
        load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", Loose)])


def test_misspelt_hook_implementation_fails_loudly():
    mod = types.ModuleType("typo_plugin")

    @hookimpl
    def pfslam_register_component(registry):  # missing the final "s"
        pass

    mod.pfslam_register_component = pfslam_register_component
    with pytest.raises(PluginError, match="typo_plugin.*pfslam_register_component"):
        load_plugins(autoload=False, builtins=(), extra=[mod])


def test_component_not_implementing_contract():
    class Half(Component):
        name = "half"

        class Params(Params):
            pass

    p = load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", Half)])
    with pytest.raises(PluginError, match=r"does not implement the resampler contract; missing: .*indices"):
        p.registry.build("resampler", {"name": "half"})


def test_constructor_error_names_plugin():
    class Boom(Dummy):
        name = "boom"

        def __init__(self, params, *, rng):
            raise RuntimeError("no GPU")

    p = load_plugins(autoload=False, builtins=(), extra=[plugin_module("boomer", Boom)])
    with pytest.raises(PluginError, match=r"resampler 'boom' \(plugin 'boomer'\) failed to build: RuntimeError: no GPU"):
        p.registry.build("resampler", {"name": "boom"})


def test_block_plugin_by_name(monkeypatch):
    mods = [plugin_module("keep", Dummy)]
    p = load_plugins(autoload=False, builtins=(), extra=mods, block=["keep"])
    assert p.registry.names("resampler") == []
    monkeypatch.setenv("PFSLAM_BLOCK_PLUGINS", "keep")
    p = load_plugins(autoload=False, builtins=(), extra=mods)
    assert p.registry.names("resampler") == []


def test_managers_are_isolated():
    a = load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", Dummy)])
    b = load_plugins(autoload=False, builtins=())
    assert a.registry.names("resampler") == ["dummy"] and b.registry.names("resampler") == []
    assert a.pm is not b.pm


def test_registration_order_is_builtins_then_extra():
    seen = []

    def mk(name):
        mod = types.ModuleType(name)

        @hookimpl
        def pfslam_register_components(registry):
            seen.append(name)

        mod.pfslam_register_components = pfslam_register_components
        return mod

    load_plugins(autoload=False, builtins=(), extra=[mk("a"), mk("b"), mk("c")])
    assert seen == ["a", "b", "c"]


def test_component_must_subclass_component():
    class Bare:
        name = "bare"

        class Params(Params):
            pass

        def should_resample(self, weights):
            return False

        def indices(self, weights):
            return np.arange(weights.shape[0])

    with pytest.raises(PluginError, match=r"'Bare' as a resampler, but it does not subclass "
                                          r"pfslam.components.Component"):
        load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", Bare)])


@pytest.mark.parametrize("typo, meant", [("resampeld", "resampled"), ("corected", "corrected"),
                                         ("state_dic", "state_dict")])
def test_misspelt_optional_member_is_refused(typo, meant):
    cls = type("Typo", (Dummy,), {"name": "typo", typo: lambda self, *a: None})
    with pytest.raises(PluginError, match=rf"defines '{typo}', which the framework never calls; "
                                          rf"did you mean '{meant}'\?"):
        load_plugins(autoload=False, builtins=(), extra=[plugin_module("t", cls)])


def test_optional_members_have_no_op_defaults():
    d = Dummy(Dummy.Params(), rng=np.random.default_rng(0))
    assert d.resampled(np.arange(3)) is None and d.corrected(np.zeros((3, 3)), np.zeros((3, 3))) is None
    assert d.state_dict() == {} and d.weights_particles and d.closes

    class Learner(Dummy):
        name = "learner"

        def corrected(self, before, after):
            pass

    from pfslam.components import overrides

    assert overrides(Learner(Dummy.Params(), rng=np.random.default_rng(0)), "corrected")
    assert not overrides(d, "corrected")
