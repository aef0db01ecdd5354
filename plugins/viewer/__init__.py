"""The viewer plugin: runs, texture passes and finished run directories shown in rerun.

``pfslam run --viewer`` / ``--save-rrd FILE`` (and the same options of ``pfslam texture``) hand a
:class:`~pfslam.plugins.viewer.recorder.Recorder` to the run as a lifecycle observer;
``pfslam view RUN`` (added here) replays a finished run directory.

rerun-sdk is the optional ``[viewer]`` extra. Without it this built-in is not part of the
installation: importing the package raises a ``ModuleNotFoundError`` that names the package
itself, which :func:`pfslam.manager.load_plugins` treats as a built-in the installation does not
ship (it skips it), while a missing dependency of any other plugin stays an error. Only the
presence of rerun is checked here (``find_spec``): importing it takes about a second, which every
``pfslam`` command would pay.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Annotated, Optional

if importlib.util.find_spec("rerun") is None:
    raise ModuleNotFoundError(f"{__name__} needs rerun-sdk: pip install 'pfslam[viewer]'",
                              name=__name__)

import typer  # noqa: E402

from pfslam.hookspecs import hookimpl  # noqa: E402


def cmd_view(
    run_dir: Annotated[Path, typer.Argument(help="A finished run directory.")],
    save_rrd: Annotated[Optional[Path], typer.Option(
        "--save-rrd", help="Write the recording to this .rrd file instead of spawning the viewer.")] = None,
    scans: Annotated[bool, typer.Option(
        "--scans/--no-scans", help="Reload the data set to show each scan's endpoints.")] = True,
) -> None:
    """Replay a finished run directory in rerun.

    The trajectory, reference, map and scans, and the texture, cloud and mesh when the directory
    holds them."""
    from pfslam.plugins.viewer.recorder import Recorder
    from pfslam.plugins.viewer.replay import replay

    rec = Recorder(spawn=save_rrd is None, rrd=save_rrd)
    for note in replay(rec, run_dir, scans=scans):
        typer.echo(note, err=True)
    rec.close()
    if save_rrd is not None:
        typer.echo(str(save_rrd))


@hookimpl
def pfslam_add_commands(app: typer.Typer) -> None:
    app.command("view", context_settings={"help_option_names": ["-h", "--help"]})(cmd_view)


def __getattr__(name: str):
    """``Recorder``, imported on first use (listing the CLI's commands stays cheap)."""
    if name == "Recorder":
        from pfslam.plugins.viewer.recorder import Recorder

        return Recorder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Recorder", "cmd_view", "pfslam_add_commands"]
