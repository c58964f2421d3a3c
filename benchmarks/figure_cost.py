"""Each figure job's cost at the Stetten count of shells, against its start-up.

Takes the results of a reef_scale.py run (``--keep``; by default the 1/4 reef,
2571 shells), copies its shells, outlines and tiles side by side ``--copies``
times (4: 10,284 shells, Stetten's count), and runs each figure as the
workflow does (one ``oysterflow plots --figure NAME`` process, with the rule's
``OMP_NUM_THREADS=1``). Prints each job's wall and CPU time, and the CPU of a
figure job's start-up alone (the interpreter and the command's imports),
measured in the same run. ``--copies 1`` on the whole reef's kept run
(``--run-dir /tmp/oysterflow-reef-scale/run-1-1``) times its own shells.

Run: ``.venv/bin/python benchmarks/figure_cost.py [--run-dir DIR] [--copies 4]``
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PYTHON = Path(sys.executable)
OYSTERFLOW = str(PYTHON.with_name("oysterflow"))
FIGURE_INPUTS = {"reef_map": ("outlines", "tiles"), "qa_gallery": ("outlines",)}


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


# as the plots rule runs them (workflow/rules/reef.smk)
ENV = dict(os.environ, MPLBACKEND="Agg", OMP_NUM_THREADS="1")


def timed(cmd) -> tuple[float, float]:
    """Wall and CPU time of a command (it must succeed), in the rule's environment."""
    t0, c0 = time.perf_counter(), children_cpu()
    subprocess.run(cmd, check=True, capture_output=True, env=ENV)
    return time.perf_counter() - t0, children_cpu() - c0


def _shifted(geometry, dx):
    import shapely

    return shapely.transform(geometry, lambda c: c + [dx, 0.0, 0.0][:c.shape[1]],
                             include_z=True)


def replicate(run_dir: Path, copies: int, out: Path) -> int:
    """The run's shells, outlines and tiles, ``copies`` times side by side."""
    import pyarrow as pa
    import pyogrio.raw
    import shapely

    from oysterflow import geoparquet

    table, geometry, crs = geoparquet.read(run_dir / "results" / "shells.parquet")
    meta, _, wkb, fields = pyogrio.raw.read(run_dir / "outlines.gpkg")
    polygons = shapely.from_wkb(wkb)
    xmin, _, xmax, _ = shapely.total_bounds(polygons)
    width = float(xmax - xmin) + 1.0
    ids = table.column("shell_id").to_numpy()
    step = int(ids.max()) + 1
    names = list(meta["fields"])
    id_column = names.index("shell_id")
    tables, lines, shapes, columns = [], [], [], [[] for _ in fields]
    for k in range(copies):
        tables.append(table.set_column(table.column_names.index("shell_id"), "shell_id",
                                       pa.array(ids + k * step)))
        lines.append(_shifted(geometry, k * width))
        shapes.append(_shifted(polygons, k * width))
        for c, f in enumerate(fields):
            columns[c].append(f + k * step if c == id_column else f)
    merged = pa.concat_tables(tables)
    geoparquet.write(out / "shells.parquet",
                     {n: merged.column(n).to_numpy(zero_copy_only=False)
                      for n in merged.column_names if n != "geometry"},
                     np.concatenate(lines), crs)
    pyogrio.raw.write(out / "outlines.gpkg", shapely.to_wkb(np.concatenate(shapes)),
                      [np.concatenate(c) for c in columns], names,
                      layer=meta.get("layer_name") or "outlines", driver="GPKG",
                      geometry_type="Polygon", crs=meta["crs"])
    tiles, boxes, _ = geoparquet.read(run_dir / "results" / "tiles.parquet")
    keep = {n: tiles.column(n).to_numpy(zero_copy_only=False)
            for n in tiles.column_names if n != "geometry"}
    rows = {n: np.concatenate([v] * copies) for n, v in keep.items()}
    rows["tile"] = np.concatenate([[f"{t}_{k}" for t in keep["tile"]] for k in range(copies)])
    geoparquet.write(out / "tiles.parquet", rows,
                     np.concatenate([_shifted(boxes, k * width) for k in range(copies)]), crs)
    return len(merged)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path,
                        default=Path("/tmp/oysterflow-reef-scale/run-1-4"))
    parser.add_argument("--copies", type=int, default=4)
    args = parser.parse_args()
    import oysterflow
    from oysterflow.cli.plots import FIGURES

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        n = replicate(args.run_dir, args.copies, out)
        print(f"code of {Path(oysterflow.__file__).parent}")
        # what every figure job imports (the map and the gallery also pyogrio)
        startup = [timed([str(PYTHON), "-c", "import oysterflow.cli; "
                          "oysterflow.cli.hide_unused_imports(); "
                          "import oysterflow.cli.plots, oysterflow.plots"])[1]
                   for _ in range(3)]
        print(f"{n} shells ({args.copies} copies of {args.run_dir}); load average "
              f"{os.getloadavg()[0]:.1f}")
        print(f"start-up of a figure job (interpreter and imports): "
              f"{np.median(startup):.2f} CPU-s")
        total = 0.0
        for name in FIGURES:
            cmd = [OYSTERFLOW, "plots", str(out / "shells.parquet"), "--out-dir",
                   str(out / "plots"), "--figure", name]
            for kind in FIGURE_INPUTS.get(name, ()):
                cmd += [f"--{kind}", str(out / ("outlines.gpkg" if kind == "outlines"
                                                else "tiles.parquet"))]
            wall, cpu = timed(cmd)
            total += cpu
            print(f"  {name:<20} {wall:6.2f} s  {cpu:5.2f} CPU-s")
        print(f"all {len(FIGURES)} figures: {total:.1f} CPU-s; load average "
              f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
