"""A rebuild's cost, command by command, for two source trees on the same kept run.

Takes a run folder that ``reef_scale.py --keep`` left (by default the whole
reef's, ``/tmp/oysterflow-reef-scale/run-1-1``: 10,284 outlines and more),
and for each source tree given (a folder with ``Snakefile`` and ``src/``:
this checkout, and e.g. an export of main), ``--repeat`` times and in turn:
copies the run (the point store linked, never written: the rebuild reads it),
appends 10 outlines to the copy's outline file as ``reef_scale.py`` does, and
runs ``snakemake --cores 2`` with that tree's Snakefile and its ``src`` first
on ``PYTHONPATH``. Prints each rebuild's wall and CPU time (the children's,
``getrusage``), the CPU of each ``oysterflow`` command (sampled with psutil),
Snakemake's own share (the rest), the load average, and when each command's
jobs ran (first seen to last seen, from the start of ``snakemake``); then
whether the trees' ``shells.parquet``, ``reef_summary.csv`` and
``carbonate.csv`` are equal, column by column.

The kept run folder is only read. The copies go to ``--work-dir``.

Run: ``.venv/bin/python benchmarks/rebuild_cost.py --trees /tmp/main-export .
[--run-dir DIR] [--repeat 3]`` (``git archive main | tar -x -C /tmp/main-export``
makes the export).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reef_scale import append_outlines, children_cpu, run_workflow  # noqa: E402

RESULTS = ("shells.parquet", "reef_summary.csv", "carbonate.csv")


def clone(run_dir: Path, out: Path) -> None:
    """A copy of a kept run; the point store's parts are hard links (read only)."""
    store = Path("results") / "store"
    shutil.copytree(run_dir, out, symlinks=True,
                    ignore=lambda d, names: ["store"] if Path(d) == run_dir / "results" else [])
    (out / store).mkdir()
    for part in (run_dir / store).iterdir():
        os.link(part, out / store / part.name)


def rebuild(tree: Path, run: Path) -> dict:
    """The rebuild of ``run`` with ``tree``'s code: wall, CPU and CPU per command."""
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), children_cpu()
    wall, _, sampler = run_workflow(run, run / "config.yaml", tree / "Snakefile", env)
    cpu = children_cpu() - c0
    commands = {c: sampler.command_cpu(c) for c in sorted(sampler.seen)}
    jobs = {c: len(sampler.seen[c][3]) for c in commands}
    # each command's first and last time seen, s from the start of snakemake
    phases = {c: (first - t0, last - t0) for c, (first, last, _, _)
              in sorted(sampler.seen.items(), key=lambda kv: kv[1][0])}
    return {"wall": wall, "cpu": cpu, "commands": commands, "jobs": jobs, "load": load,
            "snakemake": cpu - sum(commands.values()), "phases": phases}


def equal_tables(a: Path, b: Path) -> str:
    """Whether two runs' result tables are equal, every column (NaN equal to NaN)."""
    import pyarrow.csv
    import pyarrow.parquet as pq

    out = []
    for name in RESULTS:
        read = pq.read_table if name.endswith(".parquet") else pyarrow.csv.read_csv
        ta, tb = read(a / "results" / name), read(b / "results" / name)
        if ta.column_names != tb.column_names or ta.num_rows != tb.num_rows:
            out.append(f"{name}: columns or rows differ")
            continue
        differ = [c for c in ta.column_names if not _same(ta.column(c), tb.column(c))]
        out.append(f"{name}: {ta.num_rows} rows, {len(ta.column_names)} columns, "
                   + (f"differ: {differ}" if differ else "all equal"))
    return "; ".join(out)


def _same(a, b) -> bool:
    a, b = a.to_numpy(zero_copy_only=False), b.to_numpy(zero_copy_only=False)
    if a.dtype.kind == "f" and b.dtype.kind == "f":
        return np.array_equal(a, b, equal_nan=True)
    return a.tolist() == b.tolist()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trees", type=Path, nargs="+", required=True,
                        help="source trees (Snakefile and src/), run in turn")
    parser.add_argument("--run-dir", type=Path,
                        default=Path("/tmp/oysterflow-reef-scale/run-1-1"))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--work-dir", type=Path, default=None,
                        help="where the copies go (default: a temporary folder)")
    args = parser.parse_args()
    trees = [t.resolve() for t in args.trees]
    with tempfile.TemporaryDirectory(dir=args.work_dir) as tmp:
        print(f"rebuilds of copies of {args.run_dir} after appending 10 outlines", flush=True)
        runs = {t: [] for t in trees}
        for k in range(args.repeat):
            for i, tree in enumerate(trees):
                run = Path(tmp) / f"run-{k}-{i}"
                clone(args.run_dir, run)
                append_outlines(run / "outlines.gpkg")
                r = rebuild(tree, run)
                runs[tree].append(r)
                shown = ", ".join(f"{c} {v:.2f}" + (f" ({r['jobs'][c]} jobs)"
                                                    if r["jobs"][c] > 1 else "")
                                  for c, v in r["commands"].items())
                print(f"  {tree}: {r['wall']:.1f} s, {r['cpu']:.1f} CPU-s (load "
                      f"{r['load']:.1f}): {shown}, snakemake {r['snakemake']:.2f} CPU-s",
                      flush=True)
                print("    phases (s from the start): " + ", ".join(
                    f"{c} {a:.1f}-{b:.1f}" for c, (a, b) in r["phases"].items()))
            for i, tree in enumerate(trees[1:], 1):
                print(f"  tables of {tree} against {trees[0]}: "
                      f"{equal_tables(Path(tmp) / f'run-{k}-0', Path(tmp) / f'run-{k}-{i}')}")
            for i in range(len(trees)):
                shutil.rmtree(Path(tmp) / f"run-{k}-{i}")
        print("median (min-max) of the rebuilds:")
        for tree, rs in runs.items():
            def stat(values):
                return f"{np.median(values):.2f} ({min(values):.2f}-{max(values):.2f})"

            names = sorted({c for r in rs for c in r["commands"]})
            print(f"  {tree}: wall {stat([r['wall'] for r in rs])} s, CPU "
                  f"{stat([r['cpu'] for r in rs])} CPU-s; snakemake "
                  f"{stat([r['snakemake'] for r in rs])}; "
                  + ", ".join(f"{c} {stat([r['commands'].get(c, 0.0) for r in rs])}"
                              for c in names))


if __name__ == "__main__":
    main()
