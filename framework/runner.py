"""The filter loop: predict / weight / resample / map over the scans of a sequence.

``run()`` is the library entry point (the CLI only loads inputs, calls it and prints). It is a
short template: build the components -> load the data -> loop over the scans -> write outputs ->
evaluate. A dead-reckoning run is a config (one particle, no noise, the ``none`` observation and
resampler), not another code path.
"""

from __future__ import annotations

import pickle
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pfslam import config as cfgmod
from pfslam import results
from pfslam.errors import ConfigError, PfslamError, PluginError, RunInterrupted
from pfslam.filter import Components, Filter, build_components, component_rngs, plugin_of
from pfslam.manager import Plugins, load_plugins
from pfslam.types import NS_PER_S, OccupancyGrid, RunInfo, Sequence, StepInfo, Trajectory
CHECKPOINT = "checkpoint.pkl"
FILTER_TRAJECTORY = "trajectory_filter.tum"  # before loop closure (written only with one)


@dataclass
class RunResult:
    run_dir: Path | None
    trajectory: Trajectory
    grid: OccupancyGrid
    metrics: dict[str, Any]
    sequence: Sequence
    config: cfgmod.RunConfig
    # the filter's own trajectory when a loop closure corrected ``trajectory`` (else None)
    filter_trajectory: Trajectory | None = None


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


# --------------------------------------------------------------------------- the run


def run(
    cfg: cfgmod.RunConfig,
    *,
    source: str = "<config>",
    plugins: Plugins | None = None,
    out_dir: str | Path | None = None,
    write: bool = True,
    resume: str | Path | None = None,
    observers: tuple[object, ...] = (),
) -> RunResult:
    """Run SLAM for ``cfg``.

    ``out_dir`` is the run directory (default: a new one under ``cfg.output.dir``); ``resume`` a
    run directory whose checkpoint to continue from (its config is used). ``observers`` are
    plugin objects (e.g. a progress bar) registered for this run's lifecycle hooks.
    """
    plugins = plugins or load_plugins()
    for obs in observers:
        plugins.pm.register(obs)
    try:
        return _run(cfg, source, plugins, out_dir, write, resume)
    finally:
        for obs in observers:
            plugins.pm.unregister(obs)


def _run(cfg, source, plugins, out_dir, write, resume) -> RunResult:
    resume_state = None
    if resume is not None:
        run_dir = Path(resume)
        if not (run_dir / "config.yaml").exists():
            raise PfslamError(f"{run_dir}: not a run directory (no config.yaml)")
        cfg, source = cfgmod.load_config(run_dir / "config.yaml")
        resume_state = load_checkpoint(run_dir)
    cfg = cfgmod.resolve(cfg, plugins.registry, source)
    run_dir: Path | None = None
    if write:
        if resume is not None:
            run_dir = Path(resume)
        elif out_dir is not None:
            run_dir = Path(out_dir)
            run_dir.mkdir(parents=True, exist_ok=True)
        else:
            run_dir = results.new_run_dir(cfg.output.dir, cfg.output.name)
        results.write_text(run_dir / "config.yaml", cfgmod.dump_config(cfg))
        results.write_status(run_dir, "running")

    info: RunInfo | None = None
    metrics: dict[str, Any] = {}
    filt: Filter | None = None
    try:
        t_start = time.perf_counter()
        comps = Components(**build_components(cfg, plugins, source))
        t_load0 = time.perf_counter()
        seq = comps.dataset.load()
        t_load = time.perf_counter() - t_load0
        filt = Filter(cfg, comps, seq)
        if resume_state is not None:
            filt.restore(resume_state)
        info = RunInfo(config=cfg, run_dir=run_dir, sequence=seq, n_scans=filt.n, start_scan=filt.k)
        plugins.hook.pfslam_run_start(info=info)
        every = cfg.checkpoint.every
        t_loop0 = time.perf_counter()
        start_k = filt.k
        hook_step = plugins.hook.pfslam_step_end
        with _sigterm_as_interrupt():
            while filt.k < filt.n:
                tb = time.perf_counter()
                step = filt.step()
                hook_step(step=step)
                if every and run_dir is not None and filt.k % every == 0:
                    save_checkpoint(run_dir, filt)
                # hooks, checkpoints and the loop itself: what the stages did not measure
                filt.stage_s["bookkeeping"] += time.perf_counter() - tb - filt.last_step_s
        loop_s = time.perf_counter() - t_loop0
        closed = close_loops(cfg, filt, plugins, source, info)
        result = _finish(cfg, filt, seq, run_dir, t_load, loop_s, start_k, time.perf_counter() - t_start,
                         closed)
        plugins.hook.pfslam_run_end(info=info, metrics=result.metrics, error=None)
        return result
    except KeyboardInterrupt as e:
        msg = "interrupted"
        if filt is not None and run_dir is not None:
            partial = _write_partial(cfg, filt, seq, run_dir)
            msg = (f"interrupted at scan {filt.k}/{filt.n}; partial outputs in {run_dir}"
                   + (f"; resume with: pfslam run --resume {run_dir}" if partial else ""))
            results.write_status(run_dir, "interrupted", reason=msg, scan=filt.k)
        if info is not None:
            plugins.hook.pfslam_run_end(info=info, metrics=metrics, error=e)
        raise RunInterrupted(msg) from None
    except BaseException as e:
        if run_dir is not None:
            results.write_status(run_dir, "failed", reason=f"{type(e).__name__}: {e}",
                                 scan=(filt.k if filt is not None else None))
        if info is not None:
            plugins.hook.pfslam_run_end(info=info, metrics=metrics, error=e)
        raise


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


def _write_partial(cfg, filt: Filter, seq: Sequence, run_dir: Path) -> bool:
    """On interrupt: the trajectory so far, and a checkpoint when checkpoints are enabled."""
    if filt.k == 0:
        return False
    traj = filt.trajectory()
    results.write_tum(run_dir / "trajectory.tum", traj)
    results.write_trajectory_csv(run_dir / "trajectory.csv", traj)
    if cfg.checkpoint.every:
        save_checkpoint(run_dir, filt)
        return True
    return False


@dataclass
class Closed:
    """What the loop-closure back end made of the filter's run."""

    trajectory: Trajectory  # corrected
    grid: OccupancyGrid  # rebuilt from the corrected poses
    filter_trajectory: Trajectory  # as the filter estimated it
    report: dict[str, Any]
    seconds: float


def close_loops(cfg: cfgmod.RunConfig, filt: Filter, plugins: Plugins, source: str,
                info: RunInfo | None = None) -> Closed | None:
    """Run the config's loop closure on the filter's trajectory and rebuild the map from the
    corrected poses (``None`` when the back end is ``none`` or there is nothing to correct)."""
    lc = filt.c.loop_closure
    if not getattr(lc, "closes", True) or filt.k < 3:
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
            plugins.hook.pfslam_stage_progress(info=info, stage="loop closure", done=done, total=total)

    poses, report = lc.close(raw.poses.copy(), scan, new_mapper, progress)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != raw.poses.shape or not np.all(np.isfinite(poses)):
        raise PluginError(
            f"loop_closure {getattr(lc, 'name', '?')!r} (plugin {plugin_of(lc)!r}) returned poses of "
            f"shape {poses.shape} (finite: {bool(np.all(np.isfinite(poses)))}); expected finite "
            f"{raw.poses.shape}")
    mapper = new_mapper()
    for k in range(filt.k):
        mapper.update(poses[k], scan(k))
    return Closed(trajectory=Trajectory(t=raw.t.copy(), poses=poses), grid=mapper.grid(),
                  filter_trajectory=raw, report=dict(report), seconds=time.perf_counter() - t0)


def _finish(cfg, filt: Filter, seq: Sequence, run_dir: Path | None, t_load: float, loop_s: float,
            start_k: int, total_s: float, closed: Closed | None = None) -> RunResult:
    traj = filt.trajectory() if closed is None else closed.trajectory
    grid = filt.c.mapper.grid() if closed is None else closed.grid
    st = dict(filt.stage_s)
    processed = filt.k - start_k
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
            "load_s": t_load,
            "loop_s": loop_s,
            "total_s": total_s,
            "scans_per_s": processed / loop_s if loop_s > 0 else None,
            "per_scan_ms": {k: 1e3 * v / max(filt.k, 1) for k, v in st.items()},
        },
        "skipped": dict(seq.skipped),
        "map": {"resolution": grid.geometry.resolution, "shape": list(grid.geometry.shape)},
    }
    if closed is not None:
        metrics["loop_closure"] = {"name": cfg.loop_closure.name, "seconds": closed.seconds,
                                   **closed.report}
        metrics["timing"]["loop_closure_s"] = closed.seconds
    if seq.reference is not None:
        metrics["reference_kind"] = seq.reference_kind
        metrics["accuracy"] = trajectory_accuracy(traj, seq.reference)
        if closed is not None:
            metrics["accuracy_filter"] = trajectory_accuracy(closed.filter_trajectory, seq.reference)
    if seq.truth is not None and seq.truth.occupancy is not None:
        metrics["map_accuracy"] = map_accuracy(grid, seq.truth.occupancy, seq.truth.occupancy_geometry)
    result = RunResult(run_dir=run_dir, trajectory=traj, grid=grid, metrics=metrics, sequence=seq,
                       config=cfg, filter_trajectory=None if closed is None else closed.filter_trajectory)
    if run_dir is not None:
        write_outputs(result)
    return result


def trajectory_accuracy(traj: Trajectory, ref: Trajectory) -> dict[str, Any]:
    """ATE (unaligned: the filter starts at the reference's first pose; and SE(2)-aligned) + RPE,
    computed from what the run directory holds: the estimate as ``trajectory.tum`` stores it and
    the reference at the scan times it covers as ``reference.tum`` stores it, so that
    ``evo_ape tum reference.tum trajectory.tum`` (and ``pfslam eval``) give the same numbers."""
    try:
        from pfslam import evaluation
    except ImportError:  # pragma: no cover - evaluation module missing
        return {}
    ref_at = results.reference_at_scans(traj, ref)
    if ref_at is None:
        return {"errors": {"ate": "the reference covers none of the scan times"}}
    est_w, ref_w = results.as_written(traj), results.as_written(ref_at)
    out: dict[str, Any] = {}
    metrics = {
        "ate": lambda: evaluation.ate(est_w, ref_w, align=False),
        "ate_aligned": lambda: evaluation.ate(est_w, ref_w, align=True),
        "rpe_10m": lambda: evaluation.rpe(est_w, ref_w, delta=10.0, unit="m"),
    }
    for name, fn in metrics.items():
        try:
            out[name] = fn()
        except Exception as e:  # one metric that cannot be computed must not lose the others
            out.setdefault("errors", {})[name] = f"{type(e).__name__}: {e}"
    return out


def map_accuracy(grid: OccupancyGrid, truth: np.ndarray, truth_geo, threshold: float = 0.0) -> dict[str, Any]:
    """Precision / recall of the occupied cells against the true occupancy, at the run's resolution.

    The truth is sampled at the centres of the estimated grid's cells. Precision: estimated
    occupied cells that are truly occupied (exactly, and within one cell). Recall: truly occupied
    cells that the run observed (any log-odds change within one cell) and marked occupied (exactly /
    within one cell).
    """
    geo = grid.geometry
    rows, cols = geo.shape
    # both grids are axis-aligned: a cell centre's truth row depends on its row only, its truth
    # column on its column only (no full-grid index arrays: 0.1 m grids have ~10^7 cells)
    tr = truth_geo.cell_of(geo.center_of(np.stack([np.arange(rows), np.zeros(rows, np.int64)], -1)))[:, 0]
    tc = truth_geo.cell_of(geo.center_of(np.stack([np.zeros(cols, np.int64), np.arange(cols)], -1)))[:, 1]
    r_in = np.flatnonzero((tr >= 0) & (tr < truth_geo.shape[0]))
    c_in = np.flatnonzero((tc >= 0) & (tc < truth_geo.shape[1]))
    t_occ = np.zeros((rows, cols), dtype=bool)
    t_occ[np.ix_(r_in, c_in)] = np.asarray(truth, dtype=bool)[np.ix_(tr[r_in], tc[c_in])]
    est = grid.log_odds > threshold
    seen = grid.log_odds != 0

    def dilate(m: np.ndarray) -> np.ndarray:
        out = m.copy()
        out[1:, :] |= m[:-1, :]
        out[:-1, :] |= m[1:, :]
        out2 = out.copy()
        out2[:, 1:] |= out[:, :-1]
        out2[:, :-1] |= out[:, 1:]
        return out2

    t_d, e_d, seen_d = dilate(t_occ), dilate(est), dilate(seen)
    n_est = int(est.sum())
    t_seen = t_occ & seen_d
    n_t = int(t_seen.sum())
    return {
        "occupied_cells": n_est,
        "precision": float((est & t_occ).sum() / n_est) if n_est else None,
        "precision_1cell": float((est & t_d).sum() / n_est) if n_est else None,
        "recall": float((t_seen & est).sum() / n_t) if n_t else None,
        "recall_1cell": float((t_seen & e_d).sum() / n_t) if n_t else None,
    }


# --------------------------------------------------------------------------- outputs


def write_outputs(result: RunResult) -> None:
    run_dir = result.run_dir
    assert run_dir is not None
    results.write_tum(run_dir / "trajectory.tum", result.trajectory)
    results.write_trajectory_csv(run_dir / "trajectory.csv", result.trajectory)
    if result.filter_trajectory is not None:
        results.write_tum(run_dir / FILTER_TRAJECTORY, result.filter_trajectory)
    grid = result.grid
    results.save_npy(run_dir / "map.npy", grid.log_odds)
    results.write_json(run_dir / "map.json", {"geometry": grid.geometry.to_dict(),
                                              "values": "log-odds", "dtype": str(grid.log_odds.dtype)})
    ref = result.sequence.reference
    if ref is not None:
        # on the same time base: the reference at the scan times it covers
        ref_at = results.reference_at_scans(result.trajectory, ref)
        if ref_at is not None:
            results.write_tum(run_dir / "reference.tum", ref_at)
    results.write_standard_formats(run_dir, result.trajectory, grid)
    if result.config.output.map_png:
        from pfslam import figures

        figures.save(run_dir / "map.png", figures.map_figure(grid, result.trajectory, ref))
    results.write_json(run_dir / "metrics.json", result.metrics)
    try:
        (run_dir / CHECKPOINT).unlink()
    except FileNotFoundError:
        pass
    results.write_status(run_dir, "complete")


def load_run(run_dir: str | Path) -> tuple[cfgmod.RunConfig, Trajectory, OccupancyGrid]:
    """Read a finished run directory back: its config, trajectory and map."""
    import json

    from pfslam.types import GridGeometry

    run_dir = Path(run_dir)
    status = run_dir / "status.json"
    if status.exists():
        state = json.loads(status.read_text()).get("state")
        if state != "complete":
            raise PfslamError(f"{run_dir}: the run is not complete (status: {state})")
    cfg, _ = cfgmod.load_config(run_dir / "config.yaml")
    traj = results.read_tum(run_dir / "trajectory.tum")
    try:
        meta = json.loads((run_dir / "map.json").read_text())["geometry"]
        geo = GridGeometry(meta["x0"], meta["y0"], meta["resolution"], tuple(meta["shape"]))
        grid = OccupancyGrid(geo, np.load(run_dir / "map.npy"))
    except (OSError, KeyError, ValueError) as e:
        raise PfslamError(f"{run_dir}: cannot read the map (map.npy / map.json): {e}") from None
    return cfg, traj, grid


__all__ = ["run", "RunResult", "RunInfo", "StepInfo", "Filter", "load_run", "ConfigError"]
