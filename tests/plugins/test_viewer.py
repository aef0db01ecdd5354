"""The viewer plugin: rerun recordings of a run, of a texture pass and of a finished run directory
(read back with rerun's own RRD reader), the spawn path, and the plugin's absence without rerun."""

from __future__ import annotations

import sys

import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="the viewer plugin needs rerun-sdk (pfslam[viewer])")

from pfslam.cli import main  # noqa: E402
from pfslam.manager import load_plugins  # noqa: E402

from ..street import street_sequence  # noqa: E402

SCANS = 120


def pfslam(*args: str) -> None:
    """``pfslam ARGS`` in this process; it must succeed."""
    with pytest.raises(SystemExit) as e:
        main(list(args))
    assert e.value.code in (0, None)


def rows(path) -> dict[str, int]:
    """Entity path -> rows on the ``scan``/``time`` timelines (-1: static data only), from
    rerun's own RRD reader."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    assert [s.application_id for s in reader.recordings()] == ["pfslam"]
    timed: dict[str, int] = {}
    static: set[str] = set()
    for line in reader.store().summary().splitlines():
        entity, n = line.split()[0], int(line.split("rows=")[1].split()[0])
        if "static=True" in line:
            static.add(entity)
        else:
            timed[entity] = timed.get(entity, 0) + n
    return {**{e: -1 for e in static}, **timed}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    rrd = d / "run.rrd"
    pfslam("run", "default", "-q", "--out", str(d / "run"), "--set", "dataset.params.preset=tiny",
           "--set", f"max_scans={SCANS}", "--save-rrd", str(rrd))
    return d, rrd


def test_a_run_recording_reads_back_with_every_entity(recorded):
    d, rrd = recorded
    assert rrd.stat().st_size > 10_000 and not list(d.glob(".*.tmp"))
    r = rows(rrd)
    # a row every 5th scan (the default rate) and the last for the per-scan entities; the map a few times
    logged = len(range(0, SCANS, 5)) + ((SCANS - 1) % 5 != 0)
    assert r["/world/scan"] == logged and r["/world/particles"] == logged and r["/world/pose"] == logged
    assert 1 <= r["/world/map"] <= SCANS // 50 + 2 and r["/world/trajectory"] == r["/world/map"]
    assert r["/world/reference"] == -1 and r["/world"] == -1


def test_view_replays_a_run_directory(recorded, tmp_path):
    d, _ = recorded
    out = tmp_path / "view.rrd"
    pfslam("view", str(d / "run"), "--save-rrd", str(out))
    r = rows(out)
    assert r["/world/map"] == -1 and r["/world/reference"] == -1
    assert r["/world/pose"] == SCANS and r["/world/scan"] == SCANS  # the data set was reloaded
    assert r.get("/world/particles", -1) == -1  # a run directory has no particles


def test_viewer_spawns_rerun(monkeypatch, tmp_path):
    """--viewer reaches rr.spawn (mocked: no display here) and logs to the viewer's gRPC sink."""
    from pfslam.plugins.viewer import Recorder

    spawned = []
    monkeypatch.setattr(rr.RecordingStream, "spawn", lambda self, **kw: spawned.append(kw))
    monkeypatch.setattr(rr, "GrpcSink", lambda: rr.FileSink(str(tmp_path / "grpc.rrd")))
    pfslam("run", "default", "-q", "--out", str(tmp_path / "run"), "--set", "dataset.params.preset=tiny",
           "--set", "max_scans=20", "--viewer")
    assert spawned == [{"connect": False}]
    assert rows(tmp_path / "grpc.rrd")["/world/scan"] == 5  # scans 0, 5, 10, 15 and 19
    with pytest.raises(ValueError, match="spawn=True or an rrd"):
        Recorder()


def test_texture_pass_and_mesh_are_recorded(tmp_path):
    from pfslam.o3d import open3d
    from pfslam.plugins.texture import GroundPainter, SgbmStereo
    from pfslam.plugins.viewer import Recorder
    from pfslam.texturing import texture
    from pfslam.types import GridGeometry, OccupancyGrid

    seq, traj = street_sequence(tmp_path / "street", n_frames=4)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    box = open3d().geometry.TriangleMesh.create_box(1.0, 2.0, 3.0)
    box.paint_uniform_color([0.2, 0.6, 0.9])
    open3d().io.write_triangle_mesh(str(run_dir / "mesh.ply"), box)
    rec = Recorder(rrd=tmp_path / "tex.rrd", frame_every=2, texturing=True)
    grid = OccupancyGrid(GridGeometry(-5.0, -10.0, 0.1, (200, 400)), np.zeros((200, 400), np.float32))
    stereo = SgbmStereo(SgbmStereo.Params(num_disparities=64), rng=np.random.default_rng(0))
    painter = GroundPainter(GroundPainter.Params(), rng=np.random.default_rng(0))
    texture(seq, traj, grid, stereo, painter, run_dir=run_dir, observer=rec)
    assert rec.closed and (tmp_path / "tex.rrd").is_file()
    r = rows(tmp_path / "tex.rrd")
    assert r["/camera/left"] == 2 and r["/scene/frame_points"] == 2  # frames 0 and 2 of 4
    assert r["/world/texture"] >= 1 and r["/scene/cloud"] == -1 and r["/scene/mesh"] == -1


def test_plugin_is_absent_without_rerun(monkeypatch, tmp_path):
    for name in [m for m in sys.modules if m.startswith("pfslam.plugins.viewer")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` fails, find_spec finds nothing
    plugins = load_plugins(autoload=False)
    assert plugins.pm.get_plugin("pfslam.plugins.viewer") is None
    assert plugins.pm.get_plugin("pfslam.plugins.mapping") is not None
    with pytest.raises(SystemExit) as e:
        main(["run", "--save-rrd", str(tmp_path / "x.rrd"), "--set", "dataset.params.preset=tiny"])
    assert e.value.code == 2 and not (tmp_path / "x.rrd").exists()
    # a built-in whose own dependency is missing is still an error, not a silent skip
    (tmp_path / "broken_builtin.py").write_text("import a_module_nobody_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError, match="a_module_nobody_installed"):
        load_plugins(builtins=("broken_builtin",), autoload=False)


def test_the_map_image_matches_the_map_png_gray():
    from pfslam.plugins.viewer.recorder import occupancy_gray
    from pfslam.render import occupancy_gray as exact

    lo = np.random.default_rng(0).normal(0.0, 4.0, (300, 200)).astype(np.float32)
    lo[:5], lo[5:10], lo[10:15] = 60.0, -60.0, 0.0
    fast = occupancy_gray(lo)
    assert fast.dtype == np.uint8 and fast.shape == lo.shape
    assert np.abs(fast.astype(int) - exact(lo)).max() <= 1
    assert np.all(fast[:5] == 0) and np.all(fast[5:10] == 255) and np.all(fast[10:15] == 128)
