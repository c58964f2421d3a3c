"""``oysterflow plots shells.parquet --out-dir DIR [--outlines ...] [--tiles ...]
[--evaluation DIR]``.

Writes the report's figures as PNG (names in :data:`oysterflow.figures.FIGURES`); the buffer
accuracy figure only with ``--evaluation`` (the folder written by
``oysterflow evaluate``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oysterflow import geoparquet, plots, reef
from oysterflow.cli import options
from oysterflow.errors import OysterflowError
from oysterflow.figures import EVALUATION_FIGURES, FIGURES


def add_arguments(parser):
    parser.add_argument("shells", help="merged shells GeoParquet (oysterflow merge)")
    parser.add_argument("--out-dir", required=True, help="folder for the PNG files")
    parser.add_argument("--outlines", default=None,
                        help="outline file, drawn on the map and in the QA gallery")
    options.add_outline_options(parser, "--outlines")
    parser.add_argument("--tiles", default=None,
                        help="tile index GeoParquet (oysterflow tiles), drawn on the map")
    parser.add_argument("--evaluation", default=None,
                        help="folder written by oysterflow evaluate (buffers.parquet)")
    parser.add_argument("--curved-threshold", type=float,
                        default=reef.Settings.curved_threshold,
                        help="the merge's rel_residual flag threshold, named in the legends "
                        "(config metrics: curved_threshold; default: %(default)s)")
    parser.add_argument("--bin-width", type=float, default=0.02,
                        help="size-frequency class width, m (default: %(default)s)")
    parser.add_argument("--figure", action="append", choices=FIGURES + EVALUATION_FIGURES,
                        default=None, help="draw only this figure (repeatable; the workflow "
                        "runs one job per figure)")


def read_shells(path):
    """Columns of a shells table as numpy arrays, geometry included."""
    table, geometry, _ = geoparquet.read(path)
    shells = {name: table.column(name).to_numpy(zero_copy_only=False)
              for name in table.column_names}
    for name in ("shell_id", "status", "length_2d"):
        if name not in shells:
            raise OysterflowError(f"{path} has no {name!r} column; is it oysterflow merge's "
                                  "shells table?")
    n = len(shells["shell_id"])
    for name in ("length_3d", "residual", "rel_residual", "azimuth", "area", "feret_length",
                 "yaw_to_bed"):
        shells.setdefault(name, np.full(n, np.nan))
    shells["geometry"] = geometry
    return shells


def run(args):
    import pyarrow.parquet as pq

    shells = read_shells(args.shells)
    outlines = None
    if args.outlines:
        from oysterflow.evaluate import match
        from oysterflow.outlines import read_outlines

        o = read_outlines(args.outlines, args.layer, args.id_field)
        index = match(shells["shell_id"], o.ids)
        outlines = np.where(index >= 0, o.polygons[np.maximum(index, 0)], None)
    tiles = tile_ids = None
    if args.tiles:
        table, tiles, _ = geoparquet.read(args.tiles)
        tile_ids = (table.column("tile").to_numpy(zero_copy_only=False)
                    if "tile" in table.column_names else None)
    figures = {
        "size_frequency": lambda: plots.size_frequency(plots.complete_only(shells, "length_2d"),
                                                       plots.complete_only(shells, "length_3d"),
                                                       args.bin_width),
        "length_2d_3d": lambda: plots.length_2d_3d(shells, args.curved_threshold),
        "residual_histogram": lambda: plots.residual_histogram(shells["residual"],
                                                               shells.get("overlap")),
        "residual_vs_area": lambda: plots.residual_vs_area(shells, args.curved_threshold),
        "azimuth_rose": lambda: plots.azimuth_rose(plots.complete_only(shells, "azimuth")),
        "reef_map": lambda: plots.reef_map(outlines, shells["geometry"],
                                           plots.shell_classes(shells), tiles, tile_ids,
                                           args.curved_threshold),
        "qa_gallery": lambda: plots.qa_gallery(shells, outlines),
        "feret_length": lambda: plots.feret_length(shells),
        "yaw_rose": lambda: plots.yaw_rose(plots.complete_only(shells, "azimuth"),
                                           plots.complete_only(shells, "yaw_to_bed")),
    }
    if args.evaluation:
        path = Path(args.evaluation) / "buffers.parquet"
        if not path.exists():
            raise OysterflowError(f"{path} not found; run oysterflow evaluate first")
        buffers = pq.read_table(path).to_pydict()
        figures["buffer_accuracy"] = lambda: plots.buffer_accuracy(buffers)
    if args.figure:
        missing = sorted(set(args.figure) - set(figures))
        if missing:
            raise OysterflowError(f"{missing[0]} needs --evaluation")
        figures = {name: figures[name] for name in args.figure}
    out = Path(args.out_dir)
    for name, draw in figures.items():
        plots.save(draw(), out / f"{name}.png")
    print(f"{len(figures)} figures written to {out}/: {', '.join(figures)}")
    return 0
