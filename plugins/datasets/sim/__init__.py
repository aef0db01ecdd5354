"""The ``sim`` dataset plugin: a city-driving simulator that writes the KAIST / ECE276A layout plus
its ground truth, and the ``pfslam simulate`` command.

A vehicle with the real KAIST sensor calibration drives a route through a world of city blocks
(streets with lane markings, sidewalks, buildings with textured facades, parked vehicles, poles,
street trees, kiosks):

* wheel encoders: cumulative counts at 100 Hz, 4096 per revolution, with a wheel-diameter error
  and slip;
* FOG: (d_roll, d_pitch, d_yaw) increments at 1 kHz with bias, angle random walk and scale error;
* lidar (LMS511): 100 Hz, 286 beams from -5 to 185 deg, ray cast in 3D through the real (rolled
  142 deg) extrinsic, with range noise and dropouts; no return = 0.0; max range 80 m;
* stereo: Bayer-BG 1280x560 pairs rendered through the YAMLs' projection model (rectified views by
  default, raw distorted / unrectified views with ``raw_stereo``).

Ground truth is written beside the layout (``ground_truth/``) and returned by ``load()`` as the
sequence's reference (``reference_kind = "ground-truth"``) and ``truth``. See ``generate``
for the files and ``sensors`` for the noise profiles. The output is a pure function of
(preset, seed, params, simulator version) and is cached under ``cache_dir`` by a hash of them.

``ROOT/sim.json`` marks a simulator output: ``format: pfslam-sim``, the simulator version, preset,
seed, every generation parameter, the resolved noise terms, counts, the world summary and whether
the stereo images are rectified (``stereo.rectified``; the YAMLs say the same: ``R = I``,
``D = 0``, ``K = P[:3, :3]``).

The modules, in the order a drive is made:

* ``world``: the city blocks, roads and solids, and the true occupancy grid;
* ``varied``: ``world: varied``, the grid edited per seed (a roundabout, a diagonal avenue, dead
  ends, a featureless stretch) and the loop route through them;
* ``route``: a route along the lanes and the speed profile driven on it;
* ``sensors``: the noise profiles and the encoder, FOG and lidar measurement models;
* ``paint``: the procedural textures (ground, facades) and the Bayer mosaic;
* ``render``: lidar ray casting and the stereo renderer (Open3D scenes);
* ``calib``: the real KAIST calibration the simulated vehicle carries;
* ``generate``: the generator that writes a drive (presets, cache key, ground truth);
* ``dataset``: the ``sim`` component, its cache and the reader of an output;
* ``cli``: the ``pfslam simulate`` command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pfslam import hookimpl
from pfslam.lazy import lazy_attributes


@hookimpl
def pfslam_register_components(registry) -> None:
    registry.add("dataset", "pfslam.plugins.datasets.sim.dataset:SimDataset", name="sim")


@hookimpl
def pfslam_detect_dataset(path: Path) -> dict[str, Any] | None:
    p = Path(path)
    if (p / "sim.json").is_file() and (p / "ground_truth").is_dir():
        return {"name": "sim", "params": {"path": str(p)}}
    return None


@hookimpl
def pfslam_add_commands(app) -> None:
    # the command's module imports the simulator: load it only when `pfslam simulate` runs
    from pfslam.lazycommands import add_lazy_command

    add_lazy_command(app, "simulate", "pfslam.plugins.datasets.sim.cli:add_simulate",
                     help="Simulate a drive and write it in the KAIST / ECE276A layout with its ground truth.")


__getattr__ = lazy_attributes(__name__, {"SimDataset": "pfslam.plugins.datasets.sim.dataset"})
