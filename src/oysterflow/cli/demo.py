"""``oysterflow demo --out-dir DIR``: a synthetic reef with a known truth.

Writes into DIR:

* ``outlines.gpkg``: shell outlines (fields ``shell_id``, ``overlap``, ``convexity``);
* ``reference.gpkg``: hand-drawn-like reference central lines (``shell_id``);
* ``cloud.laz`` (or ``cloud_1.laz`` ... ``cloud_K.laz``): the TLS-like point cloud;
* ``truth.parquet``: per-shell truth (``shell_id``, ``length_2d_true``,
  ``length_3d_true``, ``azimuth``, ``overlap``, ``convexity``, ``arch``,
  ``encrusted``) with the true central line as geometry.

Every file is written under a temporary name and renamed into place.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from oysterflow.progress import progress

DEMO_CRS = "EPSG:25833"


@dataclass(frozen=True)
class Demo:
    """The demo reef's settings; the first three are the config's ``demo`` section."""

    n_shells: int = 200
    seed: int = 0
    density: float = 10.0       # points per cm²
    n_files: int = 1
    noise: float = 0.0005       # m
    outliers: float = 0.001


def add_arguments(parser):
    d = Demo()
    parser.add_argument("--out-dir", required=True, help="folder for the demo files")
    parser.add_argument("--n-shells", type=int, default=d.n_shells,
                        help="shells (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=d.seed,
                        help="random seed (default: %(default)s)")
    parser.add_argument("--density", type=float, default=d.density,
                        help="points per cm² (default: %(default)s; the Stetten reef has ~150)")
    parser.add_argument("--n-files", type=int, default=d.n_files,
                        help="split the cloud into this many LAZ files (default: %(default)s)")
    parser.add_argument("--noise", type=float, default=d.noise,
                        help="Z noise standard deviation, m (default: %(default)s)")
    parser.add_argument("--outliers", type=float, default=d.outliers,
                        help="share of flying outlier points (default: %(default)s)")


def write_vector(path, geometry, fields: dict, crs):
    """Write a one-layer GeoPackage atomically (the layer named after the file)."""
    from oysterflow import outlines

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.gpkg")
    outlines.write_vector(tmp, geometry, fields, crs=crs, layer=path.stem)
    os.replace(tmp, path)


def cloud_paths(out_dir, n_files):
    if n_files == 1:
        return [Path(out_dir) / "cloud.laz"]
    return [Path(out_dir) / f"cloud_{k + 1}.laz" for k in range(n_files)]


def run(args):
    from oysterflow import geoparquet
    from oysterflow.errors import OysterflowError
    from oysterflow.synth import reef
    from oysterflow.synth_cloud import ReefScene, write_cloud

    if args.n_shells < 1 or args.n_files < 1 or not args.density > 0:
        raise OysterflowError("--n-shells, --n-files and --density must be positive")
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r = reef(args.n_shells, seed=args.seed)
    write_vector(out / "outlines.gpkg", r["outline"],
                 {"shell_id": r["shell_id"], "overlap": r["overlap"],
                  "convexity": r["convexity"].astype(str)}, DEMO_CRS)
    write_vector(out / "reference.gpkg", r["reference_line"], {"shell_id": r["shell_id"]},
                 DEMO_CRS)
    scene = ReefScene(r, seed=args.seed)
    truth = scene.truth()
    paths = cloud_paths(out, args.n_files)
    tmp = [p.with_name(f".{p.stem}.{os.getpid()}.tmp.laz") for p in paths]
    try:
        n = write_cloud(scene, tmp, density=args.density, seed=args.seed, noise=args.noise,
                        outlier_share=args.outliers, crs=DEMO_CRS, report=progress)
        for a, b in zip(tmp, paths, strict=True):
            os.replace(a, b)
    finally:
        for p in tmp:
            p.unlink(missing_ok=True)
    geoparquet.write(out / "truth.parquet", truth, r["true_line"], DEMO_CRS)
    progress(f"demo: {args.n_shells} shells, {n:,} points in {len(paths)} file(s) -> {out}")
