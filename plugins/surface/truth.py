"""The true 3D world of a simulator output, for scoring a surface against it.

The simulator's world depends on its preset and seed only (``build_world(PRESETS[preset].world,
seed)``, what ``pfslam simulate`` renders), so it is rebuilt from ``sim.json`` rather than stored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class TrueSurface:
    """The true triangles; ``scored`` marks the facades (building walls) and the ground."""

    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) uint32
    scored: np.ndarray  # (T,) bool
    ground: np.ndarray  # (T,) bool: the ground plane z = 0
    footprints: np.ndarray  # (K, 4) xmin, ymin, xmax, ymax of the boxes standing on the ground


def true_surface(source: str | Path | None) -> TrueSurface | None:
    """The world of the simulator output at ``source`` (``None`` when it is not one)."""
    if source is None:
        return None
    path = Path(source) / "sim.json"
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
        preset, seed = str(meta["preset"]), int(meta["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    from pfslam.plugins.datasets.sim.generate import PRESETS
    from pfslam.plugins.datasets.sim.world import BUILDING, GROUND, ROOF, build_world

    if preset not in PRESETS:
        return None
    world = build_world(PRESETS[preset].world, seed)
    verts, tris, kind, obj = world.mesh()
    building = np.zeros(kind.shape, bool)
    has_obj = obj >= 0
    building[has_obj] = world.obj_class[obj[has_obj]] == BUILDING
    scored = (kind == GROUND) | (building & (kind != ROOF))
    standing = world.boxes[:, 4] <= 0.0
    return TrueSurface(verts, tris, scored, kind == GROUND, np.asarray(world.boxes[standing][:, :4], np.float64))
