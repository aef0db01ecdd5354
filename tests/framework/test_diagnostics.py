"""pfslam.diagnostics.matcher_bias: the matcher's corrections at the reference poses."""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest

from pfslam import hookimpl
from pfslam.components import Component, Params
from pfslam.diagnostics import matcher_bias
from pfslam.errors import PfslamError
from pfslam.manager import load_plugins

from .helpers import BoxDataset, box_plugin, load_config_text

CONFIG = """
seed: 0
particles: 1
dataset: {name: box, params: {scans: 60}}
motion: {name: diffdrive-fog, params: {}}
observation: {name: likelihood-field, params: {}}
resampler: {name: systematic}
mapper: {name: logodds, params: {resolution: 0.1}}
scan: {min_range: 0.2, z_min: null, z_max: null}
"""


class ShiftObservation(Component):
    """Moves every particle by a fixed offset in its own frame (a matcher with a known bias)."""

    name = "shift"
    summary = "fixed offset in the vehicle frame (tests)"

    class Params(Params):
        forward: float = 0.0
        left: float = 0.0
        yaw_deg: float = 0.0

    def update(self, poses, log_weights, scan, view):
        p = self.params
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        poses[:, 0] += c * p.forward - s * p.left
        poses[:, 1] += s * p.forward + c * p.left
        poses[:, 2] += np.radians(p.yaw_deg)


class NoReferenceBox(BoxDataset):
    name = "box-noref"

    def load(self):
        return dataclasses.replace(super().load(), reference=None)


def _plugin():
    mod = types.ModuleType("diagnostics_test_plugin")

    @hookimpl
    def pfslam_register_components(registry):
        registry.add("dataset", NoReferenceBox)
        registry.add("observation", ShiftObservation)

    mod.pfslam_register_components = pfslam_register_components
    return mod


@pytest.fixture(scope="module")
def plugins():
    return load_plugins(autoload=False, extra=[box_plugin(), _plugin()])


def _cfg(tmp_path, extra=()):
    return load_config_text(tmp_path, CONFIG, extra, name="diag.yaml")


def test_a_known_offset_is_reported_in_the_vehicle_frame(plugins, tmp_path):
    cfg, src = _cfg(tmp_path, ["observation.name=shift",
                               "observation.params={forward: 0.03, left: -0.01, yaw_deg: 0.2}"])
    res = matcher_bias(cfg, plugins, src)
    # every scan but the first (which only builds the map) is matched
    assert res.scan_index.tolist() == list(range(1, 60))
    np.testing.assert_allclose(res.corrections[:, 0], 0.03, atol=1e-12)
    np.testing.assert_allclose(res.corrections[:, 1], -0.01, atol=1e-12)
    np.testing.assert_allclose(res.corrections[:, 2], 0.2, atol=1e-9)
    s = res.summary(window=10)
    assert s["scans"] == 59
    assert s["forward_m"]["total"] == pytest.approx(59 * 0.03)
    assert s["forward_per_m"] == pytest.approx(59 * 0.03 / res.distance_m)
    assert s["worst_window"]["scans"] == 10
    assert s["worst_window"]["forward_mean_m"] == pytest.approx(0.03)
    assert res.distance_m > 0.0


def test_exact_data_shows_the_known_forward_pull_of_the_default_map(plugins, tmp_path):
    """Characterization, on noise-free scans of the box world (0.1 m cells): the default mapper
    frees every cell of a ray up to its endpoint's, so beams grazing a wall clear the near side
    of the wall cells other beams hit; the walls the field is computed from sit a fraction of a
    cell behind the true surface, and with a forward field of view the pull adds up to a push
    forward, of 0.1 to 0.3 of a cell per scan. If the mapper changes, this test says so."""
    cfg, src = _cfg(tmp_path)
    res = matcher_bias(cfg, plugins, src)
    s = res.summary()
    assert s["scans"] == 59
    cell = 0.1
    assert 0.1 * cell < s["forward_m"]["mean"] < 0.3 * cell
    assert abs(s["left_m"]["mean"]) < 0.2 * cell
    assert abs(s["yaw_deg"]["mean"]) < 0.05
    # noise: a fraction of a cell and a tenth of a degree
    assert s["forward_m"]["abs_p90"] < 0.5 * cell and s["yaw_deg"]["abs_p90"] < 0.15


def test_max_scans_limits_the_work(plugins, tmp_path):
    cfg, src = _cfg(tmp_path, ["max_scans=12", "observation.name=shift",
                               "observation.params={forward: 0.01}"])
    res = matcher_bias(cfg, plugins, src)
    assert res.scan_index.tolist() == list(range(1, 12))


def test_a_data_set_without_reference_is_refused(plugins, tmp_path):
    cfg, src = _cfg(tmp_path, ["dataset.name=box-noref"])
    with pytest.raises(PfslamError, match="no reference trajectory"):
        matcher_bias(cfg, plugins, src)


def test_a_model_that_does_not_weigh_is_refused(plugins, tmp_path):
    cfg, src = _cfg(tmp_path, ["observation.name=none"])
    with pytest.raises(PfslamError, match="nothing to measure"):
        matcher_bias(cfg, plugins, src)
