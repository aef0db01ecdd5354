"""Config loading: structure, params, overrides, one-line errors with file and key path."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from pfslam import config as cfgmod
from pfslam.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_default_config_is_the_simulator():
    cfg, source = cfgmod.load_config()
    assert cfg.dataset.name == "sim" and cfg.dataset.params["preset"] == "city-loop"
    assert Path(source).name == "default.yaml"


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    p = write(tmp_path, "seed: 0\nparticles: [1, 2\n")
    with pytest.raises(ConfigError) as e:
        cfgmod.load_config(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}:3:") or msg.startswith(f"{p}:2:"), msg
    assert "invalid YAML" in msg and "\n" not in msg


def test_wrong_type_and_unknown_key_name_key_path(tmp_path):
    p = write(tmp_path, "particles: many\nmapper: {name: logodds, parms: {}}\n")
    with pytest.raises(ConfigError) as e:
        cfgmod.load_config(p)
    lines = str(e.value).splitlines()
    assert f"{p}: particles: Input should be a valid integer" in lines  # strict: no string parsing
    assert f"{p}: mapper.parms: unknown key" in lines


def test_out_of_range_values(tmp_path):
    p = write(tmp_path, "particles: -3\nupdate_every: 0\n")
    with pytest.raises(ConfigError) as e:
        cfgmod.load_config(p)
    msg = str(e.value)
    assert "particles: Input should be greater than or equal to 1" in msg
    assert "update_every: Input should be greater than or equal to 1" in msg


def test_not_a_mapping(tmp_path):
    with pytest.raises(ConfigError, match="expected a mapping of config keys, got list"):
        cfgmod.load_config(write(tmp_path, "- 1\n- 2\n"))


def test_missing_file_lists_shipped_configs():
    with pytest.raises(ConfigError, match=r"no-such: no such config file \(shipped configs: .*default"):
        cfgmod.load_config("no-such")


def test_shipped_name_resolves():
    cfg, source = cfgmod.load_config("dead-reckoning")
    assert cfg.particles == 1 and Path(source).name == "dead-reckoning.yaml"


def test_set_overrides():
    cfg, _ = cfgmod.load_config(None, ["particles=200", "mapper.params.resolution=0.25",
                                       "scan.z_min=null", "dataset.params.preset=tiny"])
    assert cfg.particles == 200
    assert cfg.mapper.params == {"resolution": 0.25}
    assert cfg.scan.z_min is None
    assert cfg.dataset.params["preset"] == "tiny"


@pytest.mark.parametrize("bad, match", [
    ("particles", "expected KEY.PATH=VALUE"),
    ("=3", "empty key path"),
    ("seed.x=1", "seed is a int, not a mapping"),
])
def test_bad_overrides(bad, match):
    with pytest.raises(ConfigError, match=match):
        cfgmod.load_config(None, [bad])


def test_override_type_error_is_one_line():
    with pytest.raises(ConfigError, match=r"default.yaml: particles: Input should be a valid integer"):
        cfgmod.load_config(None, ["particles=lots"])


def test_every_shipped_config_validates(plugins):
    """Every file in configs/ loads and resolves against the registered components."""
    files = sorted((REPO / "configs").glob("*.yaml"))
    assert files, "configs/ is empty"
    for f in files:
        cfg, source = cfgmod.load_config(f)
        resolved = cfgmod.resolve(cfg, plugins.registry, source)
        assert resolved.dataset.name == cfg.dataset.name


def test_resolved_round_trip(plugins, tmp_path):
    cfg, source = cfgmod.load_config(None, ["particles=42"])
    resolved = cfgmod.resolve(cfg, plugins.registry, source)
    p = tmp_path / "config.yaml"
    p.write_text(cfgmod.dump_config(resolved))
    again, src2 = cfgmod.load_config(p)
    assert cfgmod.resolve(again, plugins.registry, src2) == resolved
    # the dump holds every default, component params included
    data = yaml.safe_load(p.read_text())
    assert data["particles"] == 42 and "neff_threshold" in data["resampler"]["params"]


def test_component_param_errors_name_file_and_key(plugins, tmp_path):
    p = write(tmp_path, "resampler: {name: systematic, params: {neff_treshold: 0.3}}\n")
    cfg, source = cfgmod.load_config(p)
    with pytest.raises(ConfigError, match=rf"^{p}: resampler.params.neff_treshold: unknown key$"):
        cfgmod.resolve(cfg, plugins.registry, source)
    p = write(tmp_path, "motion: {name: diffdrive-fgo}\n")
    cfg, source = cfgmod.load_config(p)
    with pytest.raises(ConfigError, match=rf"^{p}: motion.name: unknown name 'diffdrive-fgo'; available: .*diffdrive-fog"):
        cfgmod.resolve(cfg, plugins.registry, source)


# --------------------------------------------------------------------------- extends


def test_extends_merges_mappings_and_replaces_a_renamed_component(tmp_path):
    (tmp_path / "base.yaml").write_text(
        "particles: 50\nmotion: {name: diffdrive-fog, params: {sigma_v: 0.3, sigma_w: 0.1}}\n"
        "observation: {name: correlation, params: {search_xy: 2}}\nscan: {min_range: 2.0}\n")
    child = write(tmp_path, "extends: base\nmotion: {params: {sigma_w: 0.2}}\n"
                            "observation: {name: likelihood-field, params: {sigma: 0.2}}\n"
                            "scan: {max_range: 20.0}\n")
    cfg, _ = cfgmod.load_config(child)
    assert cfg.particles == 50
    assert cfg.motion.params == {"sigma_v": 0.3, "sigma_w": 0.2}
    assert cfg.observation.name == "likelihood-field" and cfg.observation.params == {"sigma": 0.2}
    assert cfg.scan.min_range == 2.0 and cfg.scan.max_range == 20.0


def test_extends_a_shipped_config_by_name(tmp_path):
    cfg, _ = cfgmod.load_config(write(tmp_path, "extends: default\nparticles: 7\n"))
    base, _ = cfgmod.load_config("default")
    assert cfg.particles == 7
    assert cfg.model_dump(exclude={"particles"}) == base.model_dump(exclude={"particles"})


def test_extends_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"c.yaml: extends: no-such: no such config file"):
        cfgmod.load_config(write(tmp_path, "extends: no-such\n"))
    with pytest.raises(ConfigError, match=r"c.yaml: extends: expected the name or path"):
        cfgmod.load_config(write(tmp_path, "extends: [a, b]\n"))
    (tmp_path / "a.yaml").write_text("extends: b\n")
    (tmp_path / "b.yaml").write_text("extends: a\n")
    with pytest.raises(ConfigError, match=r"extends: a cycle"):
        cfgmod.load_config(tmp_path / "a.yaml")




def test_set_component_name_drops_the_replaced_components_params():
    """`--set ROLE.name=X` switches the component: the old one's params mean nothing to X."""
    base = {"observation": {"name": "correlation", "params": {"search_xy": 4, "temperature": 5.0}},
            "mapper": {"name": "logodds", "params": {"resolution": 0.1}}}

    def apply(*ovs):
        return cfgmod.apply_overrides(copy.deepcopy(base), list(ovs))

    assert apply("observation.name=none")["observation"] == {"name": "none", "params": {}}
    # the same name again, or another key of the block: the params stay
    assert apply("observation.name=correlation")["observation"]["params"] == base["observation"]["params"]
    assert apply("observation.params.search_xy=2")["observation"]["params"]["temperature"] == 5.0
    # params given with the switch are kept, in either order
    for ovs in (("observation.name=other", "observation.params.k=1"),
                ("observation.params.k=1", "observation.name=other")):
        assert apply(*ovs)["observation"] == {"name": "other", "params": {"k": 1}}
    # other roles are untouched, and so is a key that is not a component
    assert apply("observation.name=none")["mapper"] == base["mapper"]
    assert apply("output.name=x")["observation"] == base["observation"]


def test_set_name_then_validates_against_the_new_component(plugins, tmp_path):
    cfg, src = cfgmod.load_config(None, ["observation.name=none"])
    resolved = cfgmod.resolve(cfg, plugins.registry, src)  # no "unknown key" from correlation's params
    assert resolved.observation.name == "none"
    again = cfgmod.override(resolved, ["observation.name=correlation"], src)
    assert again.observation.params == {}
    assert cfgmod.resolve(again, plugins.registry, src).observation.params["search_xy"] >= 1


def test_python_defaults_agree_with_default_yaml():
    """default.yaml states the defaults; the code's defaults are the same values."""
    from pfslam.manager import load_plugins

    reg = load_plugins(autoload=False).registry
    from_yaml, src = cfgmod.load_config()
    a = cfgmod.resolve(from_yaml, reg, src).model_dump()
    b = cfgmod.resolve(cfgmod.RunConfig(), reg, "<code>").model_dump()
    assert a == b


def test_a_local_config_named_like_its_parent_extends_the_shipped_one(tmp_path):
    own = tmp_path / "default.yaml"
    own.write_text("extends: default\nparticles: 9\n")
    cfg, _ = cfgmod.load_config(own)
    assert cfg.particles == 9 and cfg.dataset.name == "sim"
