"""Time of the merge on a generated reef of Stetten's size, and where it goes.

A generated reef (``oysterflow.synth.reef``, 10 % fragments) of --n outlines
gets its 2D central lines (the baseline, measured in the same run), a tile
table made of them, and then the merge of :mod:`oysterflow.reef` with the
length intervals (``metrics.uncertainty_draws`` redrawn outlines per shell).
Prints the merge's time and, timed apart, its parts: the redrawing of the
outlines (:func:`oysterflow.uncertainty.perturb`), the 2D central lines of the
redrawn outlines, and the merge without intervals (attributes, Feret length,
metrics), each as a ratio to the baseline.

Run: ``.venv/bin/python benchmarks/merge_speed.py [--n 10284] [--draws 4]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pyarrow as pa

from oysterflow import reef, synth, uncertainty
from oysterflow.centerline import centerlines
from oysterflow.outlines import Outlines


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=10284)
    parser.add_argument("--draws", type=int, default=uncertainty.DRAWS)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    r = synth.reef(args.n, seed=args.seed, fragment_share=0.1)
    polygons = np.asarray(r["outline"], dtype=object)
    vertices = np.mean([len(p.exterior.coords) for p in polygons])
    print(f"{args.n} outlines, {vertices:.0f} vertices each on average, "
          f"{args.draws} draws")

    t0 = time.perf_counter()
    lines = centerlines(polygons)
    t_lines = time.perf_counter() - t0
    print(f"baseline, the 2D central lines of the outlines: {t_lines:.1f} s")

    table = pa.table({"shell_id": r["shell_id"], "status": lines["status"],
                      "length_2d": lines["length_2d"], "max_width": lines["max_width"]})
    outlines = Outlines(ids=r["shell_id"], polygons=polygons,
                        status=np.full(args.n, "ok", dtype=object),
                        flags=np.full(args.n, "", dtype=object),
                        attributes={"complete": np.where(r["complete"], "complete",
                                                         "fragment")})
    timed = {}
    for draws in (args.draws, 0):
        settings = reef.Settings(complete_field="complete", uncertainty_draws=draws)
        t0 = time.perf_counter()
        reef.shells_table(table, lines["geometry"], settings, outlines)
        timed[draws] = time.perf_counter() - t0
    t0 = time.perf_counter()
    redrawn = [uncertainty.perturb(polygons, settings.digitising_error, [0, k])
               for k in range(args.draws)]
    t_redraw = time.perf_counter() - t0
    t0 = time.perf_counter()
    centerlines(np.concatenate(redrawn))
    t_redrawn_lines = time.perf_counter() - t0
    t_merge = timed[args.draws]
    print(f"merge: {t_merge:.1f} s = {t_merge / t_lines:.1f}x the baseline")
    for name, value in (("redrawing the outlines", t_redraw),
                        ("2D lines of the redrawn outlines", t_redrawn_lines),
                        ("the merge without intervals", timed[0])):
        print(f"  {name}: {value:.1f} s = {value / t_lines:.2f}x the baseline")

if __name__ == "__main__":
    main()
