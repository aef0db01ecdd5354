"""The run: load -> loop over the scans -> close loops -> evaluate -> write.

``run()`` is the library entry point (the CLI only loads inputs, calls it and prints). It drives a
:class:`Run`, a short template whose steps are its methods, in the manner of KISS-ICP's pipeline.
A dead-reckoning run is a config (one particle, no noise, the ``none`` observation and
resampler), not another code path.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pfslam import config as cfgmod
from pfslam import evaluation, results
from pfslam.checkpoint import (check_matches, config_hash, data_fingerprint, load_checkpoint,
                               save_checkpoint)
from pfslam.errors import PfslamError, PluginError, RunInterrupted
from pfslam.filter import (Components, Filter, build_components, component_rngs, plugin_of,
                           scans_to_run)
from pfslam.manager import Plugins, load_plugins
from pfslam.mount import MountEstimate, estimate_lidar_yaw
from pfslam.rundir import RunDirectory
from pfslam.types import NS_PER_S, OccupancyGrid, RunInfo, RunResult, Trajectory


def run(
    cfg: cfgmod.RunConfig,
    *,
    source: str = "<config>",
    plugins: Plugins | None = None,
    out_dir: str | Path | None = None,
    write: bool = True,
    resume: str | Path | None = None,
    force: bool = False,
    observers: tuple[object, ...] = (),
) -> RunResult:
    """Run SLAM for ``cfg``.

    ``out_dir`` is the run directory (default: a new one under ``cfg.output.dir``); one that
    already holds a run is refused unless ``force``, which replaces it once the new run is
    complete. ``resume`` is a run directory whose checkpoint to continue from (its config is
    used). ``observers`` are plugin objects (e.g. a progress bar) registered for this run's
    lifecycle hooks.
    """
    plugins = plugins or load_plugins()
    for obs in observers:
        name = type(obs).__name__
        plugins.pm.register(obs, name=name if plugins.pm.get_plugin(name) is None else None)
    try:
        return Run(cfg, source=source, plugins=plugins, out_dir=out_dir, write=write,
                   resume=resume, force=force).execute()
    finally:
        for obs in observers:
            plugins.pm.unregister(obs)


@dataclass
class Closed:
    """What the loop-closure back end made of the filter's run."""

    trajectory: Trajectory  # corrected
    grid: OccupancyGrid  # rebuilt from the corrected poses
    filter_trajectory: Trajectory  # as the filter estimated it
    report: dict[str, Any]
    seconds: float


@dataclass
class _Timing:
    start: float = 0.0
    load_s: float = 0.0
    loop_s: float = 0.0
    mount_s: float = 0.0  # the warm-up of scan.mount_yaw_warmup
    start_k: int = 0


class Run:
    """One run of the filter over a data set, with its run directory."""

    def __init__(self, cfg: cfgmod.RunConfig, *, source: str, plugins: Plugins,
                 out_dir: str | Path | None, write: bool, resume: str | Path | None,
                 force: bool = False):
        self.plugins = plugins
        self.resume_state: dict[str, Any] | None = None
        if resume is not None:
            resume = Path(resume)
            cfg, source = resumable_config(resume)
            self.resume_state = load_checkpoint(resume)
        self.source = source
        self.cfg = cfgmod.resolve(cfg, plugins.registry, source)
        self.config_text = cfgmod.dump_config(self.cfg)
        self.config_hash = config_hash(self.config_text)
        if self.resume_state is not None:
            check_matches(resume, self.resume_state, config=self.config_hash)
        self.dir: RunDirectory | None = None
        if write:
            self.dir = RunDirectory.open(resume if resume is not None else out_dir,
                                         parent=self.cfg.output.dir, name=self.cfg.output.name,
                                         resume=resume is not None, force=force)
            results.write_text(self.dir.path / "config.yaml", self.config_text)
            results.write_status(self.dir.path, "running")
        self.run_dir = None if self.dir is None else self.dir.path
        self._fingerprint: str | None = None  # of the data set, hashed when first needed
        self.filt: Filter | None = None
        self.mount: MountEstimate | None = None  # with scan.mount_yaw_warmup
        self.info: RunInfo | None = None
        self.timing = _Timing()

    # ------------------------------------------------------------------ the template
    def execute(self) -> RunResult:
        try:
            with _sigterm_as_interrupt():
                result = self._execute()
        finally:
            if self.dir is not None:
                self.dir.close()
        # the run is complete and its outputs are in place: a failing observer cannot undo that
        self.plugins.call("pfslam_run_end", info=self.info, metrics=result.metrics, error=None,
                          after=f"the run is complete; its outputs are in {result.run_dir}")
        return result

    def _execute(self) -> RunResult:
        try:
            self.load()
            self.loop()
            closed = self.close_loops()
            result = self.evaluate(closed)
            if self.dir is not None:
                results.write_run(result)
                result.run_dir = self.dir.commit()
            return result
        except KeyboardInterrupt as e:
            msg = self._interrupted()
            self._end(e)
            raise RunInterrupted(msg) from None
        except BaseException as e:
            if self.run_dir is not None:
                results.write_status(self.run_dir, "failed", reason=f"{type(e).__name__}: {e}",
                                     scan=(self.filt.k if self.filt is not None else None))
                if self.dir.final != self.dir.path:
                    self.dir.discard()
            self._end(e)
            raise

    def _end(self, error: BaseException) -> None:
        """``pfslam_run_end`` for a run that stopped on ``error`` (its own failure is secondary)."""
        if self.info is None:
            return
        try:
            self.plugins.call("pfslam_run_end", info=self.info, metrics={}, error=error)
        except PfslamError:
            pass  # the run's own error is the one to report

    def load(self) -> None:
        """Build the components, load the data and set up the filter (restored on resume)."""
        self.timing.start = time.perf_counter()
        comps = Components(**build_components(self.cfg, self.plugins, self.source))
        t0 = time.perf_counter()
        seq = comps.dataset.load()
        self.timing.load_s = time.perf_counter() - t0
        if self.cfg.scan.mount_yaw_warmup > 0:
            seq, comps = self._warm_up(seq)
        self.filt = Filter(self.cfg, comps, seq)
        if self.resume_state is not None:
            check_matches(self.run_dir, self.resume_state, config=self.config_hash,
                          data=self.data_fingerprint())
            self.filt.restore(self.resume_state["state"])
        self.info = RunInfo(config=self.cfg, run_dir=self.run_dir, sequence=seq,
                            n_scans=self.filt.n, start_scan=self.filt.k, filter=self.filt)
        self.plugins.call("pfslam_run_start", info=self.info)

    def _warm_up(self, seq) -> tuple[Any, Components]:
        """``scan.mount_yaw_warmup``: the lidar's mounting yaw estimated (pfslam.mount) before the
        run starts, shown as a stage of the progress; returns the data with the corrected
        extrinsic and fresh components (the same seeds) for the run's filter. On resume the
        warm-up runs again: it is deterministic, so it finds the same yaw."""
        t0 = time.perf_counter()
        # what the stage's observers are told (and what ends them if the warm-up fails)
        self.info = RunInfo(config=self.cfg, run_dir=self.run_dir, sequence=seq,
                            n_scans=scans_to_run(self.cfg, seq))

        def progress(done: int, total: int) -> None:
            self.plugins.call("pfslam_stage_progress", info=self.info,
                              stage="lidar yaw warm-up", done=done, total=total)

        seq, self.mount = estimate_lidar_yaw(self.cfg, self.plugins, self.source, seq, progress)
        self.timing.mount_s = time.perf_counter() - t0
        return seq, Components(**build_components(self.cfg, self.plugins, self.source))

    def loop(self) -> None:
        """Every scan through the filter, with the step hook and periodic checkpoints."""
        filt = self.filt
        every = self.cfg.checkpoint.every
        call = self.plugins.call
        self.timing.start_k = filt.k
        t0 = time.perf_counter()
        with _StopBetweenSteps() as stop:
            while filt.k < filt.n:
                tb = time.perf_counter()
                step = filt.step()
                call("pfslam_step_end", step=step)
                if every and self.run_dir is not None and filt.k % every == 0:
                    self._checkpoint()
                # hooks, checkpoints and the loop itself: what the stages did not measure
                filt.stage_s["bookkeeping"] += time.perf_counter() - tb - filt.last_step_s
                if stop.signum is not None:
                    raise KeyboardInterrupt
        self.timing.loop_s = time.perf_counter() - t0

    def _checkpoint(self) -> None:
        save_checkpoint(self.run_dir, self.filt, config=self.config_hash,
                        data=self.data_fingerprint())

    def data_fingerprint(self) -> str:
        """The loaded data set's fingerprint, for checkpoints: hashed the first time a run saves or
        resumes one (0.1 s on a KAIST-length drive that a run without checkpoints need not pay)."""
        if self._fingerprint is None:
            self._fingerprint = data_fingerprint(self.filt.seq)
        return self._fingerprint

    def close_loops(self) -> Closed | None:
        """The config's loop closure on the filter's trajectory, and the map rebuilt from the
        corrected poses (``None`` when the back end is ``none`` or there is nothing to correct)."""
        return close_loops(self.cfg, self.filt, self.plugins, self.source, self.info)

    def evaluate(self, closed: Closed | None) -> RunResult:
        """The run's result and its metrics (accuracy where the data set has a reference)."""
        filt, cfg, t = self.filt, self.cfg, self.timing
        seq = filt.seq
        traj = filt.trajectory() if closed is None else closed.trajectory
        grid = filt.c.mapper.grid() if closed is None else closed.grid
        processed = filt.k - t.start_k
        metrics: dict[str, Any] = {
            "dataset": seq.name,
            "scans": filt.k,
            "particles": cfg.particles,
            "duration_s": float(traj.t[-1] - traj.t[0]) / NS_PER_S if len(traj) > 1 else 0.0,
            "path_length_m": traj.path_length(),
            "weight_updates": filt.updates,
            "resamples": filt.resamples,
            "mean_neff": filt.neff_sum / max(filt.k, 1),
            "timing": {
                "load_s": t.load_s,
                "loop_s": t.loop_s,
                **({"mount_warmup_s": t.mount_s} if self.mount is not None else {}),
                "total_s": time.perf_counter() - t.start,
                "scans_per_s": processed / t.loop_s if t.loop_s > 0 else None,
                "per_scan_ms": {k: 1e3 * v / max(filt.k, 1) for k, v in filt.stage_s.items()},
            },
            "skipped": dict(seq.skipped),
            **({} if self.mount is None else {"lidar_mount": self.mount.report()}),
            "map": {"resolution": grid.geometry.resolution, "shape": list(grid.geometry.shape)},
        }
        # the filter's own health per segment (before loop closure: what the filter knew)
        ft = filt.trajectory()
        step = np.hypot(np.diff(ft.poses[:, 0]), np.diff(ft.poses[:, 1]))
        metrics["health"] = filt.health.summary(filt.k, np.concatenate([[0.0], np.cumsum(step)]))
        if closed is not None:
            metrics["loop_closure"] = {"name": cfg.loop_closure.name, "seconds": closed.seconds,
                                       **closed.report}
            metrics["timing"]["loop_closure_s"] = closed.seconds
        if seq.reference is not None:
            metrics["reference_kind"] = seq.reference_kind
            metrics["accuracy"] = evaluation.trajectory_accuracy(traj, seq.reference)
            if closed is not None:
                metrics["accuracy_filter"] = evaluation.trajectory_accuracy(closed.filter_trajectory,
                                                                            seq.reference)
        online = filt.online_trajectory() if filt.per_particle else None
        if online is not None:
            metrics["mapper_memory"] = dict(filt.c.mapper.memory())
            if seq.reference is not None:
                metrics["accuracy_online"] = evaluation.trajectory_accuracy(online, seq.reference)
        if seq.truth is not None and seq.truth.occupancy is not None:
            metrics["map_accuracy"] = evaluation.map_accuracy(grid, seq.truth.occupancy,
                                                              seq.truth.occupancy_geometry)
        return RunResult(run_dir=self.run_dir, trajectory=traj, grid=grid, metrics=metrics,
                         sequence=seq, config=cfg,
                         filter_trajectory=None if closed is None else closed.filter_trajectory,
                         online_trajectory=online)

    # ------------------------------------------------------------------ interrupts
    def _interrupted(self) -> str:
        """On Ctrl-C / SIGTERM: the trajectory so far and a checkpoint to resume from.

        The loop stops between two steps (:class:`_StopBetweenSteps`), so the filter's state is
        that of the scans processed: resuming it gives the uninterrupted run's result.
        """
        filt, run_dir = self.filt, self.run_dir
        if run_dir is None:
            return "interrupted"
        if filt is None or filt.k == 0 or filt.mid_step:
            reason = "interrupted before the first scan" if filt is None or filt.k == 0 else (
                f"interrupted during scan {filt.k}/{filt.n}; partial outputs up to the last "
                f"checkpoint in {run_dir}")
            results.write_status(run_dir, "interrupted", reason=reason,
                                 scan=None if filt is None else filt.k)
            return reason
        traj = filt.trajectory()
        results.write_tum(run_dir / "trajectory.tum", traj)
        results.write_trajectory_csv(run_dir / "trajectory.csv", traj)
        self._checkpoint()
        msg = (f"interrupted at scan {filt.k}/{filt.n}; partial outputs in {run_dir}; "
               f"resume with: pfslam run --resume {run_dir}")
        results.write_status(run_dir, "interrupted", reason=msg, scan=filt.k)
        return msg


def resumable_config(run_dir: Path) -> tuple[cfgmod.RunConfig, str]:
    """The config of a run directory to resume, or one line saying why it cannot be resumed."""
    if not run_dir.is_dir():
        raise PfslamError(f"--resume {run_dir}: no such run directory")
    if not (run_dir / "config.yaml").is_file():
        raise PfslamError(f"--resume {run_dir}: not a run directory (no config.yaml)")
    try:
        import json

        state = json.loads((run_dir / "status.json").read_text()).get("state")
    except (OSError, ValueError):
        state = None
    if state == "complete":
        raise PfslamError(f"--resume {run_dir}: the run is complete; nothing to resume")
    return cfgmod.load_config(run_dir / "config.yaml")


class _StopBetweenSteps:
    """Inside the scan loop, SIGINT and SIGTERM only set a flag that the loop checks after each
    step, so that a run stops with a consistent state; a second signal stops it at once."""

    def __enter__(self):
        self.signum: int | None = None
        self.old: dict[int, Any] = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.old[sig] = signal.signal(sig, self._flag)
            except ValueError:  # not the main thread: signals stay as they are
                break
        return self

    def _flag(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __exit__(self, *exc):
        for sig, old in self.old.items():
            signal.signal(sig, old)
        return False


class _sigterm_as_interrupt:
    """SIGTERM stops a run like Ctrl-C does (partial outputs, resumable)."""

    def __enter__(self):
        self.old = None
        try:
            self.old = signal.signal(signal.SIGTERM, self._raise)
        except ValueError:  # not the main thread
            self.old = None
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        return False


def close_loops(cfg: cfgmod.RunConfig, filt: Filter, plugins: Plugins, source: str,
                info: RunInfo | None = None) -> Closed | None:
    """Run the config's loop closure on the filter's trajectory and rebuild the map from the
    corrected poses (``None`` when the back end is ``none`` or there is nothing to correct)."""
    lc = filt.c.loop_closure
    if not lc.closes or filt.k < 3:
        return None
    t0 = time.perf_counter()
    raw = filt.trajectory()
    ranges = filt.seq.lidar.ranges

    def scan(k: int):
        return filt.project(int(raw.t[k]), ranges[k])

    rng = component_rngs(cfg.seed)["mapper"]

    def new_mapper():
        return plugins.registry.build("mapper", cfg.mapper, rng, key="mapper.params", source=source)

    def progress(done: int, total: int) -> None:
        if info is not None:
            plugins.call("pfslam_stage_progress", info=info, stage="loop closure", done=done,
                         total=total)

    poses, report = lc.close(raw.poses.copy(), scan, new_mapper, progress)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != raw.poses.shape or not np.all(np.isfinite(poses)):
        raise PluginError(
            f"loop_closure {lc.name!r} (plugin {plugin_of(lc)!r}) returned poses of "
            f"shape {poses.shape} (finite: {bool(np.all(np.isfinite(poses)))}); expected finite "
            f"{raw.poses.shape}")
    mapper = new_mapper()
    for k in range(filt.k):
        mapper.update(poses[k], scan(k))
    return Closed(trajectory=Trajectory(t=raw.t.copy(), poses=poses), grid=mapper.grid(),
                  filter_trajectory=raw, report=dict(report), seconds=time.perf_counter() - t0)


__all__ = ["run", "Run", "RunResult", "close_loops"]
