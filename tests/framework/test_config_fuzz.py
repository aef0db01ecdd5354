"""Corrupted configs (generated from valid ones by hypothesis) give ConfigError, never a crash."""

from __future__ import annotations

import copy
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pfslam import config as cfgmod
from pfslam.errors import ConfigError
from pfslam.manager import load_plugins

REPO = Path(__file__).resolve().parents[2]
BASE = yaml.safe_load((REPO / "configs" / "default.yaml").read_text())
PLUGINS = load_plugins(autoload=False)

junk = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                 st.text(max_size=8), st.lists(st.integers(), max_size=3),
                 st.dictionaries(st.text(max_size=5), st.integers(), max_size=2))


def paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from paths(v, prefix + (k,))


ALL_PATHS = list(paths(BASE)) + [("resampler", "params", "neff_threshold"), ("mapper", "params", "resolution"),
                                 ("motion", "params", "sigma_v"), ("observation", "params", "search_xy")]


@st.composite
def corrupted(draw):
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(ALL_PATHS))
        node = data
        for p in path[:-1]:
            if not isinstance(node.get(p), dict):
                node[p] = {}
            node = node[p]
        action = draw(st.sampled_from(["junk", "delete", "unknown"]))
        if action == "junk":
            node[path[-1]] = draw(junk)
        elif action == "delete":
            node.pop(path[-1], None)
        else:
            node[draw(st.text(min_size=1, max_size=6))] = draw(junk)
    return data


def _load_resolved(tmp_path_factory, data):
    """``data`` written as a config file and loaded as a run would (structure and params)."""
    p = tmp_path_factory.mktemp("cfg") / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    cfg, src = cfgmod.load_config(p)
    cfgmod.resolve(cfg, PLUGINS.registry, src)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_corrupted_config_is_config_error_or_valid(tmp_path_factory, data):
    p = tmp_path_factory.getbasetemp()
    try:
        _load_resolved(tmp_path_factory, data)
    except ConfigError as e:
        for line in str(e).splitlines():
            assert line.startswith(f"{p}") or line.startswith("--set"), line


def _strict_mappings(d, prefix=()):
    """Every mapping of a config whose keys are a model's fields (all forbid unknown keys)."""
    yield prefix
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _strict_mappings(v, prefix + (k,))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(list(_strict_mappings(BASE))),
       st.from_regex(r"[a-z][a-z_]{0,7}", fullmatch=True), junk)
def test_an_unknown_key_anywhere_is_refused_by_its_path(tmp_path_factory, where, key, value):
    data = copy.deepcopy(BASE)
    node = data
    for p in where:
        node = node[p]
    if key in node or (where and where[-1] == "params" and key in _fields(where)):
        return  # not unknown here
    node[key] = value
    try:
        _load_resolved(tmp_path_factory, data)
    except ConfigError as e:
        assert any(line.endswith(f"c.yaml: {'.'.join(where + (key,))}: unknown key")
                   for line in str(e).splitlines()), str(e)
    else:
        raise AssertionError(f"{'.'.join(where + (key,))} was accepted")


def _fields(where):
    """The Params fields of the component whose params ``where`` points at."""
    role = where[0]
    return set(PLUGINS.registry.get(role, BASE[role]["name"]).cls.Params.model_fields)
