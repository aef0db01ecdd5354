"""Soak: one run through the CLI interrupted 30 times at random (SIGKILL, SIGINT or SIGTERM), each
time resumed with ``--resume``, ends byte-identical (trajectory.tum, map.npy) to the run that was
never interrupted."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pfslam.checkpoint import load_checkpoint
from pfslam.errors import PfslamError
from pfslam.plugins.datasets.kaist.layout import write_layout
from pfslam.results import CHECKPOINT
from pfslam.testing import box_sequence

REPO = Path(__file__).resolve().parents[2]
CONFIG = """extends: default
seed: 7
particles: 8
motion: {name: diffdrive-fog, params: {sigma_v: 0.05, sigma_w: 0.002}}
observation: {name: correlation, params: {refine_min_gain: 20}}
mapper: {name: logodds, params: {resolution: 0.1}}
scan: {min_range: 0.2, z_min: null, z_max: null}
checkpoint: {every: 3}
"""
INTERRUPTIONS = 30


def _cli(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "pfslam.cli", *args], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _scan(d: Path) -> int:
    try:
        return int(load_checkpoint(d)["state"]["k"]) if (d / CHECKPOINT).exists() else -1
    except PfslamError:
        return -1  # caught mid-rename


@pytest.mark.slow
def test_thirty_random_interruptions_resume_to_the_same_bytes(tmp_path):
    data = tmp_path / "box"
    # long enough that the run outlasts 30 interruptions on a fast machine too: each one lets the
    # run go on for a few scans after the checkpoint it waits for (the sleep, the signal's way in)
    write_layout(data, box_sequence(2700))
    cfg = tmp_path / "soak.yaml"
    cfg.write_text(CONFIG)
    full = tmp_path / "full"
    proc = _cli("run", str(cfg), "--data", str(data), "--out", str(full), "-q")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()

    rng = random.Random(26)
    d = tmp_path / "soak"
    proc = _cli("run", str(cfg), "--data", str(data), "--out", str(d), "-q")
    done = interrupted = 0
    last = -1
    while interrupted < INTERRUPTIONS:
        target = last + rng.randint(1, 4) * 3  # a few checkpoints further on
        deadline = time.time() + 120
        while proc.poll() is None and _scan(d) < target and time.time() < deadline:
            time.sleep(0.005)
        if proc.poll() is not None:  # it finished before this interruption
            done = 1
            break
        time.sleep(rng.uniform(0.0, 0.05))  # land anywhere within a step, not just after a save
        sig = rng.choice([signal.SIGKILL, signal.SIGINT, signal.SIGTERM])
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        expected = -signal.SIGKILL if sig == signal.SIGKILL else 130
        assert proc.returncode in (expected, 0), (sig, proc.returncode, err.decode())
        if proc.returncode == 0:
            done = 1
            break
        interrupted += 1
        last = _scan(d)
        assert last >= 0
        proc = _cli("run", "--resume", str(d), "-q")
    if not done:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err.decode()
    assert interrupted == INTERRUPTIONS, f"the run finished after {interrupted} interruptions"
    for name in ("trajectory.tum", "map.npy"):
        assert (d / name).read_bytes() == (full / name).read_bytes(), name
