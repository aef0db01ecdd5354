"""The ``sim`` dataset component: its parameters, the generation cache and the reader of a
simulator output (the KAIST layout plus ``ground_truth/``); see the package docstring."""

from __future__ import annotations

import json
import os
import time
from enum import Enum
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, ValidationError

from pfslam.components import Component, Params as ComponentParams
from pfslam.errors import ConfigError, DataError
from pfslam.plugins.datasets.sim.sensors import PROFILES, NoiseTerms
from pfslam.types import GroundTruth, Sequence

CACHE_ENV = "PFSLAM_CACHE_DIR"
GEN_FIELDS = ("preset", "seed", "noise", "noise_terms", "stereo_rate_hz", "raw_stereo",
              "duration_s", "truth_resolution", "texture_resolution", "world")


_NOISE_TERMS_HELP = (
    "override single noise terms (null = the profile's value; sources in "
    "pfslam.plugins.datasets.sim.sensors.NoiseTerms): " + "; ".join(
        f"{k} (kaist {PROFILES['kaist'].get(k, 0.0):g}, degraded {PROFILES['degraded'].get(k, 0.0):g}"
        + (f", consumer {PROFILES['consumer'][k]:g}" if k in PROFILES["consumer"] else "") + ")"
        for k in NoiseTerms.model_fields) + "; consumer draws its systematic terms per seed"
)


def default_cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser() / "sim"
    return Path("~/.cache/pfslam/sim").expanduser()


class SimDataset(Component):
    name: ClassVar[str] = "sim"
    summary: ClassVar[str] = (
        "simulated city drive in the KAIST layout with ground truth (presets tiny, city-loop, "
        "kaist-length)"
    )

    class Params(ComponentParams):
        preset: Literal["tiny", "city-loop", "kaist-length"] = Field(
            "city-loop", description="tiny: 10 s for tests; city-loop: ~3 min, ~1 km with a loop; "
            "kaist-length: ~19 min, ~116k lidar scans, no stereo (benchmarks)")
        seed: int = Field(0, ge=0, description="seed of the world, the route and every noise term")
        noise: Literal["kaist", "degraded", "consumer", "none"] = Field(
            "kaist", description="noise profile: kaist (navigation-grade FOG, calibrated wheels: "
            "~0.5 m/km dead-reckoning drift), degraded (MEMS gyro, 1 % wheel error and slip: "
            "metres per km), consumer (systematic errors drawn per seed: unequal wheel scales, "
            "wheel-base error, gyro bias and scale, slip bursts, lidar mounting error), none "
            "(ideal sensors)")
        world: Literal["grid", "varied"] = Field(
            "grid", description="grid: the preset's rectangular street grid; varied: a 4 x 3 grid "
            "made irregular per seed (a roundabout, a diagonal avenue, dead ends, a long street "
            "between an open field and a plain wall), driven as one loop through all of them "
            "(kaist-length: as many loops as its duration needs)")
        noise_terms: NoiseTerms = Field(
            default_factory=NoiseTerms, description=_NOISE_TERMS_HELP)
        stereo_rate_hz: float | None = Field(
            None, ge=0.0, le=20.0, description="stereo pairs per second; 0 = no stereo; default: "
            "the preset's (tiny 0.5, city-loop 0.5, kaist-length 0)")
        raw_stereo: bool = Field(
            False, description="render raw views (the real YAMLs' lens distortion and unrectified "
            "camera rotations) instead of rectified ones")
        duration_s: float | None = Field(
            None, gt=0.0, description="seconds of driving to simulate; default: the preset's")
        truth_resolution: float = Field(
            0.25, gt=0.0, le=5.0, description="cell size of the true occupancy grid (m)")
        texture_resolution: float = Field(
            0.2, ge=0.02, le=5.0, description="cell size of the true ground texture (m)")
        path: str | None = Field(
            None, description="load this existing simulator output (a directory with sim.json) "
            "instead of generating")
        cache_dir: str | None = Field(
            None, description="where generated drives are cached; default $PFSLAM_CACHE_DIR/sim "
            "or ~/.cache/pfslam/sim")

    def __init__(self, params: "SimDataset.Params", *, rng: np.random.Generator):
        # the simulator's randomness comes from params.seed only (cacheable, reproducible)
        super().__init__(params, rng=rng)

    def root(self, *, progress: bool | None = None) -> Path:
        """The directory holding the drive: ``path``, or the cache entry (generated if missing)."""
        p = self.params
        if p.path is not None:
            return Path(p.path).expanduser()
        cache = Path(p.cache_dir).expanduser() if p.cache_dir else default_cache_dir()
        return ensure_generated(gen_params_of(p), cache, progress=progress)

    def load(self) -> Sequence:
        return load_sim(self.root())


def gen_params_of(p: "SimDataset.Params"):
    from pfslam.plugins.datasets.sim.generate import GenParams

    d = p.model_dump()
    return GenParams(**{k: d[k] for k in GEN_FIELDS})


def ensure_generated(gp, cache: Path, *, progress: bool | None = None) -> Path:
    """The cache entry of ``gp`` under ``cache``, generated (atomically) unless present."""
    from pfslam.plugins.datasets.sim.generate import generate

    root = cache / f"{gp.preset}-seed{gp.seed}-{gp.cache_key()}"
    if (root / "sim.json").is_file():
        return root
    _say(f"simulating {gp.preset} (seed {gp.seed}, noise {gp.noise}) into {root} ...", progress)
    t0 = time.perf_counter()
    try:
        generate(root, gp, progress=progress)
    except (FileExistsError, OSError):
        if (root / "sim.json").is_file():  # another process generated it meanwhile
            return root
        raise
    except ValueError as e:
        raise ConfigError(f"dataset.params: {e}") from None
    _say(f"simulated {gp.preset} in {time.perf_counter() - t0:.1f} s", progress)
    return root


def _say(msg: str, progress: bool | None) -> None:
    import sys

    if progress or (progress is None and sys.stderr.isatty()):
        from rich.console import Console

        Console(stderr=True).print(msg)


def read_meta(root: Path) -> dict[str, Any]:
    path = Path(root) / "sim.json"
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(path, "missing: not a simulator output (pfslam simulate writes sim.json)") from None
    except (OSError, ValueError) as e:
        raise DataError(path, f"cannot read: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != "pfslam-sim":
        raise DataError(path, "not a pfslam simulator sim.json (format != 'pfslam-sim')")
    return meta


def load_sim(root: Path) -> Sequence:
    """Read a simulator output: the KAIST layout plus ground truth."""
    from pfslam.plugins.datasets.kaist.layout import load_layout
    from pfslam.plugins.datasets.sim.generate import read_geometry, read_trajectory_csv

    root = Path(root)
    meta = read_meta(root)
    seq = load_layout(root)
    gt = root / "ground_truth"
    truth_traj = read_trajectory_csv(gt / "trajectory.csv")

    def npy(name: str) -> np.ndarray:
        try:
            return np.load(gt / name, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise DataError(gt / name, f"cannot read: {e}") from None

    occ = npy("occupancy.npy")
    occ_geo = read_geometry(gt / "occupancy.json")
    tex = npy("texture.npy")
    tex_geo = read_geometry(gt / "texture.json")
    vis = npy("visible.npy")
    if occ.shape != occ_geo.shape:
        raise DataError(gt / "occupancy.npy", f"shape {occ.shape} != occupancy.json's {occ_geo.shape}")
    if tex.shape != (3, *tex_geo.shape) or vis.shape != tex_geo.shape:
        raise DataError(gt / "texture.npy", f"shape {tex.shape} does not match texture.json's {tex_geo.shape}")
    seq.name = f"sim-{meta.get('preset', '?')}-seed{meta.get('seed', '?')}-{meta.get('params', {}).get('noise', '?')}"
    if meta.get("params", {}).get("world", "grid") != "grid":
        seq.name += f"-{meta['params']['world']}"
    seq.reference = truth_traj
    seq.reference_kind = "ground-truth"
    seq.truth = GroundTruth(occupancy=occ.astype(bool), occupancy_geometry=occ_geo, texture=tex,
                            texture_geometry=tex_geo, drivable=vis.astype(bool))
    seq.source = root
    return seq


class PresetName(str, Enum):
    tiny = "tiny"
    city_loop = "city-loop"
    kaist_length = "kaist-length"


class NoiseName(str, Enum):
    kaist = "kaist"
    degraded = "degraded"
    consumer = "consumer"
    none = "none"


def simulate_params(preset: str, seed: int, noise: str, overrides: list[str]) -> "SimDataset.Params":
    """Validated params of ``pfslam simulate`` (``--set KEY=VALUE`` relative to the dataset params)."""
    from pfslam.config import apply_overrides
    from pfslam.registry import format_validation_error

    data: dict[str, Any] = {"preset": preset, "seed": seed, "noise": noise}
    data = apply_overrides(data, list(overrides))
    for k in ("path", "cache_dir"):
        if k in data:
            raise ConfigError(f"--set {k}: not a generation parameter of `pfslam simulate`")
    try:
        return SimDataset.Params.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "")) from None
