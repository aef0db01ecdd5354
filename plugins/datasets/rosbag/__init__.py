"""The ``rosbag`` dataset plugin: ROS 1 ``.bag`` files and ROS 2 bag directories (sqlite3, mcap)
read with the pure-Python ``rosbags`` library, and the ``pfslam convert`` command that writes any
data set pfslam reads as a bag.

``pfslam run --data PATH`` recognizes a bag (a ``.bag`` file starting with ``#ROSBAG V2.0``, or a
directory whose ``metadata.yaml`` is a rosbag2 one) and starts from ``configs/rosbag.yaml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pfslam import hookimpl


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("dataset", "pfslam.plugins.datasets.rosbag.dataset:RosbagDataset", name="rosbag")


@hookimpl
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    from pfslam.plugins.datasets.rosbag.bag import bag_root

    root = bag_root(Path(path))
    if root is None:
        return None
    return {"name": "rosbag", "params": {"path": str(root)}, "config": "rosbag"}


@hookimpl
def pfslam_add_commands(app) -> None:
    from pfslam.plugins.datasets.rosbag.convert import add_convert

    add_convert(app)
