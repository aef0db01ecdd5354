"""The contract between pfslam and its plugins: every hook, in one file.

Hooks are called with keyword arguments only. An implementation may accept fewer arguments than
its specification, so a specification may gain arguments later but never lose one.

Hooks run a few times per run or once per scan/frame, never per particle or per beam: the
numerical work of a step is a direct call on the components that the config chose.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    import typer

    from pfslam.registry import Registry
    from pfslam.types import RunInfo, StepInfo

PROJECT = "pfslam"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


# --------------------------------------------------------------------------- registration


@hookspec
def pfslam_register_components(registry: "Registry") -> None:
    """Add this plugin's component classes to ``registry``.

    Call ``registry.add(role, cls)`` (roles: dataset, motion, observation, resampler, mapper,
    stereo, texture, loop_closure) for each class. A name already taken in its role raises an
    error naming both plugins.

    The return value is ignored.
    """


@hookspec
def pfslam_add_commands(app: "typer.Typer") -> None:
    """Add CLI commands to the ``pfslam`` typer application.

    Keep heavy imports inside the command functions so ``pfslam --help`` stays fast.

    The return value is ignored.
    """


# --------------------------------------------------------------------------- dataset discovery


@hookspec(firstresult=True)
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    """Recognize the data at ``path``.

    Return a dataset spec ``{"name": ..., "params": {...}}`` that loads ``path``, or ``None``
    when this plugin does not recognize it. The spec may add ``"config": NAME``, a shipped config
    (or a path) whose sensor settings suit the data: ``pfslam run --data PATH`` without a CONFIG
    starts from it instead of configs/default.yaml. Plugins are asked in registration order,
    newest first; the first non-``None`` answer wins.
    """


# --------------------------------------------------------------------------- run lifecycle


@hookspec
def pfslam_run_start(info: "RunInfo") -> None:
    """A run is about to process its first scan.

    ``info`` holds the resolved config, the run directory, the loaded sequence and the number of
    scans. Use it to open progress bars, writers or viewers.

    The return value is ignored.
    """


@hookspec
def pfslam_step_end(step: "StepInfo") -> None:
    """One scan was processed (predict, optional weight update and resample, map update).

    ``step`` holds the scan index, its time stamp, the best pose, N_eff and whether the filter
    resampled. Called once per scan: keep it cheap (microseconds); throttle expensive work.

    The return value is ignored.
    """


@hookspec
def pfslam_stage_progress(info: "RunInfo", stage: str, done: int, total: int) -> None:
    """Work outside the scan loop advanced: ``done`` of ``total`` items of ``stage`` (after the
    last scan, the loop closure's candidate matches; before ``pfslam_run_start``, the metres of
    the lidar yaw warm-up, ``scan.mount_yaw_warmup``, when ``info.filter`` is still ``None``).
    Called at most once per item.

    The return value is ignored.
    """


@hookspec
def pfslam_run_end(info: "RunInfo", metrics: dict[str, Any], error: BaseException | None) -> None:
    """A run finished (``error is None``) or stopped on ``error`` (including KeyboardInterrupt).

    ``metrics`` is what the run wrote to ``metrics.json``. Close what ``pfslam_run_start`` opened.

    The return value is ignored.
    """
