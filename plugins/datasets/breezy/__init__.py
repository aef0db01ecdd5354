"""Dataset ``breezy``: BreezySLAM / CoreSLAM ``.dat`` logs (wheel encoders + Hokuyo URG-04LX).

The format, the geometry and how it was checked are described in ``dataset`` (the reader and the
``breezy`` component); this module registers the component and recognizes ``.dat`` logs, and
imports the reader only when it is needed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pfslam import hookimpl


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("dataset", "pfslam.plugins.datasets.breezy.dataset:BreezyDataset", name="breezy")


@hookimpl
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    path = Path(path)
    if not path.is_file() or not path.name.lower().endswith(".dat"):
        return None
    from pfslam.plugins.datasets.breezy.dataset import sniff_breezy

    if not sniff_breezy(path):
        return None
    # the shipped config's sensor settings (2D lidar: no height band; indoor cells)
    return {"name": "breezy", "params": {"path": str(path)}, "config": "breezy-mines"}


def __getattr__(name: str):
    """The reader's names (``BreezyDataset``, ``sniff_breezy``, ...), imported on first use."""
    import importlib

    dataset = importlib.import_module("pfslam.plugins.datasets.breezy.dataset")
    try:
        return getattr(dataset, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
