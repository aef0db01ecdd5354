"""A run survives interruption: SIGKILL, SIGINT and SIGTERM, then --resume, give the uninterrupted
run's result; a run directory is a unit (locked, never silently reused); checkpoints cannot
execute code and belong to their run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pfslam import config as cfgmod
from pfslam.checkpoint import load_checkpoint
from pfslam.errors import ConfigError, PfslamError, PluginError
from pfslam.hookspecs import hookimpl
from pfslam.manager import load_plugins
from pfslam.results import CHECKPOINT
from pfslam.runner import run

from .helpers import BOX_CONFIG, box_plugin

REPO = Path(__file__).resolve().parents[2]

SCRIPT = """
import sys
from pfslam import config as cfgmod
from pfslam.errors import RunInterrupted
from pfslam.manager import load_plugins
from pfslam.runner import run
from tests.framework.helpers import box_plugin
cfg, src = cfgmod.load_config(sys.argv[1], sys.argv[3:])
try:
    run(cfg, source=src, plugins=load_plugins(autoload=False, extra=[box_plugin()]), out_dir=sys.argv[2])
except RunInterrupted as e:
    print(e, file=sys.stderr)
    sys.exit(130)
"""
OVERRIDES = ["dataset.params.scans=2500", "checkpoint.every=100", "particles=50"]


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """The box config, its plugins and the uninterrupted run's result."""
    cfgf = tmp_path_factory.mktemp("box") / "box.yaml"
    cfgf.write_text(BOX_CONFIG)
    cfg, src = cfgmod.load_config(cfgf, OVERRIDES)
    plugins = load_plugins(autoload=False, extra=[box_plugin()])
    full = run(cfg, source=src, plugins=plugins, write=False)
    return cfgf, cfg, src, plugins, full


def _start(cfgf: Path, d: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(cfgf), str(d), *OVERRIDES], env=env,
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_checkpoint(proc: subprocess.Popen, d: Path, k: int = 200) -> None:
    """Until the run has checkpointed scan ``k`` (so a signal lands mid-run)."""
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if (d / CHECKPOINT).exists():
            try:
                if load_checkpoint(d)["state"]["k"] >= k:
                    return
            except PfslamError:
                pass  # caught mid-rename
        time.sleep(0.01)
    assert proc.poll() is None, f"the run ended before it could be stopped: {proc.stderr.read().decode()}"


def _same(res, full) -> None:
    assert np.array_equal(res.trajectory.poses, full.trajectory.poses)
    assert np.array_equal(res.grid.log_odds, full.grid.log_odds)


@pytest.mark.slow
def test_sigkill_then_resume_is_identical(tmp_path, box):
    cfgf, cfg, src, plugins, full = box
    d = tmp_path / "run"
    proc = _start(cfgf, d)
    _wait_for_checkpoint(proc, d)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    status = json.loads((d / "status.json").read_text())
    assert status["state"] == "running"  # a killed run never looks complete
    assert not (d / "metrics.json").exists()

    res = run(cfg, source=src, plugins=plugins, resume=d)
    _same(res, full)
    assert json.loads((d / "status.json").read_text())["state"] == "complete"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_stops_between_steps_and_resumes_identically(tmp_path, box, sig):
    cfgf, cfg, src, plugins, full = box
    d = tmp_path / "run"
    proc = _start(cfgf, d)
    _wait_for_checkpoint(proc, d)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    status = json.loads((d / "status.json").read_text())
    assert status["state"] == "interrupted" and "resume with: pfslam run --resume" in status["reason"]
    k = load_checkpoint(d)["state"]["k"]
    assert status["scan"] == k >= 200  # the checkpoint holds the scan it stopped at
    res = run(cfg, source=src, plugins=plugins, resume=d)
    _same(res, full)


def test_interrupt_before_the_loop_leaves_status_interrupted(tmp_path, box, monkeypatch):
    _, cfg, src, plugins, _ = box

    def interrupted_load(self):
        raise KeyboardInterrupt

    monkeypatch.setattr("pfslam.runner.Run.load", interrupted_load)
    with pytest.raises(PfslamError, match="interrupted before the first scan"):
        run(cfg, source=src, plugins=plugins, out_dir=tmp_path / "r")
    assert json.loads((tmp_path / "r" / "status.json").read_text())["state"] == "interrupted"


def test_resume_errors_say_what_is_wrong(tmp_path, box):
    _, cfg, src, plugins, _ = box
    d = tmp_path / "r"
    d.mkdir()
    (d / "config.yaml").write_text(BOX_CONFIG)
    with pytest.raises(PfslamError, match=r"checkpoint.npz: no checkpoint to resume from"):
        run(cfg, plugins=plugins, resume=d)
    with pytest.raises(PfslamError, match=r"--resume .*nothing: no such run directory"):
        run(cfg, plugins=plugins, resume=tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PfslamError, match="not a run directory"):
        run(cfg, plugins=plugins, resume=tmp_path / "empty")
    done = tmp_path / "done"
    run(cfgmod.override(cfg, ["dataset.params.scans=30"], src), source=src, plugins=plugins, out_dir=done)
    with pytest.raises(PfslamError, match=r"the run is complete; nothing to resume"):
        run(cfg, plugins=plugins, resume=done)


def _interrupted_run(tmp_path, cfg, src, plugins, at: int = 40) -> Path:
    """A run directory interrupted (with a checkpoint) at scan ``at``."""
    d = tmp_path / "int"
    seen = {"n": 0}

    class Stopper:
        @hookimpl
        def pfslam_step_end(self, step):
            seen["n"] += 1
            if seen["n"] == at:
                raise KeyboardInterrupt

    with pytest.raises(PfslamError, match="interrupted at scan"):
        run(cfgmod.override(cfg, ["dataset.params.scans=80"], src), source=src, plugins=plugins,
            out_dir=d, observers=(Stopper(),))
    return d


def test_checkpoint_of_another_config_is_refused(tmp_path, box):
    _, cfg, src, plugins, _ = box
    d = _interrupted_run(tmp_path, cfg, src, plugins)
    text = (d / "config.yaml").read_text()
    (d / "config.yaml").write_text(text.replace("seed: 3", "seed: 5"))
    with pytest.raises(PfslamError, match=r"written under another config"):
        run(cfg, plugins=plugins, resume=d)


def test_checkpoint_cannot_execute_code(tmp_path, box):
    import pickle

    _, cfg, src, plugins, _ = box
    d = _interrupted_run(tmp_path, cfg, src, plugins)

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    (d / CHECKPOINT).write_bytes(pickle.dumps(Evil()))
    with pytest.raises(PfslamError, match=r"checkpoint.npz: unreadable checkpoint"):
        run(cfg, plugins=plugins, resume=d)
    assert not (tmp_path / "pwned").exists()
    # an npz with a pickled object array is refused as well
    np.savez(d / CHECKPOINT, **{"meta.json": np.array([Evil()], dtype=object)})
    with pytest.raises(PfslamError, match=r"unreadable checkpoint"):
        run(cfg, plugins=plugins, resume=d)
    assert not (tmp_path / "pwned").exists()


def test_finished_run_directory_is_not_reused_without_force(tmp_path, box):
    _, cfg, src, plugins, _ = box
    small = cfgmod.override(cfg, ["dataset.params.scans=30"], src)
    d = tmp_path / "r"
    first = run(small, source=src, plugins=plugins, out_dir=d)
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    with pytest.raises(ConfigError, match=r"--out .*r: holds a run \(status: complete\); give another "
                                          r"--out, or --force to replace it"):
        run(small, source=src, plugins=plugins, out_dir=d)
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before
    # --force: a failing new run leaves the old one whole
    broken = cfgmod.override(small, ["dataset.params.scans=30", "motion.params.sigma_v=-1"], src)
    with pytest.raises(ConfigError):
        run(broken, source=src, plugins=plugins, out_dir=d, force=True)
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before
    other = cfgmod.override(small, ["seed=9"], src)
    res = run(other, source=src, plugins=plugins, out_dir=d, force=True)
    assert res.run_dir == d and "seed: 9" in (d / "config.yaml").read_text()
    assert not np.array_equal(res.trajectory.poses, first.trajectory.poses)
    assert [p.name for p in tmp_path.iterdir()] == ["r"]  # no partial sibling left behind


def test_a_second_run_into_a_locked_directory_is_refused(tmp_path, box):
    from pfslam.rundir import RunDirectory

    _, cfg, src, plugins, _ = box
    holder = RunDirectory.open(tmp_path / "r", parent=tmp_path, name=None)
    try:
        with pytest.raises(PfslamError, match="another pfslam run is writing to this directory"):
            run(cfg, source=src, plugins=plugins, out_dir=tmp_path / "r")
    finally:
        holder.close()


def test_out_that_is_a_file_is_one_line(tmp_path, box):
    _, cfg, src, plugins, _ = box
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(ConfigError, match=r"--out .*f: exists and is not a directory"):
        run(cfg, source=src, plugins=plugins, out_dir=f)


class _Faulty:
    def __init__(self, where: str):
        self.where = where

    @hookimpl
    def pfslam_run_start(self, info):
        if self.where == "start":
            raise ValueError("no display")

    @hookimpl
    def pfslam_run_end(self, info, metrics, error):
        self.calls = getattr(self, "calls", 0) + 1
        if self.where == "end":
            raise ValueError("cannot close the viewer")


def test_a_faulty_observer_is_named_and_cannot_fail_a_finished_run(tmp_path, box):
    _, cfg, src, plugins, _ = box
    small = cfgmod.override(cfg, ["dataset.params.scans=30"], src)
    obs = _Faulty("start")
    with pytest.raises(PluginError, match=r"plugin '.*' failed in hook pfslam_run_start: ValueError: no display"):
        run(small, source=src, plugins=plugins, out_dir=tmp_path / "a", observers=(obs,))
    obs = _Faulty("end")
    with pytest.raises(PluginError, match=r"failed in hook pfslam_run_end: ValueError: cannot close the "
                                          r"viewer \(the run is complete; its outputs are in"):
        run(small, source=src, plugins=plugins, out_dir=tmp_path / "b", observers=(obs,))
    assert obs.calls == 1
    assert json.loads((tmp_path / "b" / "status.json").read_text())["state"] == "complete"
    assert (tmp_path / "b" / "metrics.json").exists()
