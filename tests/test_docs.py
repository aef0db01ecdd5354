"""The documentation and the shipped configs agree with the code they describe."""

from __future__ import annotations

import re

import yaml

from pfslam import hookspecs
from pfslam.components import ROLE_NAMES as ROLES

from .conftest import REPO

README = (REPO / "README.md").read_text()
PLUGINS_MD = (REPO / "docs" / "plugins.md").read_text()
CONFIGS = sorted((REPO / "configs").glob("*.yaml"))


def test_readme_is_short():
    size = len(README.encode())
    assert size <= 15_000, f"README.md is {size} bytes; move details to docs/ (limit 15,000)"


def test_readme_install_and_test_commands_are_what_ci_runs():
    ci = (REPO / ".ci" / "run").read_text()
    assert 'pip install --quiet -e "$src[test]"' in ci
    assert 'pip install -e ".[test]"' in README
    test_cmd = "python -m pytest -q"
    assert re.search(rf"^{re.escape(test_cmd)}$", ci, re.M), ".ci/run no longer runs the README's test command"
    assert f"\n{test_cmd} " in README


def test_every_hook_is_documented():
    hooks = sorted(n for n in dir(hookspecs) if n.startswith("pfslam_"))
    assert len(hooks) >= 7
    for name in hooks:
        assert f"`{name}(" in PLUGINS_MD, f"docs/plugins.md does not document the hook {name}"
        assert f"`{name}(" in README, f"README.md does not name the hook {name}"


def test_every_role_is_documented():
    for role in ROLES:
        assert f"**{role}**" in PLUGINS_MD, f"docs/plugins.md has no contract for the role {role}"
        assert f"`{role}`" in README, f"README.md does not name the role {role}"


def test_readme_names_every_output_file():
    """Every file name the runner and the texture pass write appears in the README's tables."""
    pattern = re.compile(r'"([A-Za-z_]\w*\.(?:tum|csv|npy|json|png|ply|yaml|pkl))"')
    written = set()
    for f in ("runner.py", "texturing.py", "results.py", "filter.py"):
        written |= set(pattern.findall((REPO / "framework" / f).read_text()))
    assert {"trajectory.tum", "map.npy", "cloud.ply", "texture.json"} <= written
    for name in sorted(written):
        assert f"`{name}`" in README, f"README.md's output tables do not list {name}"


def test_shipped_configs_extend_default_with_short_comments():
    """Each non-default config holds only its differences from default.yaml, and its comments
    say why in at most 12 lines."""
    assert any(p.stem == "default" for p in CONFIGS)
    for p in CONFIGS:
        text = p.read_text()
        comments = sum(1 for line in text.splitlines() if "#" in line)
        assert comments <= 12, f"{p.name}: {comments} comment lines (at most 12)"
        data = yaml.safe_load(text)
        if p.stem == "default":
            assert "extends" not in data
        else:
            # a chain of shipped configs that ends at default.yaml
            seen, parent = {p.stem}, data.get("extends")
            while parent != "default":
                assert parent in {q.stem for q in CONFIGS} and parent not in seen, \
                    f"{p.name}: expected 'extends: default' or a shipped config that extends it"
                seen.add(parent)
                parent = yaml.safe_load((p.parent / f"{parent}.yaml").read_text()).get("extends")
