"""The dry run on a Stetten-sized reef: 10,284 outlines over 100 LAZ files.

`snakemake -n` checks the inputs before any job (oysterflow.preflight: every
cloud header, the CRS policy, the extents, the ids). This prints how long the
dry run takes, with the tile index missing (it is computed at parse time) and
current, against the same dry run of the code at a baseline git revision
(``--baseline``, extracted with `git archive`), alternating the two, and the
preflight alone in process.

Run:  .venv/bin/python benchmarks/dry_run.py [--baseline REV] [--repeat 3]

The reef is generated once (about 4 minutes) and cached in --reef.
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def generate(reef: Path) -> None:
    if (reef / "outlines.gpkg").exists() and len(list(reef.glob("cloud_*.laz"))) == 100:
        return
    subprocess.run([str(BIN / "oysterflow"), "demo", "--out-dir", str(reef), "--n-shells",
                    "10284", "--n-files", "100", "--density", "0.2"], check=True)


def dry_run(code: Path, workdir: Path, config: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(code / "src"))
    t0 = time.perf_counter()
    proc = subprocess.run([str(BIN / "snakemake"), "-s", str(code / "Snakefile"), "-n",
                           "--directory", str(workdir), "--configfile", str(config)],
                          capture_output=True, text=True, env=env)
    took = time.perf_counter() - t0
    if proc.returncode != 0 or "tile " not in proc.stdout:
        raise SystemExit(f"dry run failed in {workdir}:\n{proc.stdout[-2000:]}"
                         f"{proc.stderr[-2000:]}")
    return took


def make_index(code: Path, workdir: Path, config: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(code / "src"))
    subprocess.run([str(BIN / "snakemake"), "results/tiles.parquet", "-s",
                    str(code / "Snakefile"), "--cores", "1", "--directory", str(workdir),
                    "--configfile", str(config)], check=True, capture_output=True, env=env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reef", type=Path, default=Path("/tmp/oysterflow-bench-dryrun"))
    parser.add_argument("--baseline", default="ce9621a", help="git revision to compare with")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    generate(args.reef)
    tmp = Path(tempfile.mkdtemp(prefix="dryrun-"))
    try:
        base = tmp / "baseline"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        config = tmp / "reef.yaml"
        config.write_text(f"outlines: {args.reef}/outlines.gpkg\n"
                          f"points: '{args.reef}/cloud_*.laz'\nreference: null\n")
        codes = {"baseline": base, "this code": ROOT}
        times = {(name, state): [] for name in codes for state in ("missing", "current")}
        for _ in range(args.repeat):
            for name, code in codes.items():
                work = tmp / ("run-" + name.replace(" ", "_"))
                shutil.rmtree(work, ignore_errors=True)
                work.mkdir()
                times[name, "missing"].append(dry_run(code, work, config))
        for name, code in codes.items():
            make_index(code, tmp / ("run-" + name.replace(" ", "_")), config)
        for _ in range(args.repeat):
            for name, code in codes.items():
                times[name, "current"].append(dry_run(code, tmp / ("run-" + name.replace(" ", "_")),
                                                      config))
        sys.path.insert(0, str(ROOT / "src"))
        from oysterflow import preflight

        files = sorted(glob.glob(f"{args.reef}/cloud_*.laz"))
        t0 = time.perf_counter()
        checked = preflight.check(args.reef / "outlines.gpkg", files)
        alone = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{checked.n_outlines:,} outlines, {checked.n_files} LAZ files, "
          f"{checked.n_points:,} points; median of {args.repeat}, baseline {args.baseline}")
    for state in ("missing", "current"):
        b = statistics.median(times["baseline", state])
        n = statistics.median(times["this code", state])
        print(f"snakemake -n, tile index {state:8s} baseline {b:5.2f} s   this code "
              f"{n:5.2f} s   ratio {n / b:4.2f}")
    print(f"preflight alone, in process (imports included): {alone:5.2f} s")


if __name__ == "__main__":
    main()
