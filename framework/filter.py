"""The filter: one step (predict / weight / resample / map) over one scan, and its state.

``Filter`` holds the particles, the components the config chose and the trajectory so far; it
does no I/O, so that a run can checkpoint it and a benchmark can drive it exactly as a run does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pfslam import config as cfgmod
from pfslam.components import CHECKPOINTED, ROLE_NAMES, Component, overrides
from pfslam.errors import PfslamError, PluginError
from pfslam.geometry import ScanProjector
from pfslam.health import HealthLog
from pfslam.manager import Plugins
from pfslam.se2 import weighted_mean_pose
from pfslam.types import Calibration, ParticleSet, Sequence, StepInfo, Trajectory

STAGES = ("predict", "project", "correlate", "resample", "map", "bookkeeping")


@dataclass
class Components:
    """The components of the roles a run's filter uses, built from the config."""

    dataset: Component
    motion: Component
    observation: Component
    resampler: Component
    mapper: Component
    loop_closure: Component


#: the roles a run builds (stereo and texture are built by the texture pass)
RUN_ROLES: tuple[str, ...] = tuple(f.name for f in fields(Components))


def component_rngs(seed: int) -> dict[str, np.random.Generator]:
    """One independent generator per role, derived from the run's seed in the order of the roles
    table (stable across versions: a new role goes last)."""
    children = np.random.SeedSequence(seed).spawn(len(ROLE_NAMES))
    return {role: np.random.default_rng(s) for role, s in zip(ROLE_NAMES, children)}


def build_components(cfg: cfgmod.RunConfig, plugins: Plugins, source: str,
                     roles: tuple[str, ...] = RUN_ROLES) -> dict[str, Any]:
    """Each of ``roles`` built from its config block with its own generator."""
    rngs = component_rngs(cfg.seed)
    return {role: plugins.registry.build(role, cfg.component(role), rngs[role],
                                         key=f"{role}.params", source=source)
            for role in roles}


def scan_projector(cfg: cfgmod.RunConfig, calibration: Calibration) -> ScanProjector:
    """The scan filter of ``cfg.scan`` for a sequence's calibration (what the filter loop uses)."""
    s = cfg.scan
    return ScanProjector(calibration, min_range=s.min_range, max_range=s.max_range,
                         z_min=s.z_min, z_max=s.z_max, free_range=s.free_range,
                         beam_stride=s.beam_stride, observe_margin=s.observe_margin,
                         edge_jump=s.edge_jump)


def scans_to_run(cfg: cfgmod.RunConfig, seq: Sequence) -> int:
    """How many of ``seq``'s scans a run of ``cfg`` processes (``max_scans`` caps them)."""
    n = len(seq.lidar.t)
    return n if cfg.max_scans is None else min(n, cfg.max_scans)


def plugin_of(obj: Any) -> str:
    return getattr(obj, "_pfslam_plugin", type(obj).__module__)


def _check_finite(arr: np.ndarray, what: str, component: Any, role: str, k: int) -> None:
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise PluginError(
            f"{role} {getattr(component, 'name', '?')!r} (plugin {plugin_of(component)!r}) produced "
            f"{bad} non-finite {what} at scan {k}"
        )


def _initial_pose(seq: Sequence, t0: int) -> np.ndarray:
    ref = seq.reference
    if ref is not None and len(ref) > 0:
        return ref.interpolate(np.array([t0]))[0]
    return np.zeros(3)


class Filter:
    """The state of one run and its step; separate from I/O so it can be checkpointed."""

    def __init__(self, cfg: cfgmod.RunConfig, comps: Components, seq: Sequence):
        self.cfg = cfg
        self.c = comps
        self.seq = seq
        lidar = seq.lidar
        n = scans_to_run(cfg, seq)
        if n == 0:
            raise PfslamError(f"{seq.name}: the data set has no lidar scans")
        self.n = n
        self.times = np.ascontiguousarray(lidar.t[:n])
        self.project = scan_projector(cfg, seq.calibration)
        comps.motion.bind(seq, self.times)
        self.particles = ParticleSet.at(_initial_pose(seq, int(self.times[0])), cfg.particles)
        self.traj = np.zeros((n, 3))
        self.k = 0  # next scan to process
        self.stage_s = dict.fromkeys(STAGES, 0.0)
        self.resamples = 0
        self.updates = 0
        self.neff_sum = 0.0
        self.health = HealthLog(n)  # per-scan N_eff, match quality and information, spread (pfslam.health)
        self.last_step_s = 0.0
        self.mid_step = False  # True while step() runs: the state is then not one of a scan boundary
        # a model that declares it does not weigh (the `none` model of dead reckoning) is skipped
        self.weighs = bool(comps.observation.weights_particles)
        # the poses before the update are kept only for a motion model that learns from them
        self.follows = overrides(comps.motion, "corrected")
        # a mapper with a map per particle: each particle is weighted against its own map
        self.per_particle = bool(comps.mapper.per_particle)
        if self.per_particle and self.weighs and not overrides(comps.observation, "update_per_particle"):
            raise PluginError(
                f"observation {comps.observation.name!r} (plugin {plugin_of(comps.observation)!r}) "
                f"cannot score per-particle maps, which mapper {comps.mapper.name!r} keeps: it "
                "does not implement update_per_particle (the correlation model does)")

    # ------------------------------------------------------------------ one scan
    def step(self) -> StepInfo:
        k = self.k
        c = self.c
        p = self.particles
        self.mid_step = True
        t0 = time.perf_counter()
        if k > 0:
            c.motion.predict(p.poses, k)
            _check_finite(p.poses, "poses", c.motion, "motion", k)
        t1 = time.perf_counter()
        scan = self.project(int(self.times[k]), self.seq.lidar.ranges[k])
        t2 = time.perf_counter()
        resampled = False
        matched = False
        obs_scan = scan.for_observation() if self.weighs else scan
        if self.weighs and k % self.cfg.update_every == 0 and obs_scan.points.shape[0] > 0:
            if self.per_particle:
                if k > 0:  # the maps are empty before the first scan is integrated
                    self._observe(k, lambda: c.observation.update_per_particle(
                        p.poses, p.log_weights, obs_scan, c.mapper.view_of))
                    matched = True
            elif not (view := c.mapper.view()).empty:
                self._observe(k, lambda: c.observation.update(p.poses, p.log_weights, obs_scan, view))
                matched = True
        t3 = time.perf_counter()
        w = p.weights()
        neff = float(1.0 / np.dot(w, w))
        self.neff_sum += neff
        # the pose that builds the map: the most likely particle (chosen before resampling
        # equalizes the weights) or the weighted mean of the particles
        best_i = int(np.argmax(w))
        if self.cfg.map_pose == "mean":
            best = weighted_mean_pose(p.poses, w)
        else:
            best = p.poses[best_i].copy()
        self.health.record(k, neff / len(p), c.observation.last_match_quality() if matched else None,
                           p.poses, w, best,
                           c.observation.last_match_information() if matched else None)
        if len(p) > 1 and c.resampler.should_resample(w):
            idx = np.asarray(c.resampler.indices(w))
            if idx.shape != (len(p),) or idx.dtype.kind not in "iu" or idx.min() < 0 or idx.max() >= len(p):
                raise PluginError(
                    f"resampler {c.resampler.name!r} (plugin {plugin_of(c.resampler)!r}) returned "
                    f"invalid indices at scan {k}: expected {len(p)} ints in [0, {len(p)})"
                )
            p.take(idx)
            # components that keep per-particle state (a motion model's calibration, the maps of
            # a per-particle mapper) follow
            c.motion.resampled(idx)
            c.observation.resampled(idx)
            c.mapper.resampled(idx)
            if self.per_particle:
                # the best particle's first copy (or the copy of the heaviest survivor)
                hits = np.flatnonzero(idx == best_i)
                best_i = int(hits[0]) if hits.size else int(np.argmax(w[idx]))
            resampled = True
            self.resamples += 1
        t4 = time.perf_counter()
        if self.per_particle:
            c.mapper.update_particles(p.poses, scan, best_i)
        else:
            c.mapper.update(best, scan)
        t5 = time.perf_counter()
        self.traj[k] = best
        self.k = k + 1
        self.mid_step = False
        self.last_step_s = t5 - t0
        st = self.stage_s
        st["predict"] += t1 - t0
        st["project"] += t2 - t1
        st["correlate"] += t3 - t2
        st["resample"] += t4 - t3
        st["map"] += t5 - t4
        return StepInfo(k=k, n_scans=self.n, t=int(self.times[k]), pose=best, neff=neff,
                        resampled=resampled)

    def _observe(self, k: int, update: Callable[[], None]) -> None:
        """The observation update ``update()`` (against the one map or each particle's own), its
        checks, the motion model's view of the corrections, and the weights normalized."""
        c, p = self.c, self.particles
        before = p.poses.copy() if self.follows else None
        update()
        _check_finite(p.log_weights, "log-weights", c.observation, "observation", k)
        _check_finite(p.poses, "poses", c.observation, "observation", k)
        if before is not None:
            c.motion.corrected(before, p.poses)
        p.normalize()
        self.updates += 1

    def trajectory(self) -> Trajectory:
        """The run's trajectory: the online estimate, or with a per-particle mapper the best
        particle's whole path from its ancestry."""
        if self.per_particle:
            path = np.asarray(self.c.mapper.particle_path(), dtype=np.float64)
            if path.shape != (self.k, 3):
                raise PluginError(f"mapper {self.c.mapper.name!r}: particle_path() has shape "
                                  f"{path.shape}, expected ({self.k}, 3)")
            return Trajectory(t=self.times[: self.k].copy(), poses=path.copy())
        return self.online_trajectory()

    def online_trajectory(self) -> Trajectory:
        """The pose estimated at each scan as it was processed (best or mean particle)."""
        return Trajectory(t=self.times[: self.k].copy(), poses=self.traj[: self.k].copy())

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        comps = {role: getattr(self.c, role) for role in CHECKPOINTED}
        rngs = {role: comp.rng.bit_generator.state for role, comp in comps.items()}
        return {
            "version": 1,
            "k": self.k,
            "poses": self.particles.poses,
            "log_weights": self.particles.log_weights,
            "traj": self.traj[: self.k],
            "rngs": rngs,
            "components": {role: comp.state_dict() for role, comp in comps.items()},
            "counters": {"resamples": self.resamples, "updates": self.updates,
                         "neff_sum": self.neff_sum, "stage_s": dict(self.stage_s)},
            "health": self.health.state(self.k),
        }

    def restore(self, st: dict[str, Any]) -> None:
        self.k = int(st["k"])
        self.particles = ParticleSet(np.array(st["poses"]), np.array(st["log_weights"]))
        self.traj[: self.k] = st["traj"]
        for role, s in st["rngs"].items():
            getattr(self.c, role).rng.bit_generator.state = s
        for role, s in st["components"].items():
            getattr(self.c, role).load_state_dict(s)
        cnt = st["counters"]
        self.resamples, self.updates, self.neff_sum = cnt["resamples"], cnt["updates"], cnt["neff_sum"]
        self.stage_s.update(cnt["stage_s"])
        self.health.restore(st.get("health"))  # absent in a checkpoint written before it was kept
