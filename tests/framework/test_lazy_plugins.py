"""Start-up stays cheap: --version loads no plugin, --help and load_plugins import no kernel, and
lazy registry entries import their module only when the component is needed."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from pydantic import BaseModel, ConfigDict

from pfslam.errors import PluginError
from pfslam.registry import Registry


def _modules_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; return its output and the modules it imported."""
    script = ("import io, contextlib, json, sys\nbuf = io.StringIO()\n"
              "with contextlib.redirect_stdout(buf):\n"
              + "".join(f"    {line}\n" for line in code.splitlines())
              + "print(json.dumps({'out': buf.getvalue(), 'mods': sorted(sys.modules)}))\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


HEAVY = ("numpy", "numba", "scipy", "cv2", "open3d", "pydantic")


def _run_cli(args: list[str]) -> str:
    return ("from pfslam.cli import main\ntry:\n"
            f"    main({args!r})\nexcept SystemExit as e:\n    assert not e.code, e.code")


def test_version_loads_no_plugin():
    r = _modules_after(_run_cli(["--version"]))
    assert r["out"].startswith("pfslam ")
    assert not [m for m in r["mods"] if m.startswith("pfslam.plugins.")]
    assert not [m for m in r["mods"] if m.split(".")[0] in HEAVY]


def test_help_lists_plugin_commands_without_importing_kernels():
    r = _modules_after(_run_cli(["--help"]))
    assert "simulate" in r["out"] and "convert" in r["out"]
    assert not [m for m in r["mods"] if m.split(".")[0] in HEAVY]
    assert "pfslam.plugins.datasets.sim.cli" not in r["mods"]


def test_help_imports_no_click_package():
    """typer parses with its own copy of click: the click package costs start-up for nothing."""
    for args in (["--help"], ["run", "--help"]):
        r = _modules_after(_run_cli(args))
        assert "Usage" in r["out"] and "click" not in r["mods"], args


def test_version_attribute_is_the_installed_one():
    from importlib.metadata import version

    import pfslam

    assert pfslam.__version__ == version("pfslam")
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        pfslam.nonexistent  # noqa: B018


def test_load_plugins_imports_only_registration_modules():
    r = _modules_after("from pfslam.manager import load_plugins\n"
                       "p = load_plugins(autoload=False)\n"
                       "print(len(list(p.registry.entries())))")
    assert int(r["out"]) > 10
    assert not [m for m in r["mods"] if m.split(".")[0] in ("numba", "scipy", "cv2", "open3d")]
    for heavy in ("pfslam.plugins.observation.field", "pfslam.plugins.texture.sgbm",
                  "pfslam.plugins.datasets.kaist.dataset", "pfslam.plugins.loopclosure.posegraph"):
        assert heavy not in r["mods"]


def test_lazy_simulate_help_matches_the_command():
    from pfslam.lazycommands import LazyCommand
    from pfslam.manager import load_plugins

    import typer

    app = typer.Typer()
    app._pfslam_lazy = {}
    load_plugins(autoload=False, components=False).call("pfslam_add_commands", app=app)
    target, help_ = app._pfslam_lazy["simulate"]
    real = LazyCommand("simulate", target, help_).real()
    assert real.help.strip().splitlines()[0] == help_


def test_simulate_runs_through_the_lazy_command(tmp_path):
    from typer.testing import CliRunner

    from pfslam.cli import make_app

    res = CliRunner().invoke(make_app(), ["simulate", "--help"])
    assert res.exit_code == 0, res.output
    assert "--preset" in res.output


# ---------------------------------------------------------------- lazy registry entries


def test_lazy_entry_imports_on_first_use():
    reg = Registry()
    reg.add("resampler", "pfslam.plugins.resampling.resamplers:Systematic", name="systematic")
    entry = reg.get("resampler", "systematic")
    assert not entry.loaded
    from pfslam.plugins.resampling.resamplers import Systematic

    assert entry.cls is Systematic and entry.loaded
    assert entry.params is Systematic.Params
    assert reg.params("resampler", "systematic", {}) == Systematic.Params()


def test_lazy_entry_with_params_validates_without_import():
    class P(BaseModel):
        model_config = ConfigDict(extra="forbid")
        k: int = 1

    reg = Registry()
    reg.add("resampler", "pfslam_no_such_module:Thing", name="thing", params=P, summary="a thing")
    assert reg.params("resampler", "thing", {"k": 3}).k == 3
    assert reg.get("resampler", "thing").summary == "a thing"
    with pytest.raises(PluginError, match="does not import"):
        reg.get("resampler", "thing").cls


def test_lazy_entry_checks_the_class_it_loads():
    reg = Registry()
    reg.add("resampler", "pfslam.plugins.resampling.resamplers:Systematic", name="other")
    with pytest.raises(PluginError, match="registered as 'other'"):
        reg.get("resampler", "other").cls
    with pytest.raises(PluginError, match="package.module:ClassName"):
        reg.add("resampler", "not a reference", name="x")
    with pytest.raises(PluginError, match="package.module:ClassName"):
        reg.add("resampler", "pfslam.plugins.resampling.resamplers:Systematic")


def test_package_attributes_still_import():
    from pfslam.plugins.datasets.breezy import BreezyDataset, sniff_breezy
    from pfslam.plugins.observation import LikelihoodFieldObservation
    from pfslam.plugins.texture import SgbmStereo

    assert BreezyDataset.name == "breezy" and callable(sniff_breezy)
    assert LikelihoodFieldObservation.name == "likelihood-field"
    assert SgbmStereo.name == "sgbm"
    with pytest.raises(ImportError):
        from pfslam.plugins.observation import NoSuchThing  # noqa: F401
