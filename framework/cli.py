"""The ``pfslam`` command line (typer). One error boundary: known errors are one line + exit 2,
anything else a traceback + exit 1. Heavy imports live inside the commands."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from pfslam.boundary import Boundary as _Boundary
from pfslam.errors import ConfigError, PfslamError
from pfslam.hookspecs import hookimpl
from pfslam.lazycommands import PluginCommands


CONTEXT = {"help_option_names": ["-h", "--help"]}

SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", "-s", help="Override a config key: KEY.PATH=VALUE (repeatable).",
                 rich_help_panel="Config"),
]
ConfigArg = Annotated[
    Optional[str],
    typer.Argument(help="Config file or shipped config name (default: configs/default.yaml)."),
]
DataOpt = Annotated[
    Optional[Path],
    typer.Option("--data", "-d", help="Run on this data: the dataset plugin that recognizes it is used.",
                 rich_help_panel="Config"),
]
OutOpt = Annotated[
    Optional[Path], typer.Option("--out", "-o", help="Run directory (default: a new one under runs/).")
]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or summary table.")]
MaxMemOpt = Annotated[Optional[str], typer.Option(
    "--max-memory", help="Refuse a grid or table larger than this (8GiB, 512MB, 50%); default "
    "$PFSLAM_MAX_MEMORY or 75% of RAM.", show_default=False)]
ViewerOpt = Annotated[bool, typer.Option("--viewer", help="Show it live in rerun.", rich_help_panel="Viewer")]
RrdOpt = Annotated[Optional[Path], typer.Option("--save-rrd", help="Write a rerun recording.", rich_help_panel="Viewer")]


def _recorder(plugins, viewer: bool, rrd: Path | None, texturing: bool = False):
    """The viewer plugin's observer for --viewer / --save-rrd (none without either)."""
    mod = plugins.pm.get_plugin("pfslam.plugins.viewer") if viewer or rrd else None
    if (viewer or rrd) and mod is None:
        raise ConfigError("--viewer / --save-rrd need rerun-sdk: pip install 'pfslam[viewer]'")
    return mod and mod.Recorder(spawn=viewer, rrd=rrd, texturing=texturing)


def _version(value: bool) -> None:
    if value:
        from pfslam import __version__
        typer.echo(f"pfslam {__version__}")
        raise typer.Exit()


def make_app(plugins=None) -> typer.Typer:
    """The typer app with the built-in commands and every plugin's ``pfslam_add_commands`` (asked
    for them when first needed: see ``PluginCommands``; ``plugins``: the loaded plugins to ask)."""
    app = typer.Typer(
        name="pfslam",
        cls=type("PfslamGroup", (PluginCommands, _Boundary), {"_pfslam_plugins": plugins}),
        context_settings=CONTEXT,
        rich_markup_mode="rich",
        no_args_is_help=True,
        help="Particle-filter SLAM for ground vehicles: trajectories, occupancy maps, texture maps.",
        pretty_exceptions_enable=False,
        add_completion=False,
    )

    @app.callback()
    def _main(
        version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                              help="Print the version and exit.")] = False,
    ) -> None:
        """Particle-filter SLAM for ground vehicles."""

    app.command("run", context_settings=CONTEXT)(cmd_run)
    app.command("texture", context_settings=CONTEXT)(cmd_texture)
    app.command("eval", context_settings=CONTEXT)(cmd_eval)
    app.command("export", context_settings=CONTEXT)(cmd_export)
    app.command("plugins", context_settings=CONTEXT)(cmd_plugins)
    app.command("validate", context_settings=CONTEXT)(cmd_validate)
    app.command("sweep", context_settings=CONTEXT)(cmd_sweep)
    cfg_app = typer.Typer(help="Inspect configs and component parameters.", context_settings=CONTEXT,
                          cls=_Boundary, no_args_is_help=True)
    cfg_app.command("defaults", context_settings=CONTEXT)(cmd_config_defaults)
    cfg_app.command("show", context_settings=CONTEXT)(cmd_config_show)
    app.add_typer(cfg_app, name="config")

    return app


# --------------------------------------------------------------------------- helpers


def plural(n: int, word: str) -> str:
    """``1 particle``, ``2 particles``."""
    return f"{n:,} {word}" + ("" if n == 1 else "s")


def progress_columns(width: int | None = None) -> list:
    """The progress bar's columns for a terminal ``width`` columns wide (default: the console's):
    the bar takes what the text leaves, and narrow terminals drop the rate, then the times."""
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    width = Console().width if width is None else width
    cols = [TextColumn("[bold]{task.description}"), BarColumn(bar_width=None), MofNCompleteColumn()]
    if width >= 100:
        cols.append(TextColumn("{task.fields[rate]:>16}"))
    if width >= 70:
        cols += [TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    return cols


class ProgressBar:
    """A lifecycle observer: a rich progress bar with scans/s and ETA."""

    def __init__(self) -> None:
        self.progress = None
        self.task = None
        self._last = 0.0
        self._done = 0
        self._stage: str | None = None  # the post-loop stage shown in its own row
        self._stage_task = None

    def _start(self) -> None:
        from rich.progress import Progress
        if self.progress is None:
            self.progress = Progress(*progress_columns(), transient=False, expand=True)
            self.progress.start()

    @hookimpl
    def pfslam_run_start(self, info) -> None:
        self._start()  # or already started by a stage before the run (the lidar yaw warm-up)
        self.task = self.progress.add_task(f"SLAM {info.sequence.name}", total=info.n_scans,
                                           completed=info.start_scan, rate="- scans/s")
        self._t0 = time.perf_counter()
        self._start = info.start_scan
        self._done = info.start_scan

    @hookimpl
    def pfslam_step_end(self, step) -> None:
        self._done = step.k + 1
        now = time.perf_counter()
        if now - self._last > 0.2 or self._done == step.n_scans:
            self._last = now
            rate = (self._done - self._start) / max(now - self._t0, 1e-9)
            self.progress.update(self.task, completed=self._done, rate=f"{rate:,.0f} scans/s")

    @hookimpl
    def pfslam_stage_progress(self, info, stage, done, total) -> None:
        self._start()
        if self._stage != stage:
            self._stage = stage
            self._stage_task = self.progress.add_task(stage, total=total, rate="")
        now = time.perf_counter()
        if now - self._last > 0.2 or done == total:
            self._last = now
            self.progress.update(self._stage_task, completed=done, total=total)

    @hookimpl
    def pfslam_run_end(self, info, metrics, error) -> None:
        if self.progress is not None:
            self.progress.stop()


def _summary(result, extra: dict[str, Any] | None = None) -> None:
    from rich.console import Console
    from rich.table import Table

    m = result.metrics
    t = Table(title=f"pfslam run: {m['dataset']}", show_header=False)
    t.add_row("scans", f"{m['scans']:,}  ({plural(m['particles'], 'particle')})")
    t.add_row("data duration", f"{m['duration_s']:.1f} s, path {m['path_length_m']:.1f} m")
    tm = m["timing"]
    t.add_row("wall time", f"{tm['total_s']:.1f} s (loop {tm['loop_s']:.1f} s, "
                           f"{(tm['scans_per_s'] or 0):,.0f} scans/s)")
    acc = m.get("accuracy", {})
    if "ate" in acc:
        aligned = acc.get("ate_aligned", {}).get("rmse")
        t.add_row(f"ATE RMSE vs {m.get('reference_kind', 'reference')}",
                  f"{acc['ate']['rmse']:.3f} m" + (f" (SE(2)-aligned {aligned:.3f} m)" if aligned is not None else ""))
    mount = m.get("lidar_mount")
    if mount:
        t.add_row("lidar mounting yaw",
                  f"corrected by {mount['yaw_deg']:+.2f} deg ({len(mount['passes'])} warm-up "
                  f"pass{'es' if len(mount['passes']) != 1 else ''} "
                  f"over {mount['warmup_m']:.0f} m, {tm.get('mount_warmup_s', 0.0):.1f} s)"
                  if mount["applied"] else f"as calibrated: {mount['reason']}")
    lc = m.get("loop_closure")
    if lc:
        before = m.get("accuracy_filter", {}).get("ate", {}).get("rmse")
        t.add_row("loop closure", f"{plural(lc.get('loops', 0), 'loop')} of "
                                  f"{plural(lc.get('candidates', 0), 'candidate')}, "
                                  f"largest correction {lc.get('max_correction_m', 0.0):.2f} m, "
                                  f"{lc['seconds']:.1f} s"
                                  + (f"; filter's ATE before {before:.3f} m" if before is not None else ""))
    ma = m.get("map_accuracy")
    if ma and ma.get("precision") is not None:
        t.add_row("map vs truth", f"precision {ma['precision']:.3f} (±1 cell {ma['precision_1cell']:.3f}), "
                                  f"recall {ma['recall']:.3f} (±1 cell {ma['recall_1cell']:.3f})")
    h = m.get("health")
    if h and h.get("segments"):
        from pfslam.health import health_line

        t.add_row("health", health_line(h))
    for k, v in (extra or {}).items():
        t.add_row(k, str(v))
    if result.run_dir is not None:
        t.add_row("outputs", str(result.run_dir))
    Console().print(t)


# --------------------------------------------------------------------------- commands


def cmd_run(
    config: ConfigArg = None,
    set_: SetOpt = None,
    data: DataOpt = None,
    out: OutOpt = None,
    resume: Annotated[Optional[Path], typer.Option(
        "--resume", help="Continue an interrupted run from its checkpoint (its own config is used).",
        rich_help_panel="Checkpoints")] = None,
    checkpoint_every: Annotated[Optional[int], typer.Option(
        "--checkpoint-every", min=0, help="Save the filter state every N scans.",
        rich_help_panel="Checkpoints")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace the run in --out (once the new run is complete).")] = False,
    quiet: QuietOpt = False,
    max_memory: MaxMemOpt = None,
    viewer: ViewerOpt = False, save_rrd: RrdOpt = None,
) -> None:
    """Run particle-filter SLAM: a trajectory, an occupancy map and metrics in a run directory."""
    from pfslam.guards import memory_limit

    with memory_limit(max_memory):
        _run(config, set_, data, out, resume, checkpoint_every, force, quiet, viewer, save_rrd)


def _run(config, set_, data, out, resume, checkpoint_every, force, quiet, viewer, save_rrd) -> None:
    from pfslam.config import load_config_for
    from pfslam.manager import load_plugins
    from pfslam.runner import resumable_config, run

    plugins = load_plugins()
    overrides = list(set_ or [])
    if checkpoint_every is not None:
        overrides.append(f"checkpoint.every={checkpoint_every}")
    if resume is not None:
        if config or overrides or data or out or force:
            raise ConfigError("--resume continues a run with its own config: give no CONFIG, --set, "
                              "--data, --out, --force or --checkpoint-every")
        cfg, source = resumable_config(resume)
    else:
        cfg, source = load_config_for(config, overrides, data, plugins)
    rec = _recorder(plugins, viewer, save_rrd)
    result = run(cfg, source=source, plugins=plugins, out_dir=out, resume=resume, force=force,
                 observers=(() if quiet else (ProgressBar(),)) + ((rec,) if rec else ()))
    if not quiet:
        _summary(result)
    else:
        typer.echo(str(result.run_dir))


def cmd_texture(
    config: ConfigArg = None,
    set_: SetOpt = None,
    data: DataOpt = None,
    out: OutOpt = None,
    trajectory: Annotated[Optional[Path], typer.Option(
        "--trajectory", "-t", help="Reuse the trajectory and map of this finished run directory.")] = None,
    every: Annotated[int, typer.Option("--every", min=1, help="Use every k-th stereo frame.")] = 1,
    quiet: QuietOpt = False,
    max_memory: MaxMemOpt = None,
    viewer: ViewerOpt = False, save_rrd: RrdOpt = None,
) -> None:
    """SLAM + stereo texture: texture map, colored point cloud (.ply) and their metrics."""
    from pfslam.guards import memory_limit

    with memory_limit(max_memory):
        _texture(config, set_, data, out, trajectory, every, quiet, viewer, save_rrd)


def _texture(config, set_, data, out, trajectory, every, quiet, viewer, save_rrd) -> None:
    from pfslam import config as cfgmod
    from pfslam.config import load_config_for
    from pfslam.manager import load_plugins
    from pfslam.filter import build_components
    from pfslam.results import load_run
    from pfslam.runner import run

    plugins = load_plugins()
    rec = _recorder(plugins, viewer, save_rrd, texturing=True)  # recording on through the pass
    if trajectory is not None:
        cfg, traj, grid = load_run(trajectory)
        cfg = cfgmod.override(cfg, list(set_ or []), str(trajectory / "config.yaml"))
        source = str(trajectory / "config.yaml")
        cfg = cfgmod.resolve(cfg, plugins.registry, source)
        comps = build_components(cfg, plugins, source, roles=("dataset", "stereo", "texture", "surface"))
        seq = comps["dataset"].load()
        run_dir = Path(out) if out is not None else trajectory
        run_dir.mkdir(parents=True, exist_ok=True)
        slam_metrics: dict[str, Any] = {}
    else:
        cfg, source = load_config_for(config, list(set_ or []), data, plugins)
        observers = (() if quiet else (ProgressBar(),)) + ((rec,) if rec else ())
        res = run(cfg, source=source, plugins=plugins, out_dir=out, observers=observers)
        cfg, traj, grid, seq, run_dir = res.config, res.trajectory, res.grid, res.sequence, res.run_dir
        comps = build_components(cfg, plugins, source, roles=("stereo", "texture", "surface"))
        slam_metrics = res.metrics
    if seq.stereo is None or len(seq.stereo.t) == 0:
        raise PfslamError(f"{seq.name}: the data set has no stereo images to texture")
    if seq.calibration.stereo is None:
        raise PfslamError(f"{seq.name}: the data set has no stereo calibration")

    from pfslam.texturing import texture

    progress_cb = None
    prog = None
    if not quiet:
        from rich.progress import Progress

        prog = Progress(*progress_columns(), expand=True)
        prog.start()
        task = prog.add_task("texture", total=len(seq.stereo.t[::every]), rate="")

        def progress_cb(i: int, n: int) -> None:
            prog.update(task, completed=i + 1, total=n)
    try:
        tex_metrics = texture(seq, traj, grid, comps["stereo"], comps["texture"], run_dir=run_dir,
                              slam_metrics=slam_metrics, every=every, progress=progress_cb,
                              observer=rec, surface=comps["surface"]).metrics
    finally:
        if prog is not None:
            prog.stop()
    if quiet:
        typer.echo(str(run_dir))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title="pfslam texture", show_header=False)
    labels = {"frames": "stereo frames", "points": "stereo points", "voxel_size": "cloud voxel (m)",
              "painted_cells": "painted cells", "color_mae": "colour error vs truth (MAE, 0-255)",
              "painted_fraction": "ground painted (fraction)", "match_threads": "matching threads",
              "sgbm_s": "stereo matching (s, summed over frames)", "total_s": "wall time (s)",
              "sky_points_fraction": "sky-coloured cloud points (fraction)",
              "mesh_triangles": "mesh triangles",
              "mesh_accuracy_median": "mesh accuracy vs truth (median, m)",
              "mesh_accuracy_p90": "mesh accuracy vs truth (90th pct, m)",
              "mesh_completeness": "mesh completeness vs truth (fraction)",
              "mesh_color_mae": "mesh ground colour error (MAE, 0-255)"}
    for k, label in labels.items():
        if k in tex_metrics and tex_metrics[k] is not None:
            v = tex_metrics[k]
            t.add_row(label, f"{v:.3f}" if isinstance(v, float) else f"{v:,}")
    t.add_row("outputs", str(run_dir))
    Console().print(t)


def cmd_eval(
    estimate: Annotated[Optional[Path], typer.Argument(
        help="Estimated trajectory (TUM); or give --est.", show_default=False)] = None,
    reference: Annotated[Optional[Path], typer.Argument(
        help="Reference trajectory (TUM); or give --ref.", show_default=False)] = None,
    ref_opt: Annotated[Optional[Path], typer.Option(
        "--ref", help="Reference trajectory (TUM): evo's first file, `evo_ape tum REF EST`.")] = None,
    est_opt: Annotated[Optional[Path], typer.Option("--est", help="Estimated trajectory (TUM).")] = None,
    align: Annotated[bool, typer.Option("--align/--no-align", help="SE(2)-align the estimate first.")] = False,
    delta: Annotated[float, typer.Option("--delta", help="RPE delta.")] = 10.0,
    delta_unit: Annotated[str, typer.Option("--delta-unit", help="RPE delta unit: m, s or f (frames).")] = "m",
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write the results as JSON.")] = None,
    plot: Annotated[Optional[Path], typer.Option("--plot", help="Write a PNG of both trajectories.")] = None,
) -> None:
    """ATE and RPE of a trajectory against a reference (TUM files, as evo reads them).

    [b]pfslam eval --ref REF --est EST[/b], or positionally [b]pfslam eval EST REF[/b] (note: evo
    takes [b]REF EST[/b]). Positional files fill the roles that no option names, estimate first.
    """
    from rich.console import Console
    from rich.table import Table

    from pfslam import evaluation, results

    est_path, ref_path = _eval_files(estimate, reference, est_opt, ref_opt)
    unit = {"f": "frames", "frames": "frames", "m": "m", "s": "s"}.get(delta_unit)
    if unit is None:
        raise ConfigError(f"--delta-unit {delta_unit!r}: expected m, s or f")
    est = results.read_tum(est_path)
    ref = results.read_tum(ref_path)
    res = evaluation.evaluate(est, ref, align=align, delta=delta, delta_unit=unit)
    d = res.to_dict()
    d["files"] = {"estimate": str(est_path), "reference": str(ref_path)}
    console = Console()
    console.print(f"estimate:  {est_path}  ({len(est)} poses)\n"
                  f"reference: {ref_path}  ({len(ref)} poses, {res.n_matched} matched)",
                  highlight=False)
    t = Table(title=f"estimate {est_path.name} vs reference {ref_path.name}"
              + (" (SE(2)-aligned)" if align else "")
              + f"; RPE per {res.rpe_delta:g} {res.rpe_unit}")
    t.add_column("metric")
    for col in ("rmse", "mean", "median", "std", "max", "n"):
        t.add_column(col, justify="right")
    labels = {"ate": "ATE (m)", "rpe_trans": "RPE trans. (m)", "rpe_rot_deg": "RPE rot. (deg)"}
    for name in ("ate", "rpe_trans", "rpe_rot_deg"):
        row = d.get(name)
        if not row:
            continue
        t.add_row(labels[name], *[(f"{row[c]:.6f}" if isinstance(row.get(c), float) else str(row.get(c, "")))
                                  for c in ("rmse", "mean", "median", "std", "max", "n")])
    console.print(t)
    if json_out is not None:
        results.write_json(json_out, d)
    if plot is not None:
        evaluation.plot_trajectories(plot, est, ref, title=f"{est_path.name} vs {ref_path.name}")


def _eval_files(estimate: Path | None, reference: Path | None, est_opt: Path | None,
                ref_opt: Path | None) -> tuple[Path, Path]:
    """(estimate, reference) from the options and the positional files (estimate first)."""
    positional = [p for p in (estimate, reference) if p is not None]
    est, ref = est_opt, ref_opt
    if est is None and positional:
        est = positional.pop(0)
    if ref is None and positional:
        ref = positional.pop(0)
    if positional:
        raise ConfigError(f"pfslam eval: {positional[0]}: one file too many (--est and --ref "
                          "already name both trajectories)")
    if est is None or ref is None:
        missing = " and ".join(n for n, v in (("the estimate (--est)", est), ("the reference (--ref)", ref))
                               if v is None)
        raise ConfigError(f"pfslam eval: missing {missing}; usage: pfslam eval --ref REF --est EST")
    return est, ref


def cmd_export(
    run_dir: Annotated[Path, typer.Argument(help="A finished run directory.")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="nav2 (map.pgm + map.yaml), kitti "
                                     "(trajectory.kitti), tum (trajectory.tum) or ply (map.ply + "
                                     "trajectory.ply).")],
    out: Annotated[Optional[Path], typer.Option(
        "--out", "-o", help="Directory to write into (default: the run directory).")] = None,
) -> None:
    """Write a finished run's map and trajectory in the formats other tools open."""
    from pfslam.export import export_run

    for path in export_run(run_dir, fmt, out):
        typer.echo(str(path))


def cmd_plugins(
    role: Annotated[Optional[str], typer.Option("--role", "-r", help="Only this role.")] = None,
) -> None:
    """List every registered component: role, name, providing plugin and version, summary."""
    from rich.console import Console
    from rich.table import Table

    from pfslam.components import ROLE_NAMES
    from pfslam.manager import load_plugins

    if role is not None and role not in ROLE_NAMES:
        raise ConfigError(f"--role {role!r}: expected one of {', '.join(ROLE_NAMES)}")
    plugins = load_plugins()
    t = Table(title="pfslam components")
    for col in ("role", "name", "plugin", "version", "summary"):
        t.add_column(col)
    for e in plugins.registry.entries(role):
        t.add_row(e.role, e.name, e.plugin, e.version, e.summary)
    Console(width=200).print(t)


def cmd_validate(
    config: Annotated[str, typer.Argument(help="Config file or shipped config name.")],
    set_: SetOpt = None,
) -> None:
    """Check a config: structure, every component's params, and build every component."""
    from pfslam import config as cfgmod
    from pfslam.components import ROLE_NAMES
    from pfslam.manager import load_plugins
    from pfslam.filter import build_components

    plugins = load_plugins()
    cfg, source = cfgmod.load_config(config, list(set_ or []))
    cfg = cfgmod.resolve(cfg, plugins.registry, source)
    build_components(cfg, plugins, source, roles=ROLE_NAMES)
    typer.echo(f"{source}: ok")


def cmd_sweep(
    spec: Annotated[Path, typer.Argument(help="Sweep spec (YAML): configs x data sets x set x seeds.")],
    scheduler: Annotated[Optional[str], typer.Option(
        "--scheduler", help="A running Dask scheduler, tcp://HOST:PORT (default: a local cluster).")] = None,
    workers: Annotated[Optional[int], typer.Option(
        "--workers", "-w", min=1, help="Local worker processes (default: one per core); with "
        "--scheduler, wait for this many workers.")] = None,
    out: Annotated[Optional[Path], typer.Option(
        "--out", "-o", help="Sweep directory (default: runs/sweep-<spec name>); run again to resume.")] = None,
    quiet: QuietOpt = False,
) -> None:
    """Run a matrix of pfslam runs on Dask: one row per cell in results.parquet / .csv, plots."""
    from rich.console import Console

    from pfslam.sweep import run_sweep
    from pfslam.sweep_report import summary

    res = run_sweep(spec, out, scheduler=scheduler, workers=workers, progress=not quiet)
    if quiet:
        typer.echo(str(res.out))
        return
    con = Console()
    con.print(summary(res.rows, res.metric))
    failed = [r for r in res.rows if r.get("status") != "ok"]
    for r in failed:
        con.print(f"[red]{r['status']}[/red] {r['dataset']} {r['config']} {r.get('set') or ''} seed "
                  f"{r['seed']}: {r.get('error')}", markup=True, highlight=False)
    con.print(f"{len(res.rows)} cells ({res.ran} run now, {res.skipped} complete before, "
              f"{len(failed)} not ok) in {res.wall_s:.1f} s: {res.out}")


def cmd_config_defaults(
    role: Annotated[str, typer.Argument(help="Role: dataset, motion, observation, ...")],
    name: Annotated[str, typer.Argument(help="Component name (see `pfslam plugins`).")],
) -> None:
    """A component's parameters with their defaults and descriptions, as YAML."""
    from pfslam.manager import load_plugins

    plugins = load_plugins()
    entry = plugins.registry.get(role, name)
    typer.echo(params_yaml(entry))


def cmd_config_show(
    config: ConfigArg = None,
    set_: SetOpt = None,
) -> None:
    """The resolved config (every default filled in), as a run would write it."""
    from pfslam import config as cfgmod
    from pfslam.manager import load_plugins

    plugins = load_plugins()
    cfg, source = cfgmod.load_config(config, list(set_ or []))
    typer.echo(cfgmod.dump_config(cfgmod.resolve(cfg, plugins.registry, source)), nl=False)


def params_yaml(entry) -> str:
    import yaml
    from pydantic_core import PydanticUndefined

    lines = [f"# {entry.role} {entry.name!r} (plugin {entry.plugin}): {entry.summary}",
             "name: " + entry.name, "params:"]
    fields = entry.params.model_fields
    if not fields:
        lines[-1] = "params: {}"
    for fname, f in fields.items():
        if f.default is PydanticUndefined and f.default_factory is None:
            val, note = "null", "required"
        else:
            default = f.default_factory() if f.default_factory is not None else f.default
            if hasattr(default, "model_dump"):
                default = default.model_dump(mode="json")
            val = yaml.safe_dump(default, default_flow_style=True).strip()
            if val.endswith("\n...") or val.endswith("..."):
                val = val.replace("\n...", "").replace("...", "").strip()
            note = ""
        desc = (f.description or "").replace("\n", " ")
        comment = "  # " + "; ".join(x for x in (note, desc) if x) if (note or desc) else ""
        lines.append(f"  {fname}: {val}{comment}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    app = make_app()
    app(args=argv, prog_name="pfslam")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
