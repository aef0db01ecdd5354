"""``pfslam sweep``: a matrix of ordinary pfslam runs on a Dask cluster, as one table.

A spec (YAML, validated here with pydantic) crosses configs x data sets x ``set`` overrides (a list
value expands to a grid) x odometry-corruption seeds x filter seeds. Each cell is one
``pfslam.runner.run`` on a worker, with its usual run directory under ``DIR/cells/<key>/``; its
row (parameters, resolved config hash, ATE, RPE, map precision / recall, ms per scan, peak RSS,
status, error) goes to ``DIR/results.parquet`` and ``DIR/results.csv``.

The dead-reckoning ATE of a cell is a separate task shared by every cell on the same input: the
cell's resolved config with one particle, the motion model's noise off and no weighting or
resampling (what configs/dead-reckoning.yaml is), so it integrates exactly the odometry the
filter was given, corruption included, on the cell's scans and mapper.

Resuming: ``DIR/rows.jsonl`` records every finished cell and dead-reckoning run (appended as each
one completes); a cell whose key (resolved config hash, data fingerprint, seeds) has an ``ok``
record is not run again. Ctrl-C cancels what is pending and keeps what is done.

One code path for both kinds of cluster: a ``LocalCluster`` (one single-threaded worker process
per core) or the user's scheduler address; tasks go through ``client.submit`` + ``as_completed``.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pfslam import config as cfgmod
from pfslam.errors import ConfigError, DataError, PfslamError, RunInterrupted
from pfslam.registry import format_validation_error
from pfslam.sweep_worker import check_data, run_cell, run_dead_reckoning

#: the parameters that make a motion model exact dead reckoning (every noise term zero)
NOISELESS: dict[str, dict[str, float]] = {
    "odometry": {f"alpha{i}": 0.0 for i in range(1, 5)},
    "diffdrive-fog": dict.fromkeys(("sigma_v", "sigma_w", "alpha_v", "alpha_w", "scale_sigma",
                                    "scale_walk", "gyro_bias_sigma", "gyro_bias_walk"), 0.0),
}
ROWS = "rows.jsonl"  # every finished cell / dead-reckoning record, appended: the resume source
NOT_HASHED = ("output", "checkpoint")  # where a run writes does not change what it computes


# --------------------------------------------------------------------------- the spec


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Corruption(_Strict):
    """The odometry corruption protocol (pfslam.plugins.datasets.odometry_noise) per seed."""

    seeds: list[int | None] = Field([0], min_length=1,
                                    description="corruption seeds; null: the odometry as loaded")
    params: dict[str, Any] = Field(default_factory=dict,
                                   description="the protocol's parameters other than seed")


class DatasetEntry(_Strict):
    label: str | None = Field(None, description="name in tables and plots (default: from the data)")
    path: str | None = Field(None, description="data recognised by a dataset plugin, as `pfslam "
                             "run --data` does; relative to the spec's folder")
    dataset: cfgmod.ComponentSpec | None = Field(None, description="an explicit dataset component; "
                                                 "a list value in its params expands to a grid")
    params: dict[str, Any] = Field(default_factory=dict,
                                   description="with path: dataset params laid over the detected ones")
    configs: list[str] | None = Field(None, min_length=1,
                                      description="this data set's configs instead of the spec's")
    set: dict[str, Any] = Field(default_factory=dict, description="overrides for this data set only")
    corruption: Corruption | bool | None = Field(
        None, description="null: the spec's; false: none; true: the protocol's defaults, seed 0")

    @model_validator(mode="after")
    def _one_source(self) -> "DatasetEntry":
        if (self.path is None) == (self.dataset is None):
            raise ValueError("give exactly one of path (data a plugin recognises) or dataset "
                             "({name, params})")
        if self.params and self.path is None:
            raise ValueError("params goes with path; with dataset, put them in dataset.params")
        return self


class Spec(_Strict):
    name: str | None = Field(None, description="the sweep's name (default: the spec file's stem)")
    configs: list[str] | None = Field(None, min_length=1, description="config names or paths")
    datasets: list[DatasetEntry] = Field(min_length=1)
    set: dict[str, Any] = Field(default_factory=dict, description="KEY.PATH: value; a list is a grid")
    seeds: list[int] = Field([0], min_length=1, description="filter seeds (the config's seed)")
    corruption: Corruption | None = Field(None, description="odometry corruption for every data "
                                          "set that takes it (null: none)")
    metric: Literal["ate_rmse", "ate_aligned_rmse"] = Field(
        "ate_aligned_rmse", description="the ATE that the summary table and plots show")
    dead_reckoning: bool = Field(True, description="also run dead reckoning on each input")
    numba_threads: int = Field(1, ge=1, description="numba threads per cell")


def load_spec(path: str | Path) -> tuple[Spec, str]:
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: no such sweep spec")
    data = cfgmod.read_yaml(p)
    try:
        spec = Spec.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "", str(p)).replace(": Value error, ", ": ")) from None
    missing = [i for i, d in enumerate(spec.datasets) if d.configs is None]
    if spec.configs is None and missing:
        raise ConfigError(f"{p}: configs: required unless every data set lists its own configs "
                          f"(datasets.{missing[0]} does not)")
    return spec, str(p)


# --------------------------------------------------------------------------- cells


@dataclass
class Cell:
    key: str
    params: dict[str, Any]  # the row's parameter columns
    config: dict[str, Any]  # the resolved RunConfig, as JSON data
    source: str
    dr_key: str | None = None


@dataclass
class Plan:
    cells: list[Cell]
    dead_reckoning: dict[str, dict[str, Any]] = field(default_factory=dict)  # key -> config


def grid(values: dict[str, Any], where: str) -> list[dict[str, Any]]:
    """``{a: [1, 2], b: 3}`` -> ``[{a: 1, b: 3}, {a: 2, b: 3}]`` (a list value is a grid axis)."""
    for k, v in values.items():
        if isinstance(v, list) and not v:
            raise ConfigError(f"{where}.{k}: an empty list expands to no cells")
    axes = [v if isinstance(v, list) else [v] for v in values.values()]
    return [dict(zip(values, combo)) for combo in itertools.product(*axes)]


def _put(data: dict[str, Any], dotted: str, value: Any, where: str) -> None:
    parts = dotted.split(".")
    if not all(parts):
        raise ConfigError(f"{where}: {dotted!r}: empty key path")
    cfgmod.set_path(data, parts, copy.deepcopy(value), where)


def digest(obj: Any, n: int = 16) -> str:
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def config_hash(cfg: dict[str, Any], fingerprinted: bool) -> str:
    """Hash of a resolved config without where it writes; with a data fingerprint the data path
    is left out too (the content identifies the data, wherever it sits)."""
    d = {k: v for k, v in cfg.items() if k not in NOT_HASHED}
    if fingerprinted:
        d["dataset"] = {**d["dataset"], "params": {k: v for k, v in d["dataset"]["params"].items()
                                                   if k != "path"}}
    return digest(d)


def _label(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def _scalar(value: Any) -> Any:
    return value if value is None or isinstance(value, (bool, int, float, str)) else _label(value)


def data_paths(spec: Spec, base: Path) -> list[str]:
    """Every data path the spec names (entries' ``path`` and explicit datasets' ``params.path``),
    absolute: the workers check and fingerprint these before any cell runs."""
    out: list[str] = []
    for d in spec.datasets:
        raw = [d.path] if d.path is not None else (d.dataset.params.get("path") if d.dataset else None)
        for p in (raw if isinstance(raw, list) else [raw]):
            if isinstance(p, str) and p:
                ap = _abspath(p, base)
                if ap not in out:
                    out.append(ap)
    return out


def _abspath(p: str, base: Path) -> str:
    q = Path(os.path.expandvars(p)).expanduser()
    return os.path.abspath(q if q.is_absolute() else base / q)


def find_spec_config(name: str, base: Path) -> Path:
    """A spec's config: a path relative to the spec's folder ``base``, or a shipped config."""
    local = base / name
    return local if local.is_file() else cfgmod.find_config(name)


def plan(spec: Spec, source: str, registry, data: dict[str, dict[str, Any]]) -> Plan:
    """Every cell of ``spec`` with its resolved config, key and dead-reckoning key.

    ``data``: path -> ``{"fingerprint", "detected"}`` from the workers' data check.
    """
    base = Path(source).resolve().parent
    cells: list[Cell] = []
    out = Plan(cells)
    bases: dict[str, tuple[dict[str, Any], str]] = {}
    for i, entry in enumerate(spec.datasets):
        where = f"{source}: datasets.{i}"
        if entry.path is not None:
            path = _abspath(entry.path, base)
            detected = data[path]["detected"]
            if detected is None:
                names = ", ".join(registry.names("dataset"))
                raise ConfigError(f"{where}.path: {path}: no dataset plugin recognizes this path "
                                  f"(installed: {names})")
            detected = {k: v for k, v in detected.items() if k != "config"}
            ds_name, ds_params = detected["name"], {**detected.get("params", {}), **entry.params}
            label = entry.label or Path(path).name.split(".")[0]
        else:
            ds_name, ds_params = entry.dataset.name, dict(entry.dataset.params)
            label = entry.label or "-".join([ds_name] + [_label(v) for k, v in ds_params.items()
                                                         if k not in ("seed", "path")
                                                         and not isinstance(v, list)])
        corr = spec.corruption if entry.corruption is None else entry.corruption
        corr = Corruption() if corr is True else (None if corr is False else corr)
        set_values = {**spec.set, **entry.set}
        for dcombo in grid(ds_params, f"{where}.dataset.params"):
            expanded = {k: v for k, v in dcombo.items() if isinstance(ds_params[k], list)}
            dlabel = label + "".join(f"-{_label(v)}" for k, v in expanded.items()
                                     if k not in ("seed", "path"))
            if "path" in dcombo and isinstance(dcombo["path"], str):
                dcombo["path"] = _abspath(dcombo["path"], base)
            fingerprint = data.get(dcombo.get("path"), {}).get("fingerprint", "params")
            for cname in entry.configs or spec.configs:
                if cname not in bases:
                    cpath = find_spec_config(cname, base)
                    bases[cname] = (cfgmod.read_config_data(cpath), str(cpath))
                cdata, csource = bases[cname]
                for scombo in grid(set_values, f"{source}: set"):
                    for cseed in (corr.seeds if corr is not None else [None]):
                        for seed in spec.seeds:
                            cfg = copy.deepcopy(cdata)
                            ds = {"name": ds_name, "params": copy.deepcopy(dcombo)}
                            if cseed is not None:
                                ds["params"]["odometry_noise"] = {**corr.params, "seed": cseed}
                            cfg["dataset"] = ds
                            desc = (f"{where} ({dlabel}) x config {cname}"
                                    + "".join(f", set.{k}={_label(v)}" for k, v in scombo.items())
                                    + (f", corruption seed {cseed}" if cseed is not None else ""))
                            for k, v in scombo.items():
                                _put(cfg, k, v, f"{source}: set.{k}")
                            cfg["seed"] = seed
                            try:
                                rc = cfgmod.resolve(cfgmod.validate_structure(cfg, csource),
                                                    registry, csource)
                            except ConfigError as e:
                                raise ConfigError(f"{desc}: {e}".replace("\n", "; ")) from None
                            resolved = rc.model_dump(mode="json")
                            chash = config_hash(resolved, fingerprint != "params")
                            key = digest([chash, fingerprint, seed, cseed])
                            params = {"key": key, "config": Path(cname).stem,
                                      "set": ", ".join(f"{k}={_label(v)}" for k, v in scombo.items()
                                                       if isinstance(set_values[k], list)),
                                      "dataset": dlabel, "seed": seed, "corruption_seed": cseed,
                                      **{f"set.{k}": _scalar(v) for k, v in scombo.items()},
                                      **{f"data.{k}": _scalar(v) for k, v in expanded.items()},
                                      "config_hash": chash, "data_fingerprint": fingerprint}
                            cell = Cell(key, params, resolved, csource)
                            if spec.dead_reckoning:
                                cell.dr_key = _dead_reckoning(out, resolved, fingerprint, registry,
                                                              csource)
                            cells.append(cell)
    keys = [c.key for c in cells]
    if len(set(keys)) != len(keys):
        dup = next(c for c in cells if keys.count(c.key) > 1)
        raise ConfigError(f"{source}: two cells resolve to the same run ({dup.params['dataset']}, "
                          f"config {dup.params['config']}, seed {dup.params['seed']}): the spec "
                          "lists a config, data set or value twice")
    return out


def _dead_reckoning(out: Plan, resolved: dict[str, Any], fingerprint: str, registry,
                    source: str) -> str | None:
    """The dead-reckoning config of a cell (one per distinct input), or None when the motion
    model's noise terms are unknown here."""
    off = NOISELESS.get(resolved["motion"]["name"])
    if off is None:
        return None
    dr = copy.deepcopy(resolved)
    dr.update(particles=1, seed=0, update_every=1, map_pose="best",
              observation={"name": "none", "params": {}}, resampler={"name": "none", "params": {}},
              loop_closure={"name": "none", "params": {}})
    dr["motion"]["params"].update(off)
    dr["output"]["map_png"] = False
    dr = cfgmod.resolve(cfgmod.validate_structure(dr, source), registry, source).model_dump(mode="json")
    key = digest([config_hash(dr, fingerprint != "params"), fingerprint])
    out.dead_reckoning.setdefault(key, dr)
    return key


# --------------------------------------------------------------------------- records


def read_records(out: Path) -> dict[str, dict[str, Any]]:
    """The last record of every key in ``DIR/rows.jsonl`` (a torn last line is ignored)."""
    recs: dict[str, dict[str, Any]] = {}
    try:
        lines = (out / ROWS).read_text().splitlines()
    except FileNotFoundError:
        return recs
    for line in lines:
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if isinstance(r, dict) and "key" in r:
            recs[r["key"]] = r
    return recs


def append_record(out: Path, rec: dict[str, Any]) -> None:
    with open(out / ROWS, "a") as f:
        f.write(json.dumps(rec, default=str) + "\n")
        f.flush()
        os.fsync(f.fileno())


DR_COLUMNS = {"ate_rmse": "dr_ate_rmse", "ate_aligned_rmse": "dr_ate_aligned_rmse",
              "map_precision": "dr_map_precision", "map_recall": "dr_map_recall"}


def table_rows(p: Plan, recs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell of the plan: its parameters, its record (or ``pending``), and the
    dead-reckoning columns of its input."""
    rows = []
    for c in p.cells:
        rec = recs.get(c.key, {"status": "pending"})
        row = {**c.params, **{k: v for k, v in rec.items() if k not in c.params and k != "kind"}}
        dr = recs.get(c.dr_key) if c.dr_key else None
        row["dr_key"] = c.dr_key  # its run directory: DIR/dead_reckoning/<dr_key>/
        for k, col in DR_COLUMNS.items():
            row[col] = dr.get(k) if dr and dr.get("status") == "ok" else None
        rows.append(row)
    return rows


# --------------------------------------------------------------------------- the cluster


def open_client(scheduler: str | None = None, workers: int | None = None, timeout: float = 60.0):
    """``(client, cluster)``: the user's scheduler (waiting for ``workers`` of them if given), or
    a LocalCluster of ``workers`` (default: one per core) single-threaded worker processes."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=timeout)
        except OSError as e:
            raise PfslamError(f"--scheduler {scheduler}: cannot connect: {e}") from None
        try:
            client.wait_for_workers(workers or 1, timeout=timeout)
        except TimeoutError:
            client.close()
            raise PfslamError(f"--scheduler {scheduler}: fewer than {workers or 1} workers connected "
                              f"within {timeout:.0f} s") from None
        return client, None
    n = workers or os.cpu_count() or 1
    env = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, env=env)
    return Client(cluster), cluster


def check_workers(client, paths: list[str], out: Path,
                  numba_threads: int = 1) -> dict[str, dict[str, Any]]:
    """Every data path readable, the same content, and ``out`` writable on every worker (which
    also gets its numba thread count there, before pfslam's kernels load)."""
    answers = client.run(check_data, paths, str(out), numba_threads)
    data: dict[str, dict[str, Any]] = {}
    for worker, ans in sorted(answers.items()):
        if ans["out_error"]:
            raise DataError(out, f"not writable on worker {worker}: {ans['out_error']} (the output "
                                 "directory must be writable at this path on every worker)")
        for p, info in ans["paths"].items():
            if info["error"]:
                raise DataError(p, f"not readable on worker {worker}: {info['error']} (data paths "
                                   "must be readable at the same path on every worker)")
            seen = data.setdefault(p, info)
            if seen["fingerprint"] != info["fingerprint"]:
                raise DataError(p, f"differs between workers ({seen['fingerprint']} vs "
                                   f"{info['fingerprint']} on {worker})")
    return data


@dataclass
class SweepResult:
    out: Path
    rows: list[dict[str, Any]]
    ran: int  # cells run by this call (the others were complete already)
    skipped: int
    interrupted: bool = False
    wall_s: float = 0.0
    metric: str = "ate_aligned_rmse"


def run_sweep(spec_path: str | Path, out: str | Path | None = None, *, scheduler: str | None = None,
              workers: int | None = None, client=None, progress: bool = True,
              report: bool = True) -> SweepResult:
    """Run every cell of the spec not yet complete in ``out``; write the table (and with
    ``report`` the plots). ``client``: an open dask Client to use (else one is opened)."""
    from dask.distributed import as_completed

    from pfslam import sweep_report as rep
    from pfslam.manager import load_plugins

    t0 = time.perf_counter()
    spec, source = load_spec(spec_path)
    out = Path(out) if out is not None else Path("runs") / f"sweep-{spec.name or Path(source).stem}"
    out = Path(os.path.abspath(out))
    out.mkdir(parents=True, exist_ok=True)
    registry = load_plugins().registry
    own = None
    if client is None:
        client, own = open_client(scheduler, workers)
    try:
        data = check_workers(client, data_paths(spec, Path(source).resolve().parent), out,
                             spec.numba_threads)
        p = plan(spec, source, registry, data)
        recs = read_records(out)
        done = {k for k, r in recs.items() if r.get("status") == "ok"}
        cells = [c for c in p.cells if c.key not in done]
        drs = {k: v for k, v in p.dead_reckoning.items() if k not in done
               and any(c.dr_key == k for c in p.cells)}
        topic = f"pfslam-sweep-{uuid.uuid4().hex[:8]}"
        bar = rep.SweepProgress(len(cells), len(drs), enabled=progress)
        try:
            client.subscribe_topic(topic, lambda ev: bar.started(ev[1]["key"]))
        except Exception:  # an older scheduler without topics: no running count
            pass
        common = {"topic": topic, "numba_threads": spec.numba_threads}
        futures = {}
        for k, cfg in drs.items():
            payload = {**common, "key": k, "config": cfg, "source": source,
                       "run_dir": str(out / "dead_reckoning" / k)}
            futures[client.submit(run_dead_reckoning, payload, key=f"pfslam-dr-{topic}-{k}",
                                  priority=10, pure=False)] = ("dead_reckoning", k)
        for c in cells:
            payload = {**common, "key": c.key, "config": c.config, "source": c.source,
                       "run_dir": str(out / "cells" / c.key)}
            futures[client.submit(run_cell, payload, key=f"pfslam-cell-{topic}-{c.key}",
                                  pure=False)] = ("cell", c.key)
        interrupted = False
        last_write = 0.0
        bar.start()
        try:
            for fut in as_completed(futures):
                kind, key = futures[fut]
                try:
                    rec = fut.result()
                except Exception as e:  # the task never returned (a worker died, ...)
                    rec = {"status": "failed", "error": f"{type(e).__name__}: {e}"}
                rec = {**rec, "key": key, "kind": kind}
                recs[key] = rec
                append_record(out, rec)
                bar.finished(key, kind, rec["status"] == "ok")
                if time.perf_counter() - last_write > 2.0:
                    rep.write_tables(out, table_rows(p, recs))
                    last_write = time.perf_counter()
        except KeyboardInterrupt:
            interrupted = True
            client.cancel([f for f in futures if not f.done()], force=True)
        finally:
            bar.stop()
            rows = table_rows(p, recs)
            rep.write_tables(out, rows)
        result = SweepResult(out, rows, ran=len(cells), skipped=len(p.cells) - len(cells),
                             interrupted=interrupted, wall_s=time.perf_counter() - t0,
                             metric=spec.metric)
        if report and not interrupted:
            rep.write_plots(out, rows, spec.metric)
        if interrupted:
            ok = sum(r.get("status") == "ok" for r in rows)
            raise RunInterrupted(f"interrupted: {ok} of {len(rows)} cells complete in {out}; the "
                                 "same command resumes the rest")
        return result
    finally:
        if own is not None:
            client.close()
            own.close()
