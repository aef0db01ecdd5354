"""The filter's state in a run directory, so that an interrupted run can be resumed.

A checkpoint is one ``.npz`` file read with ``allow_pickle=False``: every array of the state is an
entry named by its key path (``components/mapper/tiles``), and everything else (numbers, strings,
the random generators' states) is JSON in the entry ``meta.json``. Loading one can therefore not
execute code, whoever wrote the run directory. It records the hash of the run's resolved config
and a fingerprint of its data, and ``--resume`` refuses a checkpoint whose run they do not match.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from pfslam import results
from pfslam.errors import PfslamError
from pfslam.filter import Filter
from pfslam.results import CHECKPOINT
from pfslam.types import Sequence

FORMAT = 2
_META = "meta.json"


def config_hash(config_text: str) -> str:
    """The hash that identifies a resolved config (its YAML dump)."""
    return hashlib.sha256(config_text.encode()).hexdigest()[:16]


def data_fingerprint(seq: Sequence) -> str:
    """A hash of what the filter reads of a data set: its lidar times and ranges and the times of
    its motion streams (hashing ~1 GB/s: 0.1 s for a KAIST-length drive)."""
    h = hashlib.sha256()
    streams = [("lidar.t", seq.lidar.t), ("lidar.ranges", seq.lidar.ranges)]
    for name in ("encoder", "fog", "odometry"):
        stream = getattr(seq, name)
        if stream is not None:
            streams.append((f"{name}.t", stream.t))
    for name, arr in streams:
        a = np.ascontiguousarray(arr)
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- (de)serialization


def _split(node: Any, path: str, arrays: dict[str, np.ndarray]) -> Any:
    """``node`` with its arrays moved into ``arrays`` (replaced by ``{"__array__": key}``)."""
    if isinstance(node, np.ndarray) or isinstance(node, np.generic):
        arrays[path] = np.asarray(node)
        return {"__array__": path}
    if isinstance(node, dict):
        return {"__dict__": {str(k): _split(v, f"{path}/{k}", arrays) for k, v in node.items()}}
    if isinstance(node, (list, tuple)):
        return [_split(v, f"{path}/{i}", arrays) for i, v in enumerate(node)]
    if node is None or isinstance(node, (bool, int, float, str)):
        return node
    raise TypeError(f"{path}: a checkpoint holds arrays, numbers, strings, lists and mappings, "
                    f"not {type(node).__name__}")


def _join(node: Any, arrays: Any) -> Any:
    if isinstance(node, dict):
        if "__array__" in node:
            return arrays[node["__array__"]]
        return {k: _join(v, arrays) for k, v in node["__dict__"].items()}
    if isinstance(node, list):
        return [_join(v, arrays) for v in node]
    return node


def save_checkpoint(run_dir: Path, filt: Filter, *, config: str, data: str) -> None:
    """Write ``filt``'s state, tagged with the run's config hash and data fingerprint."""
    arrays: dict[str, np.ndarray] = {}
    tree = _split(filt.state(), "state", arrays)
    meta = {"format": FORMAT, "config_hash": config, "data_fingerprint": data, "state": tree}
    blob = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with results.atomic_open(run_dir / CHECKPOINT, "wb") as f:
        np.savez(f, **{_META: blob}, **arrays)


def load_checkpoint(run_dir: Path) -> dict[str, Any]:
    """The checkpoint's contents: ``{"config_hash", "data_fingerprint", "state"}``."""
    path = run_dir / CHECKPOINT
    if not path.exists():
        raise PfslamError(f"{path}: no checkpoint to resume from (the run was started without "
                          "--checkpoint-every N, or it finished)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z[_META]).decode())
            if meta.get("format") != FORMAT:
                raise ValueError(f"format {meta.get('format')!r}, this pfslam reads {FORMAT}")
            arrays = {name: z[name] for name in z.files if name != _META}
        state = _join(meta["state"], arrays)
        return {"config_hash": meta["config_hash"], "data_fingerprint": meta["data_fingerprint"],
                "state": state}
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, UnicodeDecodeError) as e:
        raise PfslamError(f"{path}: unreadable checkpoint: {type(e).__name__}: {e}") from None


def check_matches(path: Path, ckpt: dict[str, Any], *, config: str, data: str | None = None) -> None:
    """Refuse a checkpoint written by another config (or on other data)."""
    if ckpt["config_hash"] != config:
        raise PfslamError(f"{path / CHECKPOINT}: the checkpoint was written under another config "
                          f"(hash {ckpt['config_hash']}, {path / 'config.yaml'} has {config}); "
                          "it cannot be resumed with this one")
    if data is not None and ckpt["data_fingerprint"] != data:
        raise PfslamError(f"{path / CHECKPOINT}: the checkpoint was written on other data "
                          f"(fingerprint {ckpt['data_fingerprint']}, the data set now has {data})")
