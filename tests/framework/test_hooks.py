"""Meta-tests in the style of datasette: every hook is documented and exercised."""

from __future__ import annotations

import inspect
import re
import types
from pathlib import Path

import pytest

from pfslam import hookimpl, hookspecs
from pfslam.manager import load_plugins

REPO = Path(__file__).resolve().parents[2]
HOOKS = sorted(n for n, f in vars(hookspecs).items() if n.startswith("pfslam_") and callable(f))


def test_hooks_exist():
    assert {"pfslam_register_components", "pfslam_add_commands", "pfslam_detect_dataset",
            "pfslam_run_start", "pfslam_step_end", "pfslam_run_end"} <= set(HOOKS)


@pytest.mark.parametrize("hook", HOOKS)
def test_hook_is_documented_in_readme(hook):
    readme = (REPO / "README.md").read_text()
    assert re.search(rf"`{hook}\b", readme), f"{hook} is not documented in README.md"


@pytest.mark.parametrize("hook", HOOKS)
def test_hook_has_docstring_saying_how_its_return_is_used(hook):
    doc = inspect.getdoc(getattr(hookspecs, hook)) or ""
    assert doc, hook
    # pytest's convention: the docstring's last paragraph says how the return value is used
    last = doc.strip().split("\n\n")[-1]
    assert re.search(r"\breturn", last, re.I), f"{hook}: the last paragraph must say how the return value is used"


@pytest.mark.parametrize("hook", HOOKS)
def test_hook_is_exercised_by_a_test(hook):
    texts = [p.read_text() for p in (REPO / "tests").rglob("test_*.py") if p.name != "test_hooks.py"]
    texts += [p.read_text() for p in (REPO / "tests").rglob("helpers.py")]
    texts.append((REPO / "tests" / "example_plugin" / "pfslam_topk" / "__init__.py").read_text())
    assert any(f"def {hook}(" in t for t in texts), f"no test implements {hook}"


def test_detect_dataset_first_result_wins(tmp_path):
    def detector(name, claim):
        mod = types.ModuleType(name)

        @hookimpl
        def pfslam_detect_dataset(path):
            return {"name": name, "params": {"path": str(path)}} if claim else None

        mod.pfslam_detect_dataset = pfslam_detect_dataset
        return mod

    p = load_plugins(autoload=False, builtins=(), extra=[detector("a", True), detector("b", False)])
    assert p.hook.pfslam_detect_dataset(path=tmp_path) == {"name": "a", "params": {"path": str(tmp_path)}}
    p = load_plugins(autoload=False, builtins=(), extra=[detector("b", False)])
    assert p.hook.pfslam_detect_dataset(path=tmp_path) is None


def test_add_commands_hook_adds_a_command():
    import typer
    from typer.testing import CliRunner

    from pfslam.cli import make_app

    mod = types.ModuleType("cmdplugin")

    @hookimpl
    def pfslam_add_commands(app):
        @app.command("hello")
        def hello() -> None:
            typer.echo("hello from a plugin")

    mod.pfslam_add_commands = pfslam_add_commands
    app = make_app(load_plugins(autoload=False, extra=[mod]))
    res = CliRunner().invoke(app, ["hello"])
    assert res.exit_code == 0 and "hello from a plugin" in res.output


def test_lifecycle_hooks_order(tmp_path):
    from pfslam import config as cfgmod
    from pfslam.runner import run

    from .helpers import BOX_CONFIG, Recorder, box_plugin

    rec = Recorder()
    f = tmp_path / "c.yaml"
    f.write_text(BOX_CONFIG)
    cfg, src = cfgmod.load_config(f, ["max_scans=5"])
    run(cfg, source=src, plugins=load_plugins(autoload=False, extra=[box_plugin()]), write=False,
        observers=(rec,))
    assert rec.calls == [("start", 5)] + [("step", k) for k in range(5)] + [("end", None)]
