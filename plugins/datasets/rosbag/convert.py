"""The ``pfslam convert`` command (typer; no ``from __future__ import annotations`` here, so typer
can read the ``Annotated`` parameters).

The source is recognized exactly as ``pfslam run --data SRC`` recognizes it (the CLI's own
loader: the dataset plugins' ``pfslam_detect_dataset``), built from the registry and loaded, so
every data set pfslam reads can be converted.
"""

import time
from pathlib import Path
from typing import Annotated, Optional

import typer


def add_convert(app: typer.Typer) -> None:
    @app.command("convert", context_settings={"help_option_names": ["-h", "--help"]})
    def convert(
        src: Annotated[Path, typer.Argument(help="Any data set pfslam reads (a simulator output, a "
                                            "KAIST layout, a CARMEN log, a rover log, a bag).")],
        dst: Annotated[Path, typer.Argument(help="DST.bag: a ROS 1 bag; any other path: a ROS 2 "
                                            "bag directory.")],
        storage: Annotated[str, typer.Option("--storage", help="ROS 2 storage: sqlite3 or mcap.")]
        = "sqlite3",
        set_: Annotated[Optional[list[str]], typer.Option(
            "--set", "-s", help="Override a key of the source's config, e.g. "
            "dataset.params.odometry=logged (repeatable).")] = None,
        max_scans: Annotated[Optional[int], typer.Option(
            "--max-scans", min=1, help="Write only the first N scans (and the other streams up to "
            "the last of them).")] = None,
        no_images: Annotated[bool, typer.Option("--no-images", help="Leave the stereo images out.")]
        = False,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the bag's path.")] = False,
    ) -> None:
        """Write a data set as a ROS 1 (.bag) or ROS 2 (directory) bag: LaserScan, Odometry, Imu,
        TF, reference poses and stereo images."""
        from pfslam.config import load_config_for
        from pfslam.config import resolve
        from pfslam.errors import ConfigError
        from pfslam.manager import load_plugins
        from pfslam.plugins.datasets.rosbag.writer import bag_kind, write_bag

        if storage not in ("sqlite3", "mcap"):
            raise ConfigError(f"--storage {storage!r}: expected sqlite3 or mcap")
        bag_kind(dst, storage)
        plugins = load_plugins()
        cfg, source = load_config_for(None, list(set_ or []), src, plugins)
        cfg = resolve(cfg, plugins.registry, source)
        dataset = plugins.registry.build("dataset", cfg.dataset, key="dataset.params", source=source)
        t0 = time.perf_counter()
        seq = dataset.load()
        counts = write_bag(seq, dst, storage=storage, registry=plugins.registry,
                           max_scans=max_scans, images=not no_images)
        if quiet:
            typer.echo(str(dst))
            return
        kind = "ROS 1" if dst.suffix == ".bag" else f"ROS 2 ({storage})"
        what = ", ".join(f"{k} {v}" for k, v in counts.items())
        typer.echo(f"wrote {dst} ({kind}) from {cfg.dataset.name} {src} in "
                   f"{time.perf_counter() - t0:.1f} s: {what}")
