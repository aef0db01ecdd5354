"""A catalogue of bad inputs driven through the CLI: each case must end with its exit code and
one error line naming the file and the row, or the key; no traceback; and nothing written
before (the inputs, a finished run directory) may change.

Classes: configs and overrides (YAML limits, strict ints), sensor data (KAIST layouts made from
the box data set, tiny CARMEN logs), resources (memory guards), ordinary mistakes (--out, --data,
--resume), and non-regular files (FIFOs, through a subprocess with a timeout so that a reader that
blocks fails the test instead of hanging it).
"""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pfslam.cli import make_app
from pfslam.plugins.datasets.kaist.layout import write_layout
from pfslam.testing import box_sequence

REPO = Path(__file__).resolve().parents[2]
runner = CliRunner()

#: the run config of every data case: the box drive, a few particles, 20 scans
KBOX = """extends: default
particles: 5
max_scans: 20
motion: {name: diffdrive-fog, params: {sigma_v: 0.05, sigma_w: 0.002}}
observation: {name: correlation, params: {refine_min_gain: 20}}
mapper: {name: logodds, params: {resolution: 0.1}}
scan: {min_range: 0.2, z_min: null, z_max: null}
"""
CARMEN_CFG = """extends: carmen
particles: 5
max_scans: 20
"""


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A clean box KAIST layout, its config, a tiny CARMEN log and a finished run directory."""
    root = tmp_path_factory.mktemp("catalogue")
    layout = root / "box"
    write_layout(layout, box_sequence(40))
    (root / "kbox.yaml").write_text(KBOX)
    (root / "carmen.yaml").write_text(CARMEN_CFG)
    (root / "ok.log").write_text(carmen_log(12))
    done = root / "done"
    res = runner.invoke(make_app(), ["run", str(root / "kbox.yaml"), "--data", str(layout),
                                     "--out", str(done), "-q"])
    assert res.exit_code == 0, res.output
    return root


def carmen_log(n: int, *, ranges=None, bad_line: str | None = None) -> str:
    """A raw CARMEN log: ``n`` FLASER lines of 180 beams, each after an ODOM line."""
    lines = []
    for k in range(n):
        x = 0.1 * k
        r = ranges if ranges is not None else [3.0 + 0.01 * (b % 7) for b in range(180)]
        lines.append(f"ODOM {x:.3f} 0 0 0.1 0 0 {k * 0.1:.3f} host {k * 0.1:.3f}")
        lines.append("FLASER 180 " + " ".join(f"{v:g}" for v in r)
                     + f" {x:.3f} 0 0 {x:.3f} 0 0 {k * 0.1 + 0.05:.3f} host {k * 0.1 + 0.05:.3f}")
    if bad_line is not None:
        lines.insert(5, bad_line)
    return "\n".join(lines) + "\n"


def snapshot(*dirs: Path) -> dict[str, str]:
    """SHA-256 of every file under ``dirs`` (the readers' parse caches excepted)."""
    out = {}
    for d in dirs:
        if d.is_file():
            out[str(d)] = hashlib.sha256(d.read_bytes()).hexdigest()
            continue
        for p in sorted(d.rglob("*")):
            if p.is_file() and ".pfslam-cache" not in p.parts and p.name != ".lock":
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@dataclass
class Case:
    """``args`` with ``{root}``/``{case}`` placeholders; ``setup(root, case)`` writes the inputs."""

    id: str
    args: list[str]
    expect: tuple[str, ...]  # substrings of the one error line
    setup: object = None
    code: int = 2
    subprocess: bool = False  # FIFOs: a blocking reader must time out, not hang the suite
    extra: dict = field(default_factory=dict)


def run_case(base: Path, tmp_path: Path, case: Case):
    case_dir = tmp_path / "case"
    case_dir.mkdir()
    if case.setup is not None:
        case.setup(base, case_dir)
    def fill(a: str) -> str:
        return a.replace("{root}", str(base)).replace("{case}", str(case_dir))

    args = [fill(a) for a in case.args]
    inputs = [p for p in case_dir.iterdir() if not _special(p)]
    before = snapshot(base / "done", base / "box", *inputs)
    if case.subprocess:
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        proc = subprocess.run([sys.executable, "-m", "pfslam.cli", *args], capture_output=True,
                              text=True, timeout=60, env=env, cwd=tmp_path)
        code, output = proc.returncode, proc.stdout + proc.stderr
    else:
        cwd = os.getcwd()
        os.chdir(tmp_path)
        try:
            res = runner.invoke(make_app(), args)
        finally:
            os.chdir(cwd)
        code, output = res.exit_code, res.output
    assert code == case.code, output
    assert "Traceback" not in output and "unexpected error" not in output, output
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and len(output.strip().splitlines()) == 1, output
    for s in case.expect:
        assert fill(s) in errors[0], (s, errors[0])
    assert snapshot(base / "done", base / "box", *inputs) == before  # nothing written earlier changed
    out = case_dir / "out"
    assert not (out / "metrics.json").exists() and not (out / "trajectory.tum").exists()


def _special(p: Path) -> bool:
    import stat

    return not (stat.S_ISREG(os.lstat(p).st_mode) or stat.S_ISDIR(os.lstat(p).st_mode))


# --------------------------------------------------------------------------- class 1: configs

def _yaml(text: str | bytes, name: str = "c.yaml"):
    def setup(root: Path, case: Path) -> None:
        p = case / name
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return setup


BOMB = "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
    f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdef", "bcdefg"))
CONFIGS = [  # (id, YAML text, expected substrings)
    ("seed-true", "extends: default\nseed: true\n", ("c.yaml", "seed", "integer")),
    ("seed-false", "extends: default\nseed: false\n", ("c.yaml", "seed", "integer")),
    ("seed-negative", "extends: default\nseed: -1\n", ("c.yaml", "seed", "greater than or equal to 0")),
    ("seed-2^63", "extends: default\nseed: 9223372036854775808\n", ("c.yaml", "seed", "less than")),
    ("seed-huge", "extends: default\nseed: 1e400\n", ("c.yaml", "seed")),
    ("seed-float", "extends: default\nseed: 1.5\n", ("c.yaml", "seed", "integer")),
    ("seed-string", "extends: default\nseed: one\n", ("c.yaml", "seed", "integer")),
    ("particles-true", "extends: default\nparticles: true\n", ("c.yaml", "particles", "integer")),
    ("particles-zero", "extends: default\nparticles: 0\n", ("c.yaml", "particles")),
    ("particles-huge", "extends: default\nparticles: 100000000000\n", ("c.yaml", "particles")),
    ("max-scans-true", "extends: default\nmax_scans: true\n", ("c.yaml", "max_scans", "integer")),
    ("checkpoint-true", "extends: default\ncheckpoint: {every: true}\n", ("c.yaml", "checkpoint.every")),
    ("duplicate-top", "extends: default\nseed: 1\nparticles: 3\nseed: 2\n",
     ("c.yaml:4", "duplicate key 'seed'", "line 2")),
    ("duplicate-nested", "extends: default\nmapper:\n  name: logodds\n  name: logodds\n",
     ("c.yaml:4", "duplicate key 'name'")),
    ("duplicate-flow", "extends: default\nscan: {min_range: 1, min_range: 2}\n",
     ("c.yaml:2", "duplicate key 'min_range'")),
    ("alias-bomb", BOMB, ("c.yaml:", "aliases", "refused")),
    ("recursive-alias", "a: &a [1, *a]\n", ("c.yaml:1", "recursive alias")),
    ("not-utf8", b"extends: default\nseed: 1  # \xff\xfe caf\xe9\n", ("c.yaml:2", "not UTF-8")),
    ("latin1-key", b"extends: default\nseed\xe9: 1\n", ("c.yaml:2", "not UTF-8")),
    ("too-large", "extends: default\n" + "# padding\n" * 120_000, ("c.yaml", "larger than")),
    ("bad-yaml", "extends: default\nseed: [1, 2\n", ("c.yaml:", "invalid YAML")),
    ("tab-indent", "extends: default\nmapper:\n\tname: logodds\n", ("c.yaml:", "invalid YAML")),
    ("not-a-mapping", "- 1\n- 2\n", ("c.yaml", "expected a mapping")),
    ("unknown-key", "extends: default\nsed: 1\n", ("c.yaml", "sed", "unknown key")),
    ("extends-missing", "extends: nowhere\n", ("c.yaml", "extends", "nowhere")),
    ("extends-self", "extends: c\n", ("c.yaml", "extends: c: no such config file")),
    ("component-unknown", "extends: default\nmapper: {name: nope}\n", ("mapper", "nope")),
    ("param-unknown", "extends: default\nmapper: {name: logodds, params: {resolutio: 1}}\n",
     ("mapper.params.resolutio", "unknown key")),
    ("resolution-zero", "extends: default\nmapper: {name: logodds, params: {resolution: 0}}\n",
     ("mapper.params.resolution", "greater than 0")),
]
OVERRIDES = [  # (id, --set values, expected)
    ("set-seed-true", ["seed=true"], ("seed", "integer")),
    ("set-seed-negative", ["seed=-3"], ("seed", "greater than or equal to 0")),
    ("set-seed-2^64", ["seed=18446744073709551616"], ("seed", "less than")),
    ("set-particles-true", ["particles=yes"], ("particles", "integer")),
    ("set-update-every-false", ["update_every=false"], ("update_every", "integer")),
    ("set-alias-bomb", ["scan=[&a [1,1,1,1,1,1,1,1,1,1], &b [" + ",".join(["*a"] * 10) + "], &c ["
                        + ",".join(["*b"] * 10) + "], &d [" + ",".join(["*c"] * 10) + "], ["
                        + ",".join(["*d"] * 10) + "]]"], ("--set scan:1", "aliases", "refused")),
    ("set-duplicate-key", ["scan={min_range: 1, min_range: 2}"], ("--set scan", "duplicate key 'min_range'")),
    ("set-no-equals", ["seed"], ("--set", "KEY.PATH=VALUE")),
    ("set-not-mapping", ["seed.x=1"], ("seed", "not a mapping")),
]


def _config_cases() -> list[Case]:
    cases = []
    for cid, text, expect in CONFIGS:
        for cmd in ("validate", "config-show", "run"):
            args = {"validate": ["validate", "{case}/c.yaml"],
                    "config-show": ["config", "show", "{case}/c.yaml"],
                    "run": ["run", "{case}/c.yaml", "--out", "{case}/out", "-q"]}[cmd]
            cases.append(Case(f"config-{cid}-{cmd}", args, expect, _yaml(text)))
    for cid, sets, expect in OVERRIDES:
        for cmd in ("validate", "run"):
            args = (["validate", "default"] if cmd == "validate" else
                    ["run", "{root}/kbox.yaml", "--data", "{root}/box", "--out", "{case}/out", "-q"])
            for s in sets:
                args += ["--set", s]
            cases.append(Case(f"override-{cid}-{cmd}", args, expect))
    return cases


# --------------------------------------------------------------------------- class 2: sensor data


def _layout(edit):
    """A copy of the box layout with ``edit(sensor_data_dir)`` applied."""
    def setup(root: Path, case: Path) -> None:
        shutil.copytree(root / "box", case / "data", ignore=shutil.ignore_patterns(".pfslam-cache"))
        edit(case / "data" / "sensor_data")
    return setup


def _rows(name: str, fn):
    def edit(sd: Path) -> None:
        rows = (sd / name).read_text().splitlines()
        (sd / name).write_text("\n".join(fn(rows)) + "\n")
    return edit


def _set_field(row: int, col: int, value: str):
    def fn(rows):
        f = rows[row - 1].split(",")
        f[col - 1] = value
        rows[row - 1] = ",".join(f)
        return rows
    return fn


def _shift_ticks(row: int, delta: int):
    """Every encoder row from ``row`` on with the left count moved by ``delta`` (one jump)."""
    def fn(rows):
        for i in range(row - 1, len(rows)):
            f = rows[i].split(",")
            f[1] = str(int(f[1]) + delta)
            rows[i] = ",".join(f)
        return rows
    return fn


KAIST = [  # (id, edit, expected)
    ("encoder-3-rows", _rows("encoder.csv", lambda r: r[:3]), ("encoder.csv:3", "too short")),
    ("fog-5-rows", _rows("fog.csv", lambda r: r[:5]), ("fog.csv:5", "too short")),
    ("encoder-gap", _rows("encoder.csv", lambda r: r[:50] + r[300:]), ("encoder.csv:51", "without a row")),
    ("encoder-back-200k", _rows("encoder.csv", _shift_ticks(100, -200_000)),
     ("encoder.csv:100", "jumps by -199,9", "ticks in 10 ms")),
    ("encoder-jump-1e9", _rows("encoder.csv", _shift_ticks(120, 10 ** 9)),
     ("encoder.csv:120", "jumps by +1,000,000,0", "max_speed=60")),
    ("encoder-int64-overflow", _rows("encoder.csv", _set_field(7, 2, "99999999999999999999")),
     ("encoder.csv:7", "int64")),
    ("encoder-float-count", _rows("encoder.csv", _set_field(9, 3, "1.5")),
     ("encoder.csv:9", "column 3", "integer")),
    ("encoder-text", _rows("encoder.csv", _set_field(4, 2, "abc")), ("encoder.csv:4", "non-numeric")),
    ("encoder-columns", _rows("encoder.csv", _set_field(6, 3, "1,2")), ("encoder.csv:6", "columns")),
    ("encoder-time-back", _rows("encoder.csv", lambda r: r[:10] + [r[8]] + r[11:]),
     ("encoder.csv:11", "earlier than")),
    ("encoder-seconds", _rows("encoder.csv", _set_field(1, 1, "1.0")), ("encoder.csv:1", "integer")),
    ("lidar-negative", _rows("lidar.csv", _set_field(12, 30, "-1.5")), ("lidar.csv:12", "negative range")),
    ("lidar-float32-overflow", _rows("lidar.csv", _set_field(3, 5, "1e39")), ("lidar.csv:3", "float32")),
    ("lidar-float64-overflow", _rows("lidar.csv", _set_field(5, 5, "1e400")), ("lidar.csv:5", "non-finite")),
    ("lidar-nan", _rows("lidar.csv", _set_field(8, 9, "nan")), ("lidar.csv:8", "non-finite")),
    ("lidar-short-row", _rows("lidar.csv", lambda r: r[:4] + [r[4].rsplit(",", 1)[0]] + r[5:]),
     ("lidar.csv:5", "columns")),
    ("fog-text", _rows("fog.csv", _set_field(33, 4, "x")), ("fog.csv:33", "non-numeric")),
    ("fog-missing", lambda sd: (sd / "fog.csv").unlink(), ("fog.csv", "missing file")),
    ("lidar-directory", lambda sd: ((sd / "lidar.csv").unlink(), (sd / "lidar.csv").mkdir()),
     ("lidar.csv", "directory")),
    ("encoder-empty", lambda sd: (sd / "encoder.csv").write_text(""), ("encoder.csv", "no data rows")),
]


def _carmen(text: str | bytes, name: str = "x.log"):
    def setup(root: Path, case: Path) -> None:
        (case / name).write_bytes(text if isinstance(text, bytes) else text.encode())
    return setup


def _corrupt_gzip() -> bytes:
    raw = bytearray(gzip.compress(carmen_log(40).encode()))
    raw[40:60] = b"\xff" * 20  # the deflate stream, not the header
    return bytes(raw)


CARMEN = [  # (id, file name, content, expected)
    ("negative-range", "x.log", carmen_log(12, ranges=[2.0] * 90 + [-0.5] + [2.0] * 89),
     ("x.log:2", "negative range -0.5")),
    ("corrupt-gzip", "x.log.gz", _corrupt_gzip(), ("x.log.gz", "corrupt")),
    ("truncated-gzip", "x.log.gz", gzip.compress(carmen_log(40).encode())[:-30], ("x.log.gz", "corrupt")),
    ("range-beyond-float64", "x.log", carmen_log(12, bad_line="FLASER 180 " + "1e400 " * 180
                                                  + "0 0 0 0 0 0 1 h 1\nODOM 1e999 0 0 0 0 0 1 h 1"),
     ("x.log:6", "non-finite")),
    ("two-bad-lines", "x.log", carmen_log(12, bad_line="ODOM zz 0 0 0 0 0 1 h 1\nFLASER 18x 1"),
     ("x.log:6", "ODOM values", "next line is malformed too")),
    ("beam-count", "x.log", carmen_log(12, bad_line="FLASER 2 1 1 0 0 0 0 0 0 1 h 1\n"
                                                    "FLASER 2 1 1 0 0 0 0 0 0 1 h 1"),
     ("x.log:6", "2 beams", "next line is malformed too")),
    ("no-laser", "x.log", "ODOM 0 0 0 0 0 0 1 h 1\nODOM 1 0 0 0 0 0 2 h 2\n", ("x.log", "no FLASER")),
]


def _data_cases() -> list[Case]:
    cases = []
    for cid, edit, expect in KAIST:
        setup = _layout(edit)
        cases += [
            Case(f"kaist-{cid}-data", ["run", "{root}/kbox.yaml", "--data", "{case}/data", "--out",
                                       "{case}/out", "-q"], expect, setup),
            Case(f"kaist-{cid}-set", ["run", "{root}/kbox.yaml", "--set", "dataset.name=kaist", "--set",
                                      "dataset.params.path={case}/data", "--out", "{case}/out", "-q"],
                 expect, setup),
            Case(f"kaist-{cid}-texture", ["texture", "{root}/kbox.yaml", "--data", "{case}/data",
                                          "--out", "{case}/out", "-q"], expect, setup),
        ]
    for cid, name, text, expect in CARMEN:
        setup = _carmen(text, name)
        cases += [
            Case(f"carmen-{cid}-set", ["run", "{root}/carmen.yaml", "--set",
                                       f"dataset.params.path={{case}}/{name}", "--out", "{case}/out",
                                       "-q"], expect, setup),
            Case(f"carmen-{cid}-data", ["run", "{root}/carmen.yaml", "--data", f"{{case}}/{name}",
                                        "--out", "{case}/out", "-q"], expect, setup),
        ]
    return cases


# --------------------------------------------------------------------------- class 3: resources


def _resource_cases() -> list[Case]:
    run = ["run", "{root}/kbox.yaml", "--data", "{root}/box", "--out", "{case}/out", "-q"]
    no_speed = _layout(_rows("encoder.csv", _shift_ticks(120, 10 ** 9)))
    return [
        Case("memory-tiny-resolution", run + ["--set", "mapper.params.resolution=1e-7"],
             ("mapper.params.resolution=1e-07", "tile table", "memory limit")),
        Case("memory-small-resolution-limit", run + ["--set", "mapper.params.resolution=0.001",
                                                    "--max-memory", "64MiB"],
             ("mapper.params.resolution=0.001", "64.0 MiB")),
        Case("memory-limit-1MiB", run + ["--max-memory", "1MiB"],
             ("mapper.params.resolution=0.1", "scan at t=", "1.0 MiB")),
        Case("memory-encoder-jump-unchecked",
             ["run", "{root}/kbox.yaml", "--data", "{case}/data", "--set",
              "dataset.params.max_speed=null", "--set", "max_scans=40", "--out", "{case}/out", "-q"],
             ("mapper.params.resolution=0.1", "scan at t=", "memory limit"), no_speed),
        Case("memory-sim-truth-grid", ["run", "default", "--set", "dataset.params.preset=tiny",
                                       "--set", "dataset.params.truth_resolution=1e-6", "--set",
                                       "dataset.params.cache_dir={case}/cache", "--out", "{case}/out",
                                       "-q"], ("dataset.params.truth_resolution=1e-06", "true grid")),
        Case("memory-sim-texture-grid", ["run", "default", "--set", "dataset.params.preset=tiny",
                                         "--set", "dataset.params.texture_resolution=0.02",
                                         "--set", "dataset.params.cache_dir={case}/cache",
                                         "--max-memory", "1MiB", "--out", "{case}/out", "-q"],
             ("dataset.params.t", "true grid")),
        Case("max-memory-garbage", run + ["--max-memory", "lots"], ("--max-memory 'lots'", "expected a size")),
        Case("max-memory-zero", run + ["--max-memory", "0"], ("--max-memory '0'", "positive")),
        Case("max-memory-percent", run + ["--max-memory", "250%"], ("--max-memory '250%'", "(0, 100]")),
        Case("max-memory-texture", ["texture", "{root}/kbox.yaml", "--data", "{root}/box",
                                    "--max-memory", "1KiB", "--out", "{case}/out", "-q"],
             ("mapper.params.resolution", "1.0 KiB")),
    ]


# --------------------------------------------------------------------------- class 4: mistakes


def _file(name: str, text: str = "x"):
    def setup(root: Path, case: Path) -> None:
        (case / name).write_text(text)
    return setup


def _dirs(*names: str):
    def setup(root: Path, case: Path) -> None:
        for n in names:
            (case / n).mkdir(parents=True)
        if "d/param" in names:
            shutil.copytree(root / "box" / "param", case / "d" / "param", dirs_exist_ok=True)
    return setup


def _mistake_cases() -> list[Case]:
    run = ["run", "{root}/kbox.yaml", "--data", "{root}/box", "-q"]
    return [
        Case("out-existing-file", run + ["--out", "{case}/f"], ("--out", "not a directory"), _file("f")),
        Case("out-under-a-file", run + ["--out", "{case}/f/run"], ("--out", "cannot create"), _file("f")),
        Case("out-in-proc", run + ["--out", "/proc/pfslam-run"], ("--out /proc/pfslam-run", "cannot create")),
        Case("out-finished-run", run + ["--out", "{root}/done"], ("done", "holds a run (status: complete)",
                                                                  "--force")),
        Case("out-not-empty", run + ["--out", "{case}"], ("is not empty",), _file("notes.txt")),
        Case("data-missing", ["run", "--data", "{case}/nothing", "-q"], ("nothing", "no such file or directory")),
        Case("data-missing-with-config", ["run", "{root}/kbox.yaml", "--data", "{case}/nothing", "-q"],
             ("nothing", "no such file or directory")),
        Case("data-only-param", ["run", "--data", "{case}/d", "-q"],
             ("d: a KAIST layout without sensor_data/encoder.csv", "lidar.csv"), _dirs("d/param")),
        Case("data-only-sensor-data", ["run", "--data", "{case}/d", "-q"],
             ("d: a KAIST layout without param/",), _dirs("d/sensor_data")),
        Case("data-unknown-file", ["run", "--data", "{case}/f.txt", "-q"],
             ("f.txt", "no dataset plugin recognizes"), _file("f.txt")),
        Case("resume-missing", ["run", "--resume", "{case}/nothing"], ("nothing", "no such run directory")),
        Case("resume-complete", ["run", "--resume", "{root}/done"], ("done", "the run is complete")),
        Case("resume-not-a-run", ["run", "--resume", "{case}"], ("not a run directory",)),
        Case("resume-with-config", ["run", "{root}/kbox.yaml", "--resume", "{root}/done"],
             ("--resume continues a run with its own config",)),
        Case("config-missing", ["validate", "{case}/nope.yaml"], ("nope.yaml", "no such config file")),
        Case("config-directory", ["validate", "{case}/dir"], ("dir", "directory"), _dirs("dir")),
        Case("eval-missing", ["eval", "{case}/a.tum", "{case}/b.tum"], ("a.tum",)),
    ]


# --------------------------------------------------------------------------- class 5: FIFOs


def _fifo(rel: str, layout: bool = False):
    def setup(root: Path, case: Path) -> None:
        if layout:
            shutil.copytree(root / "box", case / "data", ignore=shutil.ignore_patterns(".pfslam-cache"))
        p = case / rel
        if p.exists():
            p.unlink()
        p.parent.mkdir(parents=True, exist_ok=True)
        os.mkfifo(p)
    return setup


def _fifo_cases() -> list[Case]:
    out = ["--out", "{case}/out", "-q"]
    kaist = ["run", "{root}/kbox.yaml", "--data", "{case}/data"] + out
    return [
        Case("fifo-config-validate", ["validate", "{case}/c.yaml"], ("c.yaml", "FIFO"), _fifo("c.yaml"),
             subprocess=True),
        Case("fifo-config-run", ["run", "{case}/c.yaml"] + out, ("c.yaml", "FIFO"), _fifo("c.yaml"),
             subprocess=True),
        Case("fifo-extends", ["validate", "{case}/c.yaml"], ("p.yaml", "FIFO"),
             lambda r, c: (_fifo("p.yaml")(r, c), (c / "c.yaml").write_text("extends: p.yaml\n")),
             subprocess=True),
        Case("fifo-encoder", kaist, ("encoder.csv", "FIFO"), _fifo("data/sensor_data/encoder.csv", True),
             subprocess=True),
        Case("fifo-lidar", kaist, ("lidar.csv", "FIFO"), _fifo("data/sensor_data/lidar.csv", True),
             subprocess=True),
        Case("fifo-calibration", kaist, ("EncoderParameter.txt", "FIFO"),
             _fifo("data/param/EncoderParameter.txt", True), subprocess=True),
        Case("fifo-carmen-set", ["run", "{root}/carmen.yaml", "--set", "dataset.params.path={case}/x.log"]
             + out, ("x.log", "FIFO"), _fifo("x.log"), subprocess=True),
        Case("fifo-carmen-data", ["run", "--data", "{case}/x.log"] + out, ("x.log", "FIFO", "expected a data set"),
             _fifo("x.log"), subprocess=True),
        Case("fifo-breezy", ["run", "breezy-mines", "--set", "dataset.params.path={case}/x.dat"] + out,
             ("x.dat", "FIFO"), _fifo("x.dat"), subprocess=True),
        Case("fifo-rosbag", ["run", "rosbag", "--set", "dataset.params.path={case}/x.bag"] + out,
             ("x.bag", "not a ROS bag"), _fifo("x.bag"), subprocess=True),
        Case("fifo-sweep-spec", ["sweep", "{case}/s.yaml", "-q"], ("s.yaml", "FIFO"), _fifo("s.yaml"),
             subprocess=True),
    ]


CASES = _config_cases() + _data_cases() + _resource_cases() + _mistake_cases() + _fifo_cases()


def test_the_catalogue_is_large_enough():
    assert len(CASES) >= 150, len(CASES)
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_catalogue(case: Case, base: Path, tmp_path: Path, monkeypatch):
    monkeypatch.setenv("PFSLAM_CACHE_DIR", str(tmp_path / "cache"))
    run_case(base, tmp_path, case)


# --------------------------------------------------------------------------- beyond one line


def test_debug_shows_the_traceback_of_a_known_error(base, tmp_path):
    res = runner.invoke(make_app(), ["--debug", "run", "--data", str(tmp_path / "nothing"), "-q"])
    assert res.exit_code == 2
    assert "Traceback" in res.output and "ConfigError" in res.output
    assert res.output.count("error: --data") == 1  # the line itself, once


def test_force_replaces_a_finished_run_only_when_complete(base, tmp_path):
    done = tmp_path / "done"
    shutil.copytree(base / "done", done)
    before = snapshot(done)
    bad = runner.invoke(make_app(), ["run", str(base / "kbox.yaml"), "--data", str(base / "box"),
                                     "--set", "mapper.params.resolution=1e-7", "--out", str(done),
                                     "--force", "-q"])
    assert bad.exit_code == 2 and "mapper.params.resolution" in bad.output
    assert snapshot(done) == before  # the failed replacement left the old run whole
    assert not any(p.name.startswith(".done.partial") for p in tmp_path.iterdir())


def test_plausible_data_passes_its_checks(base, tmp_path):
    """The checks refuse implausible logs only: the box drive (2 m/s) and a tiny CARMEN log pass."""
    res = runner.invoke(make_app(), ["run", str(base / "carmen.yaml"), "--set",
                                     f"dataset.params.path={base / 'ok.log'}", "--out",
                                     str(tmp_path / "c"), "-q"])
    assert res.exit_code == 0, res.output
    traj = np.loadtxt(tmp_path / "c" / "trajectory.tum")
    assert traj.shape[0] == 12
