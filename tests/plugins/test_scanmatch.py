"""The public scan-matching API (pfslam.plugins.observation.scanmatch): settings that agree with
the likelihood-field model's params, matching from many starts, normals, nothing to match."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pfslam.plugins.observation.field import LikelihoodFieldObservation
from pfslam.plugins.observation.field_kernels import scan_normals
from pfslam.plugins.observation.scanmatch import (FieldMatcher, FieldMatchSettings,
                                                  match_from_starts, surface_normals)
from pfslam.types import GridGeometry, MapView, Scan

from .test_field_observation import RES, _room


def test_settings_defaults_are_the_observation_models():
    names = [f.name for f in dataclasses.fields(FieldMatchSettings)]
    params = LikelihoodFieldObservation.Params()
    assert set(names) == set(type(params).model_fields) - {"temperature"}
    default = FieldMatchSettings()
    for name in names:
        assert getattr(default, name) == getattr(params, name), name


def test_settings_and_params_match_alike_and_the_model_weights_by_the_score():
    view, true, sc = _room()
    rng = np.random.default_rng(4)
    start = true + np.c_[rng.normal(0, 0.1, (12, 2)), rng.normal(0, math.radians(0.3), 12)]
    kw = dict(iterations=6, prior_xy=0.1, endpoints="own", residual="surface")
    a, b, c = start.copy(), start.copy(), start.copy()
    sa = FieldMatcher(FieldMatchSettings(**kw), rng=np.random.default_rng(0)).match(a, sc, view)
    sb = FieldMatcher(LikelihoodFieldObservation.Params(**kw), rng=np.random.default_rng(0)).match(b, sc, view)
    obs = LikelihoodFieldObservation(LikelihoodFieldObservation.Params(temperature=4.0, **kw),
                                     rng=np.random.default_rng(0))
    lw = np.full(12, -1.0)
    obs.update(c, lw, sc, view)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(lw, -1.0 + sa / 4.0)
    assert np.abs(a - true)[:, :2].max() < 0.2 * RES  # refined: not just scored


def test_match_from_starts_finds_a_pose_beyond_the_capture_range():
    view, true, sc = _room()
    guess = true + np.array([1.5, -1.2, math.radians(1.0)])  # ~8 cells off: beyond 2 sigma
    settings = FieldMatchSettings(iterations=15, prior_xy=100.0, prior_yaw_deg=100.0,
                                  endpoints="own", coarse_search_xy=3, coarse_search_yaw_deg=1.5,
                                  coarse_yaw_steps=7)
    off = np.arange(-3, 4) * 6 * RES  # spaced by the whole-cell search around each start
    starts = np.stack(np.meshgrid(off, off, [0.0], indexing="ij"), -1).reshape(-1, 3)
    m = match_from_starts(FieldMatcher(settings, rng=np.random.default_rng(0)), view, sc, guess,
                          starts)
    assert m.poses.shape == starts.shape and m.scores.shape == (len(starts),)
    assert m.score == m.scores.max() and np.array_equal(m.pose, m.poses[int(np.argmax(m.scores))])
    assert np.hypot(*(m.pose[:2] - true[:2])) < 0.2 * RES
    assert abs(math.degrees(m.pose[2] - true[2])) < 0.05
    assert m.score > 0.95 * len(sc.points)
    # from the guess alone (one start, no search) the match stays off
    alone = FieldMatcher(FieldMatchSettings(iterations=15, prior_xy=100.0, prior_yaw_deg=100.0,
                                            endpoints="own"), rng=np.random.default_rng(0))
    one = match_from_starts(alone, view, sc, guess, np.zeros((1, 3)))
    assert np.hypot(*(one.pose[:2] - true[:2])) > 1.0 and one.score < 0.1 * m.score


def test_nothing_to_match_gives_none_and_zero_scores():
    view, true, sc = _room()
    matcher = FieldMatcher(FieldMatchSettings(), rng=np.random.default_rng(0))
    empty_view = MapView(GridGeometry(0.0, 0.0, RES, (0, 0)), np.zeros((0, 0), np.uint8))
    no_points = Scan(t=0, points=np.zeros((0, 2)), origin=np.zeros(2), free=np.zeros((0, 2)))
    poses = true[None].copy()
    assert matcher.match(poses, sc, empty_view) is None
    assert matcher.match(poses, no_points, view) is None
    assert matcher.match(np.zeros((0, 3)), sc, view) is None
    np.testing.assert_array_equal(poses, true[None])
    m = match_from_starts(matcher, empty_view, sc, true, np.zeros((2, 3)))
    np.testing.assert_array_equal(m.scores, 0.0)
    np.testing.assert_allclose(m.pose, true, rtol=0, atol=1e-12)  # the guess, composed with 0


def test_surface_normals_are_the_kernels():
    view, true, sc = _room()
    want = np.zeros_like(sc.points)
    scan_normals(np.ascontiguousarray(sc.points), 0.5, 4, 0.2, want)
    got = surface_normals(sc.points, 0.5, 4, 0.2)
    np.testing.assert_array_equal(got, want)
    assert np.count_nonzero(np.hypot(*got.T)) > 0.25 * len(got)  # the near walls
    assert surface_normals(np.zeros((0, 2)), 1.0).shape == (0, 2)


def test_a_yaw_search_needs_an_odd_number_of_steps():
    with pytest.raises(ValueError, match="coarse_yaw_steps must be odd"):
        FieldMatchSettings(coarse_search_yaw_deg=2.0, coarse_yaw_steps=4)
