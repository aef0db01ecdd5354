"""Hashes of the outputs that a behaviour-preserving change must leave bit-identical.

Runs each case through ``pfslam run`` (the CLI, as a user would) and prints, or writes as JSON,
the SHA-256 of ``trajectory.tum`` and ``map.npy``. Compare two checkouts:

    python tools/identical.py --json before.json          # on the old commit
    python tools/identical.py --json after.json --compare before.json

The CARMEN case needs the shared data (``PFSLAM_SHARED_DATA`` or ../shared/data) and is skipped
with a note when it is absent.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def shared_data() -> Path | None:
    env = os.environ.get("PFSLAM_SHARED_DATA")
    for cand in ([Path(env)] if env else []) + [HERE.parent / "shared" / "data"]:
        if cand.is_dir():
            return cand
    return None


def cases() -> dict[str, list[str]]:
    out = {
        "default-tiny": ["default", "--set", "dataset.params.preset=tiny"],
        "degraded-tiny": ["sim-degraded", "--set", "dataset.params.preset=tiny"],
    }
    data = shared_data()
    if data is not None:
        log = data / "carmen_radish_corrected" / "intel-corrected.log.gz"
        # configs/carmen.yaml with the 3 deg yaw damping of the case's first baselines
        out["carmen-intel-n30"] = ["carmen", "--set", f"dataset.params.path={log}",
                                   "--set", "particles=30", "--set", "seed=0",
                                   "--set", "observation.params.prior_yaw_deg=3.0"]
    return out


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_case(args: list[str], out: Path) -> dict[str, str]:
    cmd = [sys.executable, "-m", "pfslam.cli", "run", *args, "--out", str(out), "-q"]
    subprocess.run(cmd, check=True, cwd=HERE)
    return {name: sha(out / name) for name in ("trajectory.tum", "map.npy")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the hashes here")
    ap.add_argument("--compare", type=Path, help="hashes to compare against (exit 1 on a difference)")
    ap.add_argument("--only", nargs="*", help="case names to run")
    a = ap.parse_args()
    hashes: dict[str, dict[str, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, args in cases().items():
            if a.only and name not in a.only:
                continue
            hashes[name] = run_case(args, Path(tmp) / name)
            print(name, hashes[name]["trajectory.tum"][:16], hashes[name]["map.npy"][:16], flush=True)
    if shared_data() is None:
        print("carmen-intel-n30: skipped (no shared data: set PFSLAM_SHARED_DATA)")
    if a.json:
        a.json.write_text(json.dumps(hashes, indent=1) + "\n")
    if a.compare:
        ref = json.loads(a.compare.read_text())
        bad = [f"{c}/{f}" for c in hashes for f in hashes[c] if ref.get(c, {}).get(f) != hashes[c][f]]
        for b in bad:
            print("DIFFERS:", b)
        print("identical" if not bad else f"{len(bad)} outputs differ")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
