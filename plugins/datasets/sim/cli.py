"""The ``pfslam simulate`` command (typer; no ``from __future__ import annotations`` here, so typer
can read the ``Annotated`` parameters)."""

import shutil
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from pfslam.errors import ConfigError
from pfslam.plugins.datasets.sim.dataset import NoiseName, PresetName, gen_params_of, simulate_params


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return str(n)  # pragma: no cover


def add_simulate(app: typer.Typer) -> None:
    @app.command("simulate", context_settings={"help_option_names": ["-h", "--help"]})
    def simulate(
        out_dir: Annotated[Path, typer.Argument(help="Directory to write (must not exist, or be "
                                                "empty; see --force).")],
        preset: Annotated[PresetName, typer.Option("--preset", "-p", help="Size of the drive.")]
        = PresetName.city_loop,
        seed: Annotated[int, typer.Option("--seed", help="Seed of the world, route and noise.", min=0)] = 0,
        noise: Annotated[NoiseName, typer.Option("--noise", "-n", help="Noise profile.")] = NoiseName.kaist,
        set_: Annotated[Optional[list[str]], typer.Option(
            "--set", "-s", help="Another simulator parameter: KEY=VALUE, e.g. stereo_rate_hz=1, "
            "raw_stereo=true, noise_terms.fog_bias_deg_h=5 (repeatable).")] = None,
        force: Annotated[bool, typer.Option("--force", "-f", help="Replace OUT_DIR if it holds an "
                                            "earlier simulator output.")] = False,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or summary.")] = False,
    ) -> None:
        """Simulate a drive and write it in the KAIST / ECE276A layout with its ground truth."""
        from rich.console import Console
        from rich.table import Table

        from pfslam.plugins.datasets.sim.generate import generate

        params = simulate_params(preset.value, seed, noise.value, set_ or [])
        out = out_dir.expanduser()
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            if not force:
                raise ConfigError(f"{out}: exists and is not empty (use --force to replace an "
                                  "earlier simulator output)")
            if not (out / "sim.json").is_file():
                raise ConfigError(f"{out}: --force only replaces a simulator output (no sim.json here)")
            shutil.rmtree(out)
        t0 = time.perf_counter()
        try:
            rep = generate(out, gen_params_of(params), progress=None if not quiet else False)
        except ValueError as e:
            raise ConfigError(f"simulate: {e}") from None
        elapsed = time.perf_counter() - t0
        if quiet:
            typer.echo(f"{out}: {rep.counts['lidar']} scans, {_fmt_bytes(rep.total_bytes)}, "
                       f"{elapsed:.1f} s")
            return
        t = Table(title=f"pfslam simulate {params.preset} (seed {params.seed}, noise {params.noise})")
        t.add_column("part")
        t.add_column("size", justify="right")
        t.add_column("contents")
        c = rep.counts
        what = {
            "sensor_data": f"encoder.csv {c['encoder']} rows, fog.csv {c['fog']}, lidar.csv {c['lidar']}",
            "stereo_images": f"{c['stereo']} Bayer-BG pairs",
            "param": "the KAIST calibration",
            "ground_truth": "trajectory.tum/.csv, occupancy, texture, visible",
            "sim.json": "preset, seed, params, version",
        }
        for part, size in rep.sizes.items():
            t.add_row(part, _fmt_bytes(size), what.get(part, ""))
        t.add_row("total", _fmt_bytes(rep.total_bytes),
                  f"{rep.duration_s:.1f} s of driving, {rep.path_length_m:.0f} m")
        Console().print(t)
        steps = ", ".join(f"{k} {v:.1f} s" for k, v in rep.seconds.items() if k != "total")
        Console().print(f"wrote {out} in {elapsed:.1f} s ({steps})")
