"""A long run must survive a hard kill: checkpoint, SIGKILL, resume, identical results."""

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
from pfslam.manager import load_plugins
from pfslam.runner import run

from .helpers import BOX_CONFIG, box_plugin

REPO = Path(__file__).resolve().parents[2]

SCRIPT = """
import sys
from pfslam import config as cfgmod
from pfslam.manager import load_plugins
from pfslam.runner import run
from tests.framework.helpers import box_plugin
cfg, src = cfgmod.load_config(sys.argv[1], sys.argv[3:])
run(cfg, source=src, plugins=load_plugins(autoload=False, extra=[box_plugin()]), out_dir=sys.argv[2])
"""


@pytest.mark.slow
def test_sigkill_then_resume_is_identical(tmp_path):
    cfgf = tmp_path / "box.yaml"
    cfgf.write_text(BOX_CONFIG)
    overrides = ["dataset.params.scans=2500", "checkpoint.every=100", "particles=50"]
    cfg, src = cfgmod.load_config(cfgf, overrides)
    plugins = load_plugins(autoload=False, extra=[box_plugin()])
    full = run(cfg, source=src, plugins=plugins, write=False)

    d = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(cfgf), str(d), *overrides], env=env,
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ck = d / "checkpoint.pkl"
    deadline = time.time() + 120
    seen_k = None
    while time.time() < deadline and proc.poll() is None:
        if ck.exists():
            # wait for the second checkpoint, so the kill lands mid-run, after a checkpoint
            import pickle

            try:
                seen_k = pickle.loads(ck.read_bytes())["k"]
            except Exception:
                seen_k = None
            if seen_k is not None and seen_k >= 200:
                break
        time.sleep(0.01)
    assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()}"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    status = json.loads((d / "status.json").read_text())
    assert status["state"] == "running"  # a killed run never looks complete
    assert not (d / "metrics.json").exists()

    res = run(cfg, source=src, plugins=plugins, resume=d)
    assert np.array_equal(res.trajectory.poses, full.trajectory.poses)
    assert np.array_equal(res.grid.log_odds, full.grid.log_odds)
    assert json.loads((d / "status.json").read_text())["state"] == "complete"


def test_resume_without_checkpoint_is_a_clear_error(tmp_path):
    from pfslam.errors import PfslamError

    d = tmp_path / "r"
    d.mkdir()
    (d / "config.yaml").write_text(BOX_CONFIG)
    with pytest.raises(PfslamError, match=r"checkpoint.pkl: no checkpoint to resume from"):
        run(cfgmod.load_config(d / "config.yaml")[0], plugins=load_plugins(autoload=False, extra=[box_plugin()]),
            resume=d)
    with pytest.raises(PfslamError, match="not a run directory"):
        run(cfgmod.load_config(d / "config.yaml")[0], resume=tmp_path / "nothing")
