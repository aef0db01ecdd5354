"""The CLI through typer's CliRunner: help, version, plugins, config tools, the error boundary."""

from __future__ import annotations

import json
import re

import pytest
import yaml
from typer.testing import CliRunner

from pfslam import __version__
from pfslam.cli import make_app
from pfslam.manager import load_plugins

from .helpers import BOX_CONFIG, box_plugin

runner = CliRunner()


@pytest.fixture
def app():
    return make_app()


def invoke(app, *args):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_help_lists_commands(app):
    res = invoke(app, "--help")
    assert res.exit_code == 0
    for cmd in ("run", "texture", "simulate", "eval", "plugins", "validate", "config"):
        assert re.search(rf"\b{cmd}\b", res.output), cmd
    assert invoke(app, "-h").exit_code == 0


def test_version(app):
    res = invoke(app, "--version")
    assert res.exit_code == 0 and res.output.strip() == f"pfslam {__version__}"


def test_plugins_lists_builtins_by_role(app):
    res = invoke(app, "plugins")
    assert res.exit_code == 0
    reg = load_plugins(autoload=False).registry
    for e in reg.entries():
        assert e.name in res.output
    for expected in ("diffdrive-fog", "correlation", "systematic", "logodds", "sim", "kaist", "sgbm",
                     "ground-painter"):
        assert expected in res.output
    res = invoke(app, "plugins", "--role", "resampler")
    assert "systematic" in res.output and "diffdrive-fog" not in res.output
    res = invoke(app, "plugins", "--role", "nope")
    assert res.exit_code == 2 and "expected one of dataset" in res.output


def test_usage_errors_are_usage_errors_not_bugs(app):
    for args in (("run", "--bogus"), ("plugins", "show", "x")):
        res = invoke(app, *args)
        assert res.exit_code == 2, res.output
        assert "unexpected error" not in res.output and "Traceback" not in res.output


def test_config_defaults_is_yaml_with_descriptions(app):
    res = invoke(app, "config", "defaults", "resampler", "systematic")
    assert res.exit_code == 0
    data = yaml.safe_load(res.output)
    assert data["name"] == "systematic" and "neff_threshold" in data["params"]
    assert "#" in res.output  # descriptions as comments
    res = invoke(app, "config", "defaults", "resampler", "nope")
    assert res.exit_code == 2 and "available:" in res.output


def test_config_show_resolves_defaults(app):
    res = invoke(app, "config", "show", "--set", "particles=7")
    assert res.exit_code == 0
    data = yaml.safe_load(res.output)
    assert data["particles"] == 7 and data["mapper"]["params"]


def test_validate_ok_and_errors(app, tmp_path):
    res = invoke(app, "validate", "default")
    assert res.exit_code == 0 and res.output.strip().endswith(": ok")
    bad = tmp_path / "bad.yaml"
    bad.write_text("particles: 0\nmotion: {name: diffdrive-fog, params: {sigma_vv: 1}}\n")
    res = invoke(app, "validate", str(bad))
    assert res.exit_code == 2
    assert f"error: {bad}: particles: Input should be greater than or equal to 1" in res.output
    assert "Traceback" not in res.output
    bad.write_text("seed: [\n")
    res = invoke(app, "validate", str(bad))
    assert res.exit_code == 2 and "invalid YAML" in res.output and len(res.output.strip().splitlines()) == 1
    bad.write_text("motion: {name: diffdrive-fog, params: {sigma_vv: 1}}\n")
    res = invoke(app, "validate", str(bad))
    assert res.exit_code == 2 and f"{bad}: motion.params.sigma_vv: unknown key" in res.output


def test_unexpected_error_is_traceback_exit_1(app, monkeypatch):
    def boom(*a, **k):
        raise ZeroDivisionError("bug")

    monkeypatch.setattr("pfslam.manager.load_plugins", boom)
    res = runner.invoke(app, ["plugins"])
    assert res.exit_code == 1
    assert "Traceback" in res.output and "ZeroDivisionError" in res.output
    assert "a bug; please report it" in res.output


def test_run_and_eval_commands(tmp_path, monkeypatch):
    """`pfslam run CONFIG --out DIR` then `pfslam eval` on its files."""
    import pfslam.manager as manager

    real = manager.load_plugins
    monkeypatch.setattr(manager, "load_plugins", lambda **kw: real(autoload=False, extra=[box_plugin()]))
    app = make_app()
    cfgf = tmp_path / "box.yaml"
    cfgf.write_text(BOX_CONFIG)
    out = tmp_path / "run"
    res = invoke(app, "run", str(cfgf), "--out", str(out), "--set", "particles=10", "-q")
    assert res.exit_code == 0, res.output
    assert res.output.strip() == str(out)
    assert yaml.safe_load((out / "config.yaml").read_text())["particles"] == 10
    res = invoke(app, "eval", str(out / "trajectory.tum"), str(out / "reference.tum"),
                 "--json", str(tmp_path / "e.json"), "--plot", str(tmp_path / "e.png"))
    assert res.exit_code == 0, res.output
    d = json.loads((tmp_path / "e.json").read_text())
    m = json.loads((out / "metrics.json").read_text())
    assert d["ate"]["rmse"] == pytest.approx(m["accuracy"]["ate"]["rmse"], abs=1e-4)
    assert (tmp_path / "e.png").stat().st_size > 0
    res = invoke(app, "run", str(cfgf), "--set", "particles=-1")
    assert res.exit_code == 2 and "particles: Input should be greater than or equal to 1" in res.output


def test_run_with_unrecognized_data_path(app, tmp_path):
    res = invoke(app, "run", "--data", str(tmp_path))
    assert res.exit_code == 2 and "no dataset plugin recognizes this path" in res.output


def test_eval_bad_file(app, tmp_path):
    f = tmp_path / "x.tum"
    f.write_text("0 1 2\n")
    res = invoke(app, "eval", str(f), str(f))
    assert res.exit_code == 2 and f"{f}:1: expected 8 columns" in res.output


def test_every_command_help_exits_cleanly(app):
    for cmd in (["run"], ["texture"], ["eval"], ["plugins"], ["validate"], ["config", "defaults"],
                ["config", "show"], ["simulate"]):
        res = invoke(app, *cmd, "--help")
        assert res.exit_code == 0, (cmd, res.output)
        assert "Traceback" not in res.output and "unexpected error" not in res.output


def test_run_data_uses_the_detected_config(tmp_path, monkeypatch, shared_data):
    """`pfslam run --data exp1.dat` starts from the rover's config (2D lidar: no height band)."""
    from pfslam.config import load_config_for
    from pfslam.manager import load_plugins

    p = shared_data / "breezyslam_mines" / "exp1.dat"
    cfg, source = load_config_for(None, ["particles=7"], p, load_plugins(autoload=False))
    assert source.endswith("breezy-mines.yaml")
    assert cfg.dataset.name == "breezy" and cfg.dataset.params == {"path": str(p.resolve())}
    assert cfg.scan.z_min is None and cfg.particles == 7
    cfg, source = load_config_for("default", [], p, load_plugins(autoload=False))  # an explicit CONFIG wins
    assert source.endswith("default.yaml") and cfg.dataset.name == "breezy"


def test_a_broken_plugin_is_reported_once_and_spares_help(monkeypatch):
    from pfslam.errors import PluginError

    def broken(*a, **k):
        raise PluginError("plugin 'shaky' (entry point 'shaky:plugin') failed to import: ImportError: x")

    monkeypatch.setattr("pfslam.manager.load_plugins", broken)
    app = make_app()
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and __version__ in res.output and "shaky" not in res.output
    res = runner.invoke(app, ["plugins"])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert lines == ["error: plugin 'shaky' (entry point 'shaky:plugin') failed to import: ImportError: x"]
