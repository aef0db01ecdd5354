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
COUNT = {"cases": 0, "errors": 0}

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


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_corrupted_config_is_config_error_or_valid(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("cfg") / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    COUNT["cases"] += 1
    try:
        cfg, src = cfgmod.load_config(p)
        cfgmod.resolve(cfg, PLUGINS.registry, src)
    except ConfigError as e:
        COUNT["errors"] += 1
        for line in str(e).splitlines():
            assert line.startswith(f"{p}") or line.startswith("--set"), line


def test_report_generated_cases():
    # run after the property test in file order: the catalogue says how many generated cases ran
    print(f"\nconfig fuzz: {COUNT['cases']} generated configs, {COUNT['errors']} rejected with ConfigError")
    assert COUNT["cases"] >= 1
