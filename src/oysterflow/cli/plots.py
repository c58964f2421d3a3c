"""``oysterflow plots shells.parquet --out-dir DIR [--outlines ...] [--tiles ...]
[--evaluation DIR]``.

Writes the report's figures as PNG (names in :data:`oysterflow.figures.FIGURES`); the buffer
accuracy figure only with ``--evaluation`` (the folder written by
``oysterflow evaluate``). The workflow runs one job per figure: each reads
only what its figure draws (the central lines and the outlines only for the
map and the gallery, which reads the outlines of its own shells alone).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oysterflow import geoparquet, plots, reef
from oysterflow.cli import options
from oysterflow.errors import OysterflowError
from oysterflow.figures import EVALUATION_FIGURES, FIGURES

# the PNG files are renamed into place when run returns, and no thread is left
QUICK_EXIT = True
# the figures that draw the central lines (and the outlines, with --outlines)
GEOMETRY_FIGURES = ("reef_map", "qa_gallery")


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


def read_columns(path, geometry: bool = True):
    """The columns of a GeoParquet file as numpy arrays; its geometry (shapely,
    under ``geometry``) only when asked. Its CRS is not read: a figure has no
    use for it, and pyproj takes a share of a figure job's start-up."""
    table, shapes, _ = geoparquet.read(path, read_geometry=geometry, read_crs=False)
    out = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    if geometry:
        out["geometry"] = shapes
    return out


def read_shells(path, geometry: bool = True):
    """Columns of a shells table as numpy arrays, the central lines with ``geometry``."""
    shells = read_columns(path, geometry)
    for name in ("shell_id", "status", "length_2d"):
        if name not in shells:
            raise OysterflowError(f"{path} has no {name!r} column; is it oysterflow merge's "
                                  "shells table?")
    n = len(shells["shell_id"])
    for name in ("length_3d", "residual", "rel_residual", "azimuth", "area", "feret_length",
                 "yaw_to_bed"):
        shells.setdefault(name, np.full(n, np.nan))
    return shells


def shell_outlines(args, shell_ids, rows=None):
    """The validated outline of each shell (None where it has none), read from
    ``--outlines``; with ``rows``, only those shells' outlines are read."""
    from oysterflow.evaluate import match
    from oysterflow.outlines import read_outlines

    o = read_outlines(args.outlines, args.layer, args.id_field,
                      ids=None if rows is None else shell_ids[rows])
    index = match(shell_ids, o.ids)
    return np.where(index >= 0, o.polygons[np.maximum(index, 0)], None)


def run(args):
    names = list(dict.fromkeys(args.figure or list(FIGURES) + (
        list(EVALUATION_FIGURES) if args.evaluation else [])))
    missing = sorted(set(names) - set(FIGURES) - set(EVALUATION_FIGURES if args.evaluation
                                                     else ()))
    if missing:
        raise OysterflowError(f"{missing[0]} needs --evaluation")
    buffers = read_buffers(args.evaluation) if "buffer_accuracy" in names else None
    shells = read_shells(args.shells, geometry=bool(set(names) & set(GEOMETRY_FIGURES)))
    outlines = None
    if args.outlines and set(names) & set(GEOMETRY_FIGURES):
        # the gallery alone needs only the outlines of the shells it shows
        rows = None if "reef_map" in names else plots.suspicious(shells)[0]
        outlines = shell_outlines(args, shells["shell_id"], rows)
    tiles = tile_ids = None
    if args.tiles and "reef_map" in names:
        index = read_columns(args.tiles)
        tiles, tile_ids = index["geometry"], index.get("tile")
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
        "buffer_accuracy": lambda: plots.buffer_accuracy(buffers),
    }
    out = Path(args.out_dir)
    for name in names:
        plots.save(figures[name](), out / f"{name}.png")
    print(f"{len(names)} figures written to {out}/: {', '.join(names)}")
    return 0


def read_buffers(folder):
    """The buffer table of ``oysterflow evaluate`` (``buffers.parquet``) as lists."""
    import pyarrow.parquet as pq

    path = Path(folder) / "buffers.parquet"
    if not path.exists():
        raise OysterflowError(f"{path} not found; run oysterflow evaluate first")
    return pq.ParquetFile(path).read().to_pydict()
