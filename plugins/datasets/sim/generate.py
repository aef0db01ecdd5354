"""Generate a simulated drive: the KAIST / ECE276A layout plus ground truth, deterministically.

Output (``ROOT``)::

    sensor_data/encoder.csv, fog.csv, lidar.csv      as kaist.writer writes them
    stereo_images/stereo_left|stereo_right/<t>.png    8-bit Bayer BG, 1280x560 (if stereo is on)
    param/*.txt, *.yaml                               the real KAIST calibration (see calib)
    ground_truth/trajectory.tum, trajectory.csv       vehicle-frame origin (rear axle) at the
                                                      encoder stamps
    ground_truth/occupancy.npy (+ .json, .png)        bool, cells overlapping a solid footprint
    ground_truth/texture.npy (+ .json, .png)          (3, H, W) uint8 RGB top-down ground colour
    ground_truth/visible.npy                          bool on the texture grid: ground not covered
    sim.json                                          preset, seed, params, version, counts

Every file is a pure function of (preset, seed, params, simulator version): two runs with the
same inputs give byte-identical trees.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pfslam import results
from pfslam.guards import check_allocation
from pfslam.plugins.datasets.kaist.calib import write_calibration
from pfslam.plugins.datasets.kaist.stereo import write_stereo_pair
from pfslam.plugins.datasets.kaist.writer import write_encoder, write_fog, write_lidar
from pfslam.plugins.datasets.sim import calib as sim_calib
from pfslam.plugins.datasets.sim import paint as sim_paint
from pfslam.plugins.datasets.sim import route as sim_route
from pfslam.plugins.datasets.sim import sensors as sim_sensors
from pfslam.plugins.datasets.sim.render import Scene, StereoRenderer, lidar_ranges
from pfslam.plugins.datasets.sim.world import World, WorldSpec, build_world
from pfslam.se2 import wrap_angle
from pfslam.types import (
    EncoderStream,
    FogStream,
    GridGeometry,
    LidarStream,
    Trajectory,
)

# Changes when the output for some existing generation parameters changes (it is in the cache key
# and sim.json); a new parameter or profile leaves it, as the existing outputs keep their bytes.
SIM_VERSION = "2"
T0_NS = 1_544_582_648_000_000_000  # a KAIST-like epoch (the sample stereo pair is 1544582648.7 s)
ENCODER_PERIOD_NS = 10_000_000  # 100 Hz
FOG_PERIOD_NS = 1_000_000  # 1 kHz
LIDAR_PERIOD_NS = 10_000_000  # 100 Hz
LIDAR_OFFSET_NS = 3_100_000
FOG_OFFSET_NS = 400_000
STEREO_OFFSET_NS = 500_000_000
PNG_THREADS = 2


@dataclass(frozen=True)
class Preset:
    world: WorldSpec
    route: str  # "tiny", "loop" or "random"
    duration_s: float | None  # None: until the route ends (+ end dwell)
    stereo_rate_hz: float
    v_start: float
    start_dwell: float
    description: str


PRESETS: dict[str, Preset] = {
    "tiny": Preset(WorldSpec(2, 2, outer=30.0), "tiny", 10.0, 0.5, 6.0, 0.0,
                   "10 s, ~65 m with one left turn, 5 stereo pairs (unit tests)"),
    "city-loop": Preset(WorldSpec(4, 4), "loop", None, 0.5, 0.0, 1.0,
                        "~3 min, ~1 km around a ring of blocks and past the start again"),
    "kaist-length": Preset(WorldSpec(6, 6), "random", 1160.5, 0.0, 0.0, 2.0,
                           "~19 min, ~116k lidar scans of random city driving, no stereo"),
}


@dataclass
class GenParams:
    """What generation depends on (the cache key); see ``SimDataset.Params`` for documentation."""

    preset: str = "city-loop"
    seed: int = 0
    noise: str = "kaist"
    noise_terms: dict[str, Any] = field(default_factory=dict)
    stereo_rate_hz: float | None = None
    raw_stereo: bool = False
    duration_s: float | None = None
    truth_resolution: float = 0.25
    texture_resolution: float = 0.2
    world: str = "grid"

    def key_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        if d["world"] == "grid":  # the default world keeps the cache keys it had before the param
            del d["world"]
        d["noise_terms"] = {k: v for k, v in sorted(self.noise_terms.items()) if v is not None}
        return {"simulator_version": SIM_VERSION, **d}

    def cache_key(self) -> str:
        import hashlib

        text = json.dumps(self.key_dict(), sort_keys=True, default=float)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class Report:
    root: Path
    seconds: dict[str, float]
    counts: dict[str, int]
    sizes: dict[str, int]  # bytes per top-level part
    path_length_m: float
    duration_s: float

    @property
    def total_bytes(self) -> int:
        return int(sum(self.sizes.values()))


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x51A, int(stream)]))


# --------------------------------------------------------------------------- route


def make_motion(world: World, preset: Preset, seed: int, duration_s: float | None,
                layout: dict | None = None) -> sim_route.Motion:
    """The route of ``preset`` on ``world``; on a varied world (``layout`` given) the varied loop,
    driven once (tiny, city-loop) or as many times as the duration needs (kaist-length)."""
    rng = _rng(seed, 1)
    drive = sim_route.Driving()
    stops: list[tuple[int, float]] = []  # (waypoint index, dwell)
    if layout is not None:
        from pfslam.plugins.datasets.sim.varied import varied_route

        laps = 1
        if preset.route == "random":
            need = (duration_s or preset.duration_s or 600.0) * 10.0 + 500.0
            lap = float(np.sum(np.linalg.norm(np.diff(varied_route(world, layout, 1), axis=0), axis=1)))
            laps = int(np.ceil(need / lap))
        q = varied_route(world, layout, laps)
        stop_at_end = preset.route == "loop"
    elif preset.route == "tiny":
        nodes = [(0, 0), (1, 0), (1, 1)]
        q = sim_route.grid_route(world, nodes, start_mid=True, end_mid=True)
        stop_at_end = False
    elif preset.route == "loop":
        ring = [(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2), (3, 3), (2, 3), (1, 3), (0, 3),
                (0, 2), (0, 1), (0, 0), (1, 0), (2, 0)]
        q = sim_route.grid_route(world, ring, start_mid=True, end_mid=True)
        stops = [(5, 6.0), (8, 4.0)]
        stop_at_end = True
    elif preset.route == "random":
        need = (duration_s or preset.duration_s or 600.0) * 10.0 + 500.0
        nodes = sim_route.random_walk(len(world.xs), len(world.ys), need, world, rng)
        q = sim_route.grid_route(world, nodes, start_mid=True, end_mid=False)
        for i in range(1, len(nodes) - 1):
            a, b, c = np.array(nodes[i - 1]), np.array(nodes[i]), np.array(nodes[i + 1])
            if np.array_equal(b - a, c - b) and rng.random() < 0.15:
                stops.append((i, float(rng.uniform(4.0, 25.0))))
        stop_at_end = False
    else:  # pragma: no cover - validated by the Params Literal
        raise ValueError(preset.route)
    wp = sim_route.lane_waypoints(q)
    path = sim_route.build_path(wp, drive.r_left, drive.r_right)
    vmax = rng.uniform(7.5, 10.0, size=len(wp) - 1)
    stop_s = [(sim_route.stop_before(path, i), d) for i, d in stops]
    motion = sim_route.plan_motion(path, vmax, stop_s, drive, v_start=preset.v_start,
                                   stop_at_end=stop_at_end, end_dwell=3.0, duration=None)
    if preset.start_dwell > 0:  # stand still at the start
        motion.t_arr = motion.t_arr + preset.start_dwell
        motion.t_dep = motion.t_dep + preset.start_dwell
        motion.t_arr[0] = 0.0
    route_time = float(motion.t_dep[-1])
    want = duration_s if duration_s is not None else preset.duration_s
    if want is None:
        want = route_time
    if want > route_time + 1e-9:
        raise ValueError(f"duration_s={want:g} is longer than the preset's route ({route_time:.1f} s)")
    motion.duration = float(want)
    return motion


# --------------------------------------------------------------------------- the generator


class _Steps:
    """A rich progress display of the generation steps (silent unless stderr is a terminal)."""

    def __init__(self, enabled: bool | None):
        self.progress = None
        if enabled is None:
            import sys

            enabled = sys.stderr.isatty()
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                     MofNCompleteColumn(), TimeElapsedColumn(),
                                     console=Console(stderr=True), transient=True)
        self.task = None

    def __enter__(self):
        if self.progress is not None:
            self.progress.start()
        return self

    def __exit__(self, *exc):
        if self.progress is not None:
            self.progress.stop()

    def start(self, what: str, total: int) -> None:
        if self.progress is not None:
            if self.task is not None:
                self.progress.remove_task(self.task)
            self.task = self.progress.add_task(what, total=max(total, 1))

    def advance(self, n: int = 1) -> None:
        if self.progress is not None and self.task is not None:
            self.progress.advance(self.task, n)


def generate(out: Path, params: GenParams, *, progress: bool | None = None,
             log: Callable[[str], None] | None = None) -> Report:
    """Write the simulated drive into ``out`` (created; must not exist or be empty).

    The tree is built in a temporary sibling directory and renamed into place, so ``out`` is either
    complete or absent.
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: exists and is not empty")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        rep = _generate_into(tmp, params, progress=progress)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # mkdtemp made it private
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    rep.root = out
    return rep


def make_world(preset: Preset, p: GenParams) -> tuple[World, dict | None]:
    """The world of a drive and, for ``world: varied``, its layout (see ``varied``)."""
    if p.world == "grid":
        return build_world(preset.world, p.seed), None
    if p.world == "varied":
        from pfslam.plugins.datasets.sim.varied import build_varied_world

        return build_varied_world(p.seed)
    raise ValueError(f"world: {p.world!r} is not one of grid, varied")


def _check_truth_grids(world, p: GenParams) -> None:
    """Refuse truth grids past the memory limit before anything is simulated."""
    for key, res, per_cell in (("truth_resolution", p.truth_resolution, 3),  # occupancy, png, mask
                               ("texture_resolution", p.texture_resolution, 8)):  # RGB, work, mask
        rows, cols = world.grid_geometry(res).shape
        check_allocation(float(rows) * cols * per_cell, f"the simulator's true grid of {rows:,} x "
                         f"{cols:,} cells", f"dataset.params.{key}={res:g}")


def _generate_into(root: Path, p: GenParams, *, progress: bool | None) -> Report:
    preset = PRESETS[p.preset]
    noise = sim_sensors.resolve_noise(p.noise, sim_sensors.NoiseTerms(**p.noise_terms), p.seed)
    secs: dict[str, float] = {}
    t_start = time.perf_counter()
    with _Steps(progress) as steps:
        # ---------------------------------------------------------------- world + route
        steps.start("world", 1)
        world, layout = make_world(preset, p)
        _check_truth_grids(world, p)
        scene = Scene(world)
        motion = make_motion(world, preset, p.seed, p.duration_s, layout)
        dur = motion.duration
        steps.advance()
        secs["world"] = time.perf_counter() - t_start
        calib = sim_calib.kaist_calibration(rectified=not p.raw_stereo)
        enc_model = calib.encoder

        # ---------------------------------------------------------------- encoders + FOG
        t = time.perf_counter()
        steps.start("encoders + FOG", 2)
        jit = noise["stamp_jitter_us"]
        n_enc = int(np.floor(dur * 1e9 / ENCODER_PERIOD_NS)) + 1
        t_enc, s_enc = sim_sensors.stamps(T0_NS, 0, ENCODER_PERIOD_NS, n_enc, jit, _rng(p.seed, 2))
        # the wheels roll on the true (effective) wheel base; the calibration file keeps the nominal
        wheel_base = enc_model.wheel_base * (1.0 + sim_sensors.term(noise, "wheel_base_error"))
        left_m, right_m = motion.wheel_travel(s_enc, wheel_base)
        start_counts = tuple(int(v) for v in _rng(p.seed, 3).integers(0, 1 << 20, 2))
        ticks = sim_sensors.encoder_ticks(left_m, right_m, s_enc, noise, enc_model, _rng(p.seed, 4),
                                          start_counts, burst_rng=_rng(p.seed, 9))
        truth = Trajectory(t=t_enc, poses=motion.pose(s_enc))
        truth.poses[:, 2] = wrap_angle(truth.poses[:, 2])
        steps.advance()
        n_fog = int(np.floor((dur * 1e9 - FOG_OFFSET_NS) / FOG_PERIOD_NS)) + 1
        t_fog, s_fog = sim_sensors.stamps(T0_NS, FOG_OFFSET_NS, FOG_PERIOD_NS, n_fog, jit,
                                          _rng(p.seed, 5))
        s_prev = np.concatenate([[s_fog[0] - FOG_PERIOD_NS / 1e9], s_fog[:-1]])
        h_now = motion.heading(s_fog)
        h_prev = motion.heading(s_prev)
        delta = sim_sensors.fog_deltas(h_now, h_prev, s_fog - s_prev, noise, _rng(p.seed, 6))
        steps.advance()
        secs["encoders_fog"] = time.perf_counter() - t

        # ---------------------------------------------------------------- lidar
        t = time.perf_counter()
        n_lid = int(np.floor((dur * 1e9 - LIDAR_OFFSET_NS) / LIDAR_PERIOD_NS)) + 1
        t_lid, s_lid = sim_sensors.stamps(T0_NS, LIDAR_OFFSET_NS, LIDAR_PERIOD_NS, n_lid, jit,
                                          _rng(p.seed, 7))
        poses_lid = motion.pose(s_lid)
        batch = 2000
        steps.start("lidar", n_lid)
        true_r = np.empty((n_lid, calib.lidar.n_beams), dtype=np.float32)
        mount = sim_sensors.true_lidar_mount(calib.vehicle_from_lidar, noise)  # rays leave from here
        for a in range(0, n_lid, batch):
            true_r[a:a + batch] = lidar_ranges(scene, poses_lid[a:a + batch], mount,
                                               calib.lidar.angles, batch=batch)
            steps.advance(min(batch, n_lid - a))
        ranges = sim_sensors.lidar_measure(true_r, noise, calib.lidar.max_range, _rng(p.seed, 8))
        del true_r
        secs["lidar"] = time.perf_counter() - t

        # ---------------------------------------------------------------- write the layout
        t = time.perf_counter()
        steps.start("writing sensor_data", 4)
        write_calibration(root / "param", calib)
        sd = root / "sensor_data"
        sd.mkdir(parents=True, exist_ok=True)
        write_encoder(sd / "encoder.csv", EncoderStream(t=t_enc, ticks=ticks))
        steps.advance()
        write_fog(sd / "fog.csv", FogStream(t=t_fog, delta=delta))
        steps.advance()
        write_lidar(sd / "lidar.csv", LidarStream(t=t_lid, ranges=ranges))
        steps.advance()
        del ranges
        secs["write_sensor_data"] = time.perf_counter() - t

        # ---------------------------------------------------------------- stereo
        t = time.perf_counter()
        rate = preset.stereo_rate_hz if p.stereo_rate_hz is None else float(p.stereo_rate_hz)
        n_st = 0
        if rate > 0:
            period = int(round(1e9 / rate))
            n_st = max(0, int(np.floor((dur * 1e9 - STEREO_OFFSET_NS) / period)) + 1)
        if n_st > 0:
            t_st = T0_NS + STEREO_OFFSET_NS + period * np.arange(n_st, dtype=np.int64)
            poses_st = motion.pose((t_st - T0_NS) / 1e9)
            renderer = StereoRenderer(scene, calib.stereo)
            steps.start("stereo", n_st)
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(PNG_THREADS) as pool:
                pending = []
                for k in range(n_st):
                    bl, br = renderer.render_bayer(poses_st[k], p.seed * 100003 + k,
                                                   noise["image_noise_dn"])
                    pending.append(pool.submit(write_stereo_pair, root, int(t_st[k]), bl, br))
                    if len(pending) > 4:
                        pending.pop(0).result()
                    steps.advance()
                for f in pending:
                    f.result()
        secs["stereo"] = time.perf_counter() - t

        # ---------------------------------------------------------------- ground truth
        t = time.perf_counter()
        steps.start("ground truth", 3)
        gt = root / "ground_truth"
        gt.mkdir(parents=True, exist_ok=True)
        results.write_tum(gt / "trajectory.tum", truth)
        results.write_trajectory_csv(gt / "trajectory.csv", truth)
        occ_geo = world.grid_geometry(p.truth_resolution)
        occ = world.occupancy(occ_geo)
        results.save_npy(gt / "occupancy.npy", occ)
        results.write_json(gt / "occupancy.json", {
            **occ_geo.to_dict(), "frame": "world",
            "what": "true occupancy: cells that overlap the footprint of a solid (building, kiosk, "
                    "parked vehicle, pole, tree trunk or canopy; each one spans heights the lidar "
                    "sees, the canopies 2.2-7.3 m); "
                    "cell (row, col) covers x0 + col*res .. and y0 + row*res .., row 0 = lowest y"})
        results.save_png(gt / "occupancy.png", np.where(occ[::-1], 0, 255).astype(np.uint8))
        steps.advance()
        tex_geo = world.grid_geometry(p.texture_resolution)
        tex = sim_paint.ground_texture(tex_geo.x0, tex_geo.y0, tex_geo.resolution, tex_geo.shape[0],
                                       tex_geo.shape[1], world.xs, world.ys, world.block_mat,
                                       np.int64(world.seed))
        visible = ~world.footprint_centers(tex_geo)
        results.save_npy(gt / "texture.npy", tex)
        results.save_npy(gt / "visible.npy", visible)
        results.write_json(gt / "texture.json", {
            **tex_geo.to_dict(), "frame": "world", "channels": "RGB",
            "what": "true top-down ground colour (mean of each cell, lit as the cameras see the "
                    "ground); visible.npy marks the cells whose ground is not under a solid"})
        results.save_png(gt / "texture.png", np.transpose(tex, (1, 2, 0))[::-1])
        steps.advance()
        secs["ground_truth"] = time.perf_counter() - t

        counts = {"encoder": int(n_enc), "fog": int(n_fog), "lidar": int(n_lid), "stereo": int(n_st)}
        path_len = float(truth.path_length())
        meta = {
            "format": "pfslam-sim",
            "simulator_version": SIM_VERSION,
            "preset": p.preset,
            "seed": int(p.seed),
            "params": p.key_dict(),
            "noise": noise,
            "description": preset.description,
            "t0_ns": T0_NS,
            "duration_s": float(dur),
            "path_length_m": path_len,
            "counts": counts,
            "stereo": {"rate_hz": float(rate), "rectified": not p.raw_stereo, "bayer": "BG",
                       "width": sim_calib.IMAGE_WIDTH, "height": sim_calib.IMAGE_HEIGHT},
            "world": world.summary() if layout is None else {**world.summary(), "layout": layout},
            "frames": {
                "world": "x east, y north, z up; the route starts at (0, 0) heading east",
                "trajectory": "the vehicle frame origin (rear-axle centre), x forward, y left; "
                              "poses at the encoder time stamps",
            },
            "ground_truth": {
                "trajectory_tum": "ground_truth/trajectory.tum",
                "trajectory_csv": "ground_truth/trajectory.csv",
                "occupancy": "ground_truth/occupancy.npy",
                "occupancy_geometry": "ground_truth/occupancy.json",
                "texture": "ground_truth/texture.npy",
                "texture_geometry": "ground_truth/texture.json",
                "visible": "ground_truth/visible.npy",
            },
        }
        results.write_json(root / "sim.json", meta)
        steps.advance()
    secs["total"] = time.perf_counter() - t_start
    return Report(root=root, seconds=secs, counts=counts, sizes=tree_sizes(root),
                  path_length_m=path_len, duration_s=float(dur))


def tree_sizes(root: Path) -> dict[str, int]:
    """Bytes per part of the output (sensor_data, stereo_images, param, ground_truth, sim.json)."""
    sizes: dict[str, int] = {}
    for child in sorted(Path(root).iterdir()):
        if child.name.startswith("."):
            continue
        if child.is_dir():
            sizes[child.name] = sum(f.stat().st_size for f in child.rglob("*")
                                    if f.is_file() and ".pfslam-cache" not in f.parts)
        else:
            sizes[child.name] = child.stat().st_size
    return sizes


# --------------------------------------------------------------------------- reading back


def read_trajectory_csv(path: Path) -> Trajectory:
    from pfslam.errors import DataError

    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2)
        tt = np.loadtxt(path, delimiter=",", skiprows=1, usecols=0, dtype=np.int64, ndmin=1)
    except (OSError, ValueError) as e:
        raise DataError(path, f"cannot read the true trajectory: {e}") from None
    if data.shape[1] != 4 or data.shape[0] == 0:
        raise DataError(path, "expected rows t_ns,x,y,yaw")
    return Trajectory(t=tt, poses=np.ascontiguousarray(data[:, 1:4]))


def read_geometry(path: Path) -> GridGeometry:
    from pfslam.errors import DataError

    try:
        d = json.loads(Path(path).read_text())
        return GridGeometry(float(d["x0"]), float(d["y0"]), float(d["resolution"]),
                            (int(d["shape"][0]), int(d["shape"][1])))
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        raise DataError(path, f"bad grid geometry: {e}") from None
