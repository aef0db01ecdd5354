"""Test-only plugins: a `box` dataset serving pfslam.testing.box_sequence, and a hook recorder."""

from __future__ import annotations

import types

from pydantic import Field

from pfslam import config as cfgmod
from pfslam import hookimpl
from pfslam.components import Component, Params
from pfslam.testing import box_sequence


class BoxDataset(Component):
    name = "box"
    summary = "exact synthetic room with pillars (tests)"

    class Params(Params):
        scans: int = Field(120, ge=1)
        seed: int = 0
        range_sigma: float = 0.0

    def load(self):
        return box_sequence(self.params.scans, seed=self.params.seed, range_sigma=self.params.range_sigma)


def dataset_plugin(name: str, dataset: type) -> types.ModuleType:
    """A plugin module that registers the data-set component ``dataset``."""
    mod = types.ModuleType(name)

    @hookimpl
    def pfslam_register_components(registry):
        registry.add("dataset", dataset)

    mod.pfslam_register_components = pfslam_register_components
    return mod


def box_plugin():
    return dataset_plugin("box_plugin", BoxDataset)


def interrupt_at(monkeypatch, k: int) -> None:
    """Make the run loop raise KeyboardInterrupt (Ctrl-C) when it is about to step scan ``k``."""
    from pfslam import runner

    orig = runner.Filter.step

    def interrupted(self):
        if self.k == k:
            raise KeyboardInterrupt
        return orig(self)

    monkeypatch.setattr(runner.Filter, "step", interrupted)


class Recorder:
    """Records the lifecycle hooks a run calls."""

    def __init__(self):
        self.calls = []

    @hookimpl
    def pfslam_run_start(self, info):
        self.calls.append(("start", info.n_scans))

    @hookimpl
    def pfslam_step_end(self, step):
        self.calls.append(("step", step.k))

    @hookimpl
    def pfslam_run_end(self, info, metrics, error):
        self.calls.append(("end", error))


def load_config_text(tmp_path, text, extra=(), name="config.yaml"):
    """Write the YAML ``text`` to ``tmp_path / name`` and load it with the overrides ``extra``:
    ``(RunConfig, source)``, as ``pfslam run FILE --set ...`` would."""
    p = tmp_path / name
    p.write_text(text)
    return cfgmod.load_config(p, list(extra))


BOX_CONFIG = """
seed: 3
particles: 30
dataset: {name: box, params: {scans: 120, range_sigma: 0.02}}
motion: {name: diffdrive-fog, params: {sigma_v: 0.05, sigma_w: 0.002}}
observation: {name: correlation, params: {refine_min_gain: 20}}
resampler: {name: systematic}
mapper: {name: logodds, params: {resolution: 0.1}}
scan: {min_range: 0.2, z_min: null, z_max: null}
"""
