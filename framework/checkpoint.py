"""The filter's state in a run directory, so that an interrupted run can be resumed."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from pfslam import results
from pfslam.errors import PfslamError
from pfslam.filter import Filter
from pfslam.results import CHECKPOINT


def save_checkpoint(run_dir: Path, filt: Filter) -> None:
    with results.atomic_open(run_dir / CHECKPOINT, "wb") as f:
        pickle.dump(filt.state(), f, protocol=pickle.HIGHEST_PROTOCOL)


def load_checkpoint(run_dir: Path) -> dict[str, Any]:
    path = run_dir / CHECKPOINT
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except FileNotFoundError:
        raise PfslamError(f"{path}: no checkpoint to resume from (run with --checkpoint-every N)") from None
    except Exception as e:
        raise PfslamError(f"{path}: unreadable checkpoint: {type(e).__name__}: {e}") from None
