"""The path a user takes with a third-party plugin: real entry-point metadata on sys.path."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pfslam.manager import load_plugins

EXAMPLE = Path(__file__).resolve().parents[1] / "example_plugin"


def install_example(target: Path) -> Path:
    """Lay the example plugin out as an installed distribution (package + .dist-info with entry points)."""
    shutil.copytree(EXAMPLE / "pfslam_topk", target / "pfslam_topk")
    info = target / "pfslam_topk-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: pfslam-topk\nVersion: 0.1.0\n")
    # the same entry point as tests/example_plugin/pyproject.toml declares
    import tomllib

    eps = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]["entry-points"]["pfslam"]
    (info / "entry_points.txt").write_text("[pfslam]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    return target


@pytest.fixture
def installed(tmp_path, monkeypatch):
    site = install_example(tmp_path / "site")
    monkeypatch.syspath_prepend(str(site))
    return site


def test_entry_point_plugin_is_loaded(installed, monkeypatch):
    monkeypatch.delenv("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    p = load_plugins()
    e = p.registry.get("resampler", "top-k")
    assert e.plugin == "topk" and e.version == "pfslam-topk 0.1.0"
    from pfslam.testing import check_resampler

    check_resampler(e.cls)


def test_autoload_can_be_disabled(installed, monkeypatch):
    monkeypatch.setenv("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert "top-k" not in load_plugins().registry.names("resampler")
    monkeypatch.delenv("PFSLAM_DISABLE_PLUGIN_AUTOLOAD")
    assert "top-k" not in load_plugins(block=["topk"]).registry.names("resampler")


def _cli(site: Path, *args: str) -> subprocess.CompletedProcess:
    import os

    env = {k: v for k, v in os.environ.items() if k != "PFSLAM_DISABLE_PLUGIN_AUTOLOAD"}
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    env["COLUMNS"] = "200"
    return subprocess.run([sys.executable, "-m", "pfslam.cli", *args], env=env, capture_output=True,
                          text=True, timeout=120)


def test_cli_lists_plugin_and_its_command(installed):
    res = _cli(installed, "plugins", "--role", "resampler")
    assert res.returncode == 0, res.stderr
    assert "top-k" in res.stdout and "pfslam-topk 0.1.0" in res.stdout
    res = _cli(installed, "topk-info")
    assert res.returncode == 0 and "resampler 'top-k'" in res.stdout


def test_config_selecting_plugin_validates(installed, tmp_path):
    cfg = tmp_path / "topk.yaml"
    cfg.write_text("resampler: {name: top-k, params: {keep: 0.3}}\n")
    res = _cli(installed, "validate", str(cfg))
    assert res.returncode == 0, res.stderr + res.stdout
    cfg.write_text("resampler: {name: top-k, params: {keep: 3}}\n")
    res = _cli(installed, "validate", str(cfg))
    assert res.returncode == 2 and "resampler.params.keep: Input should be less than or equal to 1" in res.stderr


def test_config_selecting_plugin_runs(installed, monkeypatch, tmp_path):
    """A config that selects the third-party resampler runs through the filter loop."""
    monkeypatch.delenv("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    from pfslam import config as cfgmod
    from pfslam.runner import run

    from .helpers import BOX_CONFIG, box_plugin

    p = load_plugins(extra=[box_plugin()])
    f = tmp_path / "c.yaml"
    f.write_text(BOX_CONFIG)
    cfg, src = cfgmod.load_config(f, ["resampler.name=top-k", "resampler.params.neff_threshold=1.0"])
    res = run(cfg, source=src, plugins=p, write=False)
    assert res.metrics["resamples"] > 0 and res.metrics["accuracy"]["ate"]["rmse"] < 0.5
