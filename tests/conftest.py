"""Shared fixtures: the real data in ../shared/data (skipped when absent), isolated plugin managers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path | None:
    env = os.environ.get("PFSLAM_SHARED_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data")
    for c in candidates:
        if c.is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared real-data directory, or skip: set PFSLAM_SHARED_DATA or put shared/data beside the repo."""
    d = shared_data_dir()
    if d is None:
        pytest.skip("real data not found: set PFSLAM_SHARED_DATA or place shared/data beside the checkout")
    return d


@pytest.fixture(autouse=True)
def _no_autoload(monkeypatch):
    """Tests build their own plugin managers: no third-party entry points unless a test asks."""
    monkeypatch.setenv("PFSLAM_DISABLE_PLUGIN_AUTOLOAD", "1")


@pytest.fixture
def plugins():
    from pfslam.manager import load_plugins

    return load_plugins(autoload=False)
