"""pfslam sweep: a 2-worker LocalCluster on the tiny simulator preset (one cluster for the module)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")

from pfslam.errors import ConfigError, DataError  # noqa: E402
from pfslam.sweep import load_spec, run_sweep  # noqa: E402

SPEC = """\
configs: [default]
datasets:
  - dataset: {name: sim, params: {preset: tiny, noise: kaist}}
set: {particles: [3, 6], max_scans: 120, output.map_png: false}
seeds: [0, 1]
metric: ate_rmse
"""


def write(tmp: Path, text: str, name: str = "spec.yaml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def client():
    from pfslam.sweep import open_client

    c, cluster = open_client(None, 2)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def four(client, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    spec = write(tmp, SPEC)
    res = run_sweep(spec, tmp / "out", client=client, progress=False)
    return spec, res


def test_four_cells_rows_and_ates(four):
    spec, res = four
    assert res.ran == 4 and res.skipped == 0 and not res.interrupted
    rows = res.rows
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert sorted((r["set.particles"], r["seed"]) for r in rows) == [(3, 0), (3, 1), (6, 0), (6, 1)]
    assert len({r["key"] for r in rows}) == 4 and len({r["config_hash"] for r in rows}) == 4
    for r in rows:
        assert r["scans"] == 120 and r["particles"] == r["set.particles"]
        # the tiny drive with navigation-grade sensors: centimetres, as `pfslam run` gets
        assert 0.0 < r["ate_rmse"] < 0.1 and 0.0 < r["ate_aligned_rmse"] <= r["ate_rmse"] + 1e-9
        assert 0.0 < r["map_precision"] <= 1.0 and 0.0 < r["map_recall"] <= 1.0
        assert r["ms_per_scan"] > 0 and r["peak_rss_mb"] >= r["rss_start_mb"] > 0
        assert (Path(r["run_dir"]) / "metrics.json").is_file()
    # one dead-reckoning run serves the four cells: the same input
    assert len({r["dr_ate_rmse"] for r in rows}) == 1 and rows[0]["dr_ate_rmse"] > 0
    table = pd.read_parquet(res.out / "results.parquet")
    csv = pd.read_csv(res.out / "results.csv")
    assert list(table["key"]) == list(csv["key"]) == [r["key"] for r in rows]
    assert list(table["ate_rmse"]) == [r["ate_rmse"] for r in rows]
    for png in ("ate_boxplot.png", "ate_vs_particles.png", "time_vs_particles.png"):
        assert (res.out / png).stat().st_size > 1000


def test_row_equals_pfslam_run(four, tmp_path):
    from pfslam.cli import main

    _, res = four
    row = next(r for r in res.rows if r["set.particles"] == 6 and r["seed"] == 1)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["run", "default", "-q", "--out", str(out), "--set", "dataset.params.preset=tiny",
              "--set", "particles=6", "--set", "max_scans=120", "--set", "seed=1",
              "--set", "output.map_png=false"])
    assert e.value.code in (0, None)
    m = json.loads((out / "metrics.json").read_text())
    assert row["ate_rmse"] == m["accuracy"]["ate"]["rmse"]
    assert row["ate_aligned_rmse"] == m["accuracy"]["ate_aligned"]["rmse"]
    assert row["rpe_trans_rmse"] == m["accuracy"]["rpe_10m"]["trans"]["rmse"]
    assert row["map_precision"] == m["map_accuracy"]["precision"]
    assert row["map_recall"] == m["map_accuracy"]["recall"]
    cell = json.loads((Path(row["run_dir"]) / "metrics.json").read_text())
    assert cell["accuracy"] == m["accuracy"] and cell["map_accuracy"] == m["map_accuracy"]


def test_resume_skips_completed_cells(four, client, tmp_path):
    spec, res = four
    out = tmp_path / "out"
    shutil.copytree(res.out, out)
    again = run_sweep(spec, out, client=client, progress=False, report=False)
    assert again.ran == 0 and again.skipped == 4
    assert [r["ate_rmse"] for r in again.rows] == [r["ate_rmse"] for r in res.rows]
    # one more filter seed: only its two cells run
    more = write(tmp_path, SPEC.replace("seeds: [0, 1]", "seeds: [0, 1, 2]"))
    grown = run_sweep(more, out, client=client, progress=False, report=False)
    assert grown.ran == 2 and grown.skipped == 4 and len(grown.rows) == 6
    assert all(r["status"] == "ok" for r in grown.rows)


def test_failing_cell_is_recorded(client, tmp_path):
    bad = tmp_path / "broken.log"
    bad.write_text("FLASER 3 1.0 1.0\nnot a carmen line at all\n" * 20)
    spec = write(tmp_path, f"""\
configs: [default]
datasets:
  - dataset: {{name: sim, params: {{preset: tiny}}}}
  - dataset: {{name: carmen, params: {{path: {bad}}}}}
    label: broken
set: {{particles: 3, max_scans: 60, output.map_png: false}}
dead_reckoning: false
""")
    res = run_sweep(spec, tmp_path / "out", client=client, progress=False)
    by = {r["dataset"]: r for r in res.rows}
    assert by["sim-tiny"]["status"] == "ok"
    assert by["broken"]["status"] == "failed" and "DataError" in by["broken"]["error"]
    assert str(bad) in by["broken"]["error"]
    table = pd.read_csv(res.out / "results.csv")
    assert sorted(table["status"]) == ["failed", "ok"]
    # failed cells run again on the next call; the complete one does not
    assert run_sweep(spec, tmp_path / "out", client=client, progress=False, report=False).ran == 1


def test_unreadable_data_path_is_one_clear_error(client, tmp_path):
    spec = write(tmp_path, "configs: [carmen]\ndatasets: [{path: missing/intel.log.gz}]\n")
    with pytest.raises(DataError, match=r"missing/intel.log.gz: not readable on worker tcp://.*"
                                        r"readable at the same path on every worker"):
        run_sweep(spec, tmp_path / "out", client=client, progress=False)


def test_config_error_in_a_cell_names_the_spec_key(client, tmp_path):
    spec = write(tmp_path, SPEC.replace("particles: [3, 6]", "particles: [3, 0]"))
    with pytest.raises(ConfigError) as e:
        run_sweep(spec, tmp_path / "out", client=client, progress=False)
    msg = str(e.value)
    assert "\n" not in msg and "set.particles=0" in msg and "particles: Input should be" in msg


@pytest.mark.parametrize("text, expected", [
    ("configs: [default]\ndatasets: [{dataset: {name: sim}, preset: tiny}]\n",
     "spec.yaml: datasets.0.preset: unknown key"),
    ("configs: [default]\ndatasets: [{path: a.log, dataset: {name: sim}}]\n",
     "spec.yaml: datasets.0: give exactly one of path"),
    ("configs: [default]\ndatasets: []\n", "spec.yaml: datasets: List should have at least 1 item"),
    ("datasets: [{path: a.log}]\n", "spec.yaml: configs: required unless every data set lists its own configs (datasets.0"),
    ("configs: [default]\ndatasets: [{path: a.log}]\nseeds: [zero]\n",
     "spec.yaml: seeds.0: Input should be a valid integer"),
    ("configs: [default]\ndatasets: [{path: a.log}]\ncorruption: {seed: 3}\n",
     "spec.yaml: corruption.seed: unknown key"),
])
def test_spec_errors_are_one_line_naming_the_key(tmp_path, text, expected):
    with pytest.raises(ConfigError) as e:
        load_spec(write(tmp_path, text))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(tmp_path)) and expected in msg


def test_shipped_specs_validate():
    """Every spec under tools/sweeps/ loads, and names configs that exist."""
    from pfslam.sweep import find_spec_config

    root = Path(__file__).resolve().parents[2] / "tools" / "sweeps"
    specs = sorted(root.glob("*.yaml"))
    assert len(specs) >= 3
    for p in specs:
        spec, _ = load_spec(p)
        names = set(spec.configs or []) | {c for d in spec.datasets for c in (d.configs or [])}
        assert names
        for name in names:
            assert find_spec_config(name, p.parent).is_file()
