"""Time ``pfslam.filter.Filter`` per stage on a config's data, exactly as ``pfslam.runner.run``
drives it.

A :class:`Case` is a config resolved against the plugins with its data set loaded once; each
timed run builds fresh components through ``pfslam.filter.build_components`` (from the config's
seed: every repeat computes the same thing), a ``Filter`` with the requested particle count and
scan budget, and loops ``step()`` + the ``pfslam_step_end`` hook as the runner does, charging the
hook and the loop to ``bookkeeping``. The stage times are the filter's own ``stage_s``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pfslam import config as cfgmod
from pfslam.filter import STAGES, Components, Filter, build_components
from pfslam.manager import Plugins, load_plugins
from pfslam.types import Sequence

ROLES = ("motion", "observation", "resampler", "mapper", "loop_closure")


@dataclass
class Case:
    """A resolved config and its loaded data set (loaded once, shared by every timed run)."""

    cfg: cfgmod.RunConfig
    source: str
    plugins: Plugins
    dataset: Any
    seq: Sequence
    load_s: float

    @property
    def label(self) -> str:
        return f"{self.source.rsplit('/', 1)[-1]} on {self.seq.name}"


def load_case(config: str | None, overrides: list[str], plugins: Plugins | None = None) -> Case:
    """Load ``config`` (a name under configs/ or a path; None: the default) with ``--set``
    ``overrides``, resolve it as a run does, and load its data set."""
    plugins = plugins or load_plugins()
    cfg, source = cfgmod.load_config(config, overrides)
    cfg = cfgmod.resolve(cfg, plugins.registry, source)
    dataset = build_components(cfg, plugins, source, roles=("dataset",))["dataset"]
    t0 = time.perf_counter()
    seq = dataset.load()
    return Case(cfg, source, plugins, dataset, seq, time.perf_counter() - t0)


def make_filter(case: Case, particles: int, scans: int | None,
                observation_params: dict[str, Any] | None = None) -> Filter:
    """A fresh ``Filter`` for ``case`` with ``particles`` and at most ``scans`` scans, its
    components built from the config (``observation_params`` override the observation's)."""
    cfg = case.cfg.model_copy(deep=True)
    cfg.particles = particles
    cfg.max_scans = scans
    if observation_params:
        cfg.observation.params = {**cfg.observation.params, **observation_params}
    comps = build_components(cfg, case.plugins, case.source, roles=ROLES)
    return Filter(cfg, Components(dataset=case.dataset, **comps), case.seq)


def run_filter(filt: Filter, plugins: Plugins) -> float:
    """Step ``filt`` through its scans as the runner's loop does; returns the loop's seconds."""
    hook_step = plugins.hook.pfslam_step_end
    t0 = time.perf_counter()
    while filt.k < filt.n:
        tb = time.perf_counter()
        step = filt.step()
        hook_step(step=step)
        filt.stage_s["bookkeeping"] += time.perf_counter() - tb - filt.last_step_s
    return time.perf_counter() - t0


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return {"median_ms": float(np.median(v)), "min_ms": float(v.min()), "max_ms": float(v.max())}


def position_error(filt: Filter) -> float | None:
    """Largest distance (m) of the filter's trajectory from the data set's reference."""
    ref = filt.seq.reference
    if ref is None or len(ref) == 0 or filt.k == 0:
        return None
    traj = filt.trajectory()
    inside = (traj.t >= ref.t[0]) & (traj.t <= ref.t[-1])
    if not np.any(inside):
        return None
    truth = ref.interpolate(traj.t[inside])
    return float(np.max(np.hypot(*(traj.poses[inside, :2] - truth[:, :2]).T)))


def observation_stages(filt: Filter) -> dict[str, float]:
    """Seconds by sub-stage of the observation model, where it keeps them: the likelihood-field
    matcher's ``stage_s`` (whole-cell search, field refresh, refinement); else empty."""
    matcher = getattr(filt.c.observation, "matcher", None)
    return dict(getattr(matcher, "stage_s", None) or {})


def parallel_share(filt: Filter) -> float | None:
    """Fraction of the likelihood-field matcher's kernel calls that ran on all numba threads
    (its ``paths``, see ``parallel_auto``); None for other models."""
    paths = getattr(getattr(filt.c.observation, "matcher", None), "paths", None)
    if not paths:
        return None
    calls = [c for ch in paths.values() for c in (ch.calls[True], ch.calls[False])]
    total = sum(calls)
    return sum(ch.calls[True] for ch in paths.values()) / total if total else None


def time_filter(case: Case, particles: int, scans: int | None, repeat: int,
                observation_params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per-scan ms of each stage (median / min / max over ``repeat`` runs, after one discarded
    warm-up run), the total, the observation's sub-stages where it times them
    (:func:`observation_stages`), the share of its kernel calls on all threads
    (:func:`parallel_share`), and the run's largest position error from the reference."""
    per: dict[str, list[float]] = {s: [] for s in (*STAGES, "total")}
    sub: dict[str, list[float]] = {}
    errors: list[float] = []
    shares: list[float] = []
    filt = None
    for rep in range(repeat + 1):
        filt = make_filter(case, particles, scans, observation_params)
        run_filter(filt, case.plugins)
        if rep == 0:
            continue
        ms = {s: 1e3 * v / filt.k for s, v in filt.stage_s.items()}
        for s in STAGES:
            per[s].append(ms[s])
        per["total"].append(sum(ms[s] for s in STAGES))
        for name, v in observation_stages(filt).items():
            sub.setdefault(name, []).append(1e3 * v / filt.k)
        err = position_error(filt)
        if err is not None:
            errors.append(err)
        share = parallel_share(filt)
        if share is not None:
            shares.append(share)
    assert filt is not None
    out: dict[str, Any] = {s: _stats(v) for s, v in per.items()}
    out["observation_stages"] = {name: _stats(v) for name, v in sub.items()}
    out.update({"particles": particles, "scans": filt.k, "weight_updates": filt.updates,
                "resamples": filt.resamples,
                "max_position_error_m": float(np.median(errors)) if errors else None,
                "parallel_share": float(np.median(shares)) if shares else None})
    return out


def fit(ns: list[int], ms: list[float]) -> dict[str, Any]:
    """Least-squares line ``ms = intercept + slope * N``."""
    slope, icpt = np.polyfit(np.asarray(ns, float), np.asarray(ms, float), 1)
    return {"per_particle_us": 1e3 * float(slope), "intercept_ms": float(icpt),
            "range": [int(min(ns)), int(max(ns))]}
