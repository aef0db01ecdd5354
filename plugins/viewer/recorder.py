"""A rerun recording of a run: a lifecycle observer (``pfslam_run_start`` / ``pfslam_step_end`` /
``pfslam_run_end``) and the texture pass's observer (``texture_start`` / ``texture_frame`` /
``texture_end``).

Entities, all in metres of the world frame (x east, y north):

- ``world/particles``, ``world/pose``, ``world/scan`` (Points2D / Arrows2D) every ``scan_every``
  scans (and the last), sent
  in columns every ``map_every`` scans (one log call per scan and entity would cost more than the
  filter's step on a busy machine: each call hands a message to rerun's batcher thread);
- ``world/map`` (an Image placed by a Transform3D: one pixel per cell) and ``world/trajectory``
  (LineStrips2D) every ``map_every`` scans and at the end; ``world/reference`` once;
- ``world/texture`` (Image) after the texture pass; ``camera/left`` (Image) every
  ``frame_every`` stereo frames; ``scene/frame_points``, ``scene/cloud`` (Points3D) and
  ``scene/mesh`` (Mesh3D, from ``mesh.ply`` when the run directory has one).

The 2D entities live under ``world``, whose transform mirrors y so that north is up in rerun's 2D
view (whose y axis points down). Each log is stamped on two timelines: ``scan`` (the index) and
``time`` (the scan's or frame's timestamp). Nothing here changes the run: the filter is only read.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from pfslam.hookspecs import hookimpl

MAX_POINTS_2D = 20_000  # a reference or trajectory strip is thinned to this many vertices
MAX_CLOUD_POINTS = 1_000_000  # the final cloud is thinned to this many points
MAX_FRAME_POINTS = 5_000  # one stereo frame's points shown
EST_RGB, REF_RGB, SCAN_RGB, PARTICLE_RGB = (220, 40, 40), (30, 90, 220), (0, 150, 60), (250, 160, 0)


# log-odds -> gray through a table at 1/128 of a unit (at most half a gray level from
# pfslam.render.occupancy_gray, several times faster than its exp over every cell)
_LO_RANGE, _LO_STEP = 10.0, 1.0 / 128.0
_GRAY = np.round(255.0 * (1.0 - 1.0 / (1.0 + np.exp(-np.arange(-_LO_RANGE, _LO_RANGE + _LO_STEP / 2,
                                                                 _LO_STEP))))).astype(np.uint8)


def occupancy_gray(log_odds: np.ndarray) -> np.ndarray:
    """Free white, occupied black, unknown mid gray (rows as stored)."""
    i = np.clip((log_odds + _LO_RANGE) * (1.0 / _LO_STEP) + 0.5, 0, _GRAY.shape[0] - 1).astype(np.intp)
    return _GRAY[i]


def _thin(a: np.ndarray, most: int) -> np.ndarray:
    k = int(np.ceil(len(a) / most)) if len(a) > most else 1
    return a[::k]


class Recorder:
    """One rerun recording, spawned into a viewer (``spawn``) and/or written to ``rrd``.

    ``map_every``: scans between two sends of the buffered scans, and at least that many scans
    and ``map_seconds`` of wall time between two map images (the map is the expensive part: a
    dense copy of the grid and an image of it); ``scan_every``: scans between two logged scans
    and particle sets (every 5th by default, 20 Hz for a 100 Hz lidar: the endpoints are projected
    again here, which costs as much as the filter's own projection);
    ``frame_every``: stereo frames between two camera images. ``texturing``: a texture pass
    follows the run, whose ``texture_end`` closes the recording (else the run's end does).
    """

    def __init__(self, *, spawn: bool = False, rrd: str | Path | None = None, map_every: int = 50,
                 map_seconds: float = 1.0,
                 scan_every: int = 5, frame_every: int = 10, texturing: bool = False,
                 application_id: str = "pfslam"):
        import rerun as rr

        if not spawn and rrd is None:
            raise ValueError("a Recorder needs spawn=True or an rrd path")
        self.rr = rr
        self.rec = rr.RecordingStream(application_id)
        self.rrd = None if rrd is None else Path(rrd)
        self._tmp = None
        sinks = []
        if spawn:
            self.rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        if self.rrd is not None:
            self.rrd.parent.mkdir(parents=True, exist_ok=True)
            # written under a temporary name, renamed when closed: a FILE is a complete recording
            self._tmp = self.rrd.with_name(f".{self.rrd.name}.{os.getpid()}.tmp")
            sinks.append(rr.FileSink(str(self._tmp)))
        self.rec.set_sinks(*sinks)
        self.map_every, self.scan_every, self.frame_every = int(map_every), int(scan_every), int(frame_every)
        self.map_seconds, self._map_at = float(map_seconds), -np.inf
        self.filter = None
        self._buf: dict[str, list] = {"k": [], "t": [], "pose": [], "scan": [], "particles": []}
        self.closed = False
        self.texturing = texturing  # a texture pass follows the run: the run's end does not close
        self._frames = None
        # rerun builds its archetype and column classes on first use (a second on a busy
        # machine): done here, before the run's clock starts, rather than at the first map
        rr.Image(np.zeros((1, 1), np.uint8)), rr.LineStrips2D([[[0.0, 0.0], [1.0, 0.0]]])
        rr.Points2D.columns(positions=np.zeros((1, 2))), rr.Arrows2D.columns(origins=np.zeros((1, 2)),
                                                                              vectors=np.ones((1, 2)))
        rr.TimeColumn("scan", sequence=[0])
        log = self.rec.log
        log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        log("world/pose", rr.Arrows2D.from_fields(colors=[EST_RGB], draw_order=20.0), static=True)
        log("world/scan", rr.Points2D.from_fields(colors=[SCAN_RGB], radii=0.05, draw_order=10.0), static=True)
        log("world/particles", rr.Points2D.from_fields(colors=[PARTICLE_RGB], radii=0.04, draw_order=15.0),
            static=True)

    # ------------------------------------------------------------------ time and helpers
    def at(self, t_ns: int, k: int | None = None) -> None:
        """Stamp what follows at time ``t_ns`` (ns since the epoch) and scan ``k``."""
        if k is not None:
            self.rec.set_time("scan", sequence=int(k))
        self.rec.set_time("time", timestamp=np.datetime64(int(t_ns), "ns"))

    def raster(self, path: str, image: np.ndarray, geometry: Any, *, north_first: bool,
               step: int = 1, static: bool = False) -> None:
        """An image of ``geometry``'s cells (``step`` cells a pixel) placed in metres."""
        rr = self.rr
        res = float(geometry.resolution) * step
        h = image.shape[0]
        if north_first:  # first row at the north edge: the image's y runs south
            tf = rr.Transform3D(translation=[geometry.x0, geometry.y0 + h * res, 0.0],
                                scale=[res, -res, 1.0])
        else:  # rows as a grid stores them: the first at y0
            tf = rr.Transform3D(translation=[geometry.x0, geometry.y0, 0.0], scale=[res, res, 1.0])
        self.rec.log(path, tf, rr.Image(np.ascontiguousarray(image), draw_order=-10.0), static=static)

    def strip(self, path: str, xy: np.ndarray, rgb: tuple[int, int, int], radius: float,
              static: bool = False) -> None:
        if len(xy) < 2:
            return
        self.rec.log(path, self.rr.LineStrips2D([_thin(np.asarray(xy[:, :2], np.float32), MAX_POINTS_2D)],
                                                colors=[rgb], radii=radius, draw_order=5.0),
                     static=static)

    def grid(self, grid: Any, static: bool = False) -> None:
        """The occupancy grid as an image (free white, occupied black, unknown gray)."""
        self.raster("world/map", occupancy_gray(grid.log_odds), grid.geometry, north_first=False,
                    static=static)

    # ------------------------------------------------------------------ the run's lifecycle
    @hookimpl
    def pfslam_run_start(self, info) -> None:
        from pfslam.filter import scan_projector

        self.filter = info.filter
        seq = info.sequence
        self.project = scan_projector(info.config, seq.calibration) if self.filter is None else self.filter.project
        self.ranges = seq.lidar.ranges
        self.rec.send_property("dataset", self.rr.AnyValues(name=seq.name))
        if seq.reference is not None:
            self.strip("world/reference", seq.reference.poses, REF_RGB, 0.15, static=True)

    @hookimpl
    def pfslam_step_end(self, step) -> None:
        k = step.k
        last = k + 1 == step.n_scans
        b = self._buf
        if k % self.scan_every == 0 or last:
            pose = step.pose
            pts = self.project(step.t, self.ranges[k]).points
            c, s = np.cos(pose[2]), np.sin(pose[2])
            world = np.empty((pts.shape[0], 2), np.float32)
            world[:, 0] = pose[0] + c * pts[:, 0] - s * pts[:, 1]
            world[:, 1] = pose[1] + s * pts[:, 0] + c * pts[:, 1]
            b["k"].append(k)
            b["t"].append(step.t)
            b["pose"].append(pose)
            b["scan"].append(world)
            if self.filter is not None:
                b["particles"].append(self.filter.particles.poses[:, :2].astype(np.float32))
        if (k + 1) % self.map_every == 0 or last:
            self.flush_scans()
            now = time.perf_counter()
            if self.filter is not None and (now - self._map_at >= self.map_seconds or last):
                self._map_at = now
                self.at(step.t, k)
                self.grid(self.filter.c.mapper.grid())
                self.strip("world/trajectory", self.filter.traj[: k + 1], EST_RGB, 0.08)

    def flush_scans(self) -> None:
        """Send the buffered scans' poses, endpoints and particles, one call per entity."""
        rr, b = self.rr, self._buf
        if not b["k"]:
            return
        index = [rr.TimeColumn("scan", sequence=np.asarray(b["k"])),
                 rr.TimeColumn("time", timestamp=np.asarray(b["t"], dtype=np.int64).astype("datetime64[ns]"))]
        poses = np.asarray(b["pose"])
        heading = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
        self.rec.send_columns("world/pose", indexes=index,
                              columns=rr.Arrows2D.columns(origins=poses[:, :2], vectors=heading))
        for name in ("scan", "particles"):
            if b[name]:
                cols = rr.Points2D.columns(positions=np.concatenate(b[name])).partition([len(a) for a in b[name]])
                self.rec.send_columns(f"world/{name}", indexes=index, columns=cols)
        for v in b.values():
            v.clear()

    @hookimpl
    def pfslam_run_end(self, info, metrics, error) -> None:
        self.flush_scans()
        if not self.texturing or error is not None:
            self.close()

    # ------------------------------------------------------------------ the texture pass
    def texture_start(self, sequence: Any, n: int) -> None:
        self._frames = (sequence.stereo, sequence.calibration.stereo)
        self._n_frames = 0

    def texture_frame(self, k: int, t: int, pose: np.ndarray, world: np.ndarray, colors: np.ndarray) -> None:
        """One stereo frame: its points, and every ``frame_every``-th frame its left image."""
        from pfslam.images import read_stereo_image

        i = self._n_frames
        self._n_frames += 1
        if i % self.frame_every:
            return
        rr = self.rr
        self.at(t)
        st, rig = self._frames
        self.rec.log("camera/left", rr.Image(read_stereo_image(st.left[k], rig, "left")))
        keep = _thin(np.arange(world.shape[0]), MAX_FRAME_POINTS)
        self.rec.log("scene/frame_points", rr.Points3D(world[keep].astype(np.float32), colors=colors[keep],
                                                       radii=0.03))

    def texture_end(self, outputs: Any, run_dir: Path | None) -> None:
        """The texture map, the cloud and (when ``run_dir`` holds ``mesh.ply``) the mesh."""
        from pfslam.results import image_step, texture_image

        step = image_step(outputs.geometry.shape)
        self.raster("world/texture", texture_image(outputs, None, step), outputs.geometry,
                    north_first=True, step=step)
        self.cloud(outputs.cloud_points, outputs.cloud_colors)
        if run_dir is not None and (Path(run_dir) / "mesh.ply").is_file():
            self.mesh(Path(run_dir) / "mesh.ply")
        self.close()

    def cloud(self, points: np.ndarray, colors: np.ndarray) -> None:
        if len(points) == 0:
            return
        keep = _thin(np.arange(len(points)), MAX_CLOUD_POINTS)
        self.rec.log("scene/cloud", self.rr.Points3D(np.asarray(points)[keep].astype(np.float32),
                                                     colors=np.asarray(colors)[keep], radii=0.02),
                     static=True)

    def mesh(self, path: Path) -> None:
        """``mesh.ply`` (vertices, triangles, vertex colours) as a Mesh3D."""
        from pfslam.o3d import open3d

        m = open3d().io.read_triangle_mesh(str(path))
        v, f = np.asarray(m.vertices), np.asarray(m.triangles)
        if len(v) == 0 or len(f) == 0:
            return
        cols = (np.clip(np.asarray(m.vertex_colors), 0, 1) * 255).astype(np.uint8) if m.has_vertex_colors() else None
        normals = np.asarray(m.vertex_normals) if m.has_vertex_normals() else None
        self.rec.log("scene/mesh", self.rr.Mesh3D(vertex_positions=v.astype(np.float32),
                                                  triangle_indices=f.astype(np.uint32),
                                                  vertex_normals=normals, vertex_colors=cols),
                     static=True)

    # ------------------------------------------------------------------ the end
    def close(self) -> None:
        """Flush and close the recording; an ``rrd`` file gets its final name."""
        if self.closed:
            return
        self.closed = True
        self.rec.flush()
        self.rec.disconnect()
        if self._tmp is not None and self._tmp.exists():
            os.replace(self._tmp, self.rrd)
