"""The table of roles is the one source of the config's component keys, their defaults, the
random generators' order and the checkpointed roles."""

from __future__ import annotations

import numpy as np

from pfslam import config as cfgmod
from pfslam.components import CHECKPOINTED, PROTOCOLS, ROLE_NAMES, ROLES, Component
from pfslam.filter import component_rngs
from pfslam.manager import load_plugins


def test_config_has_one_component_block_per_role_in_table_order():
    fields = list(cfgmod.RunConfig.model_fields)
    blocks = [f for f in fields if f in ROLE_NAMES]
    assert blocks == list(ROLE_NAMES)
    assert cfgmod.COMPONENT_KEYS == ROLE_NAMES
    cfg = cfgmod.RunConfig()
    for role in ROLES:
        assert cfg.component(role.name).name == role.default


def test_every_default_component_is_registered():
    reg = load_plugins(autoload=False).registry
    for role in ROLES:
        assert role.default in reg.names(role.name), role.name


def test_rng_order_is_stable():
    # the generators of the existing roles must not change when a role is added (last)
    rngs = component_rngs(7)
    children = np.random.SeedSequence(7).spawn(len(ROLE_NAMES))
    assert list(rngs) == list(ROLE_NAMES)
    assert ROLE_NAMES[:8] == ("dataset", "motion", "observation", "resampler", "mapper", "stereo",
                              "texture", "loop_closure")
    for role, child in zip(ROLE_NAMES, children):
        assert rngs[role].random() == np.random.default_rng(child).random()


def test_checkpointed_roles_and_optional_members_are_declared():
    assert CHECKPOINTED == ("motion", "observation", "resampler", "mapper")
    for role in ROLES:
        assert set(PROTOCOLS) == set(ROLE_NAMES)
        for member in role.optional:
            assert hasattr(Component, member), (role.name, member)


def test_resolve_fills_every_role_including_loop_closure():
    reg = load_plugins(autoload=False).registry
    cfg, src = cfgmod.load_config("sim-degraded")
    res = cfgmod.resolve(cfg, reg, src)
    assert res.loop_closure.name == "pose-graph"
    assert "keyframe_distance" in res.loop_closure.params
    for key in ROLE_NAMES:
        expected = set(reg.get(key, res.component(key).name).cls.Params.model_fields)
        assert set(res.component(key).params) == expected, key
