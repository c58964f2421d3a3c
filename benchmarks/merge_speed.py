"""Time of the merge on a generated reef of Stetten's size, and the tile jobs' share of it.

A generated reef (``oysterflow.synth.reef``, 10 % fragments) of --n outlines
gets its 2D central lines (the baseline, measured in the same run) and a tile
table made of them, with the ``length_spread`` column the tile jobs write
(:func:`oysterflow.tilejob.length_spread`, ``metrics.uncertainty_draws``
redrawn outlines per ok shell). Prints, wall and CPU time (all threads), each
as a ratio to the baseline:

* the redrawing the tile jobs do, in all and per shell;
* the merge of :mod:`oysterflow.reef` with the length intervals, which only
  combines the tiles' spreads, and without them (attributes, Feret length,
  metrics).

Run: ``.venv/bin/python benchmarks/merge_speed.py [--n 10284] [--draws 4]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pyarrow as pa

from oysterflow import reef, synth, tilejob, uncertainty
from oysterflow.centerline import centerlines
from oysterflow.outlines import Outlines


def timed(function, *args):
    """(result, wall s, CPU s) of ``function(*args)``."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = function(*args)
    return out, time.perf_counter() - t0, time.process_time() - c0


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

    lines, t_lines, c_lines = timed(centerlines, polygons)
    print(f"baseline, the 2D central lines of the outlines: {t_lines:.1f} s, "
          f"{c_lines:.1f} CPU-s")
    redrawing = uncertainty.Redrawing(uncertainty_draws=args.draws)
    spread, t_spread, c_spread = timed(tilejob.length_spread, polygons, lines["status"],
                                       None, redrawing)
    n_ok = int((lines["status"] == "ok").sum())
    print(f"tile jobs' redrawing ({n_ok} ok shells): {t_spread:.1f} s = "
          f"{t_spread / t_lines:.2f}x the baseline, {c_spread:.1f} CPU-s = "
          f"{c_spread / c_lines:.2f}x; {1e3 * c_spread / n_ok:.2f} CPU-ms per shell")

    table = pa.table({"shell_id": r["shell_id"], "status": lines["status"],
                      "length_2d": lines["length_2d"], "max_width": lines["max_width"],
                      **spread})
    outlines = Outlines(ids=r["shell_id"], polygons=polygons,
                        status=np.full(args.n, "ok", dtype=object),
                        flags=np.full(args.n, "", dtype=object),
                        attributes={"complete": np.where(r["complete"], "complete",
                                                         "fragment")})
    settings = reef.Settings(complete_field="complete")
    for name, of in (("merge", table), ("merge without intervals",
                                        table.drop_columns(list(spread)))):
        _, t, c = timed(reef.shells_table, of, lines["geometry"], settings, outlines)
        print(f"{name}: {t:.1f} s = {t / t_lines:.2f}x the baseline, {c:.1f} CPU-s = "
              f"{c / c_lines:.2f}x")


if __name__ == "__main__":
    main()
