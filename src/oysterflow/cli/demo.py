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

from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from oysterflow.atomic import atomic_path
from oysterflow.cli import options
from oysterflow.errors import OysterflowError
from oysterflow.progress import progress

DEMO_CRS = "EPSG:25833"


@dataclass(frozen=True)
class Demo:
    """The demo reef's settings; the first three are the keys of the config's
    ``demo:`` section (the workflow's demo is one ``cloud.laz`` with the
    generator's noise and outliers).

    Attributes
    ----------
    n_shells : int
        Shells of the reef.
    seed : int
        Random seed of the reef and its cloud.
    density : float
        Points per cm² of the cloud (the Stetten reef has about 150).
    n_files : int
        LAZ files the cloud is split into.
    noise : float
        Standard deviation of the Z noise, m.
    outliers : float
        Share of flying outlier points.
    """

    n_shells: int = 200
    seed: int = 0
    density: float = 10.0
    n_files: int = 1
    noise: float = 0.0005
    outliers: float = 0.001

    def __post_init__(self):
        if self.n_shells < 1 or self.n_files < 1 or not self.density > 0:
            raise OysterflowError("--n-shells, --n-files and --density must be positive")


def add_arguments(parser):
    parser.add_argument("--out-dir", required=True, help="folder for the demo files")
    options.add_settings(parser, Demo, "the demo reef (config section demo)")


def write_vector(path, geometry, fields: dict, crs):
    """Write a one-layer GeoPackage atomically (the layer named after the file)."""
    from oysterflow import outlines

    with atomic_path(path) as tmp:
        outlines.write_vector(tmp, geometry, fields, crs=crs, layer=Path(path).stem)


def cloud_paths(out_dir, n_files):
    if n_files == 1:
        return [Path(out_dir) / "cloud.laz"]
    return [Path(out_dir) / f"cloud_{k + 1}.laz" for k in range(n_files)]


def run(args):
    from oysterflow import geoparquet
    from oysterflow.synth import reef
    from oysterflow.synth_cloud import ReefScene, write_cloud

    demo = options.settings(args, Demo)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r = reef(demo.n_shells, seed=demo.seed)
    write_vector(out / "outlines.gpkg", r["outline"],
                 {"shell_id": r["shell_id"], "overlap": r["overlap"],
                  "convexity": r["convexity"].astype(str)}, DEMO_CRS)
    write_vector(out / "reference.gpkg", r["reference_line"], {"shell_id": r["shell_id"]},
                 DEMO_CRS)
    scene = ReefScene(r, seed=demo.seed)
    truth = scene.truth()
    paths = cloud_paths(out, demo.n_files)
    with ExitStack() as files:  # all renamed into place once all are written
        tmp = [files.enter_context(atomic_path(p)) for p in paths]
        n = write_cloud(scene, tmp, density=demo.density, seed=demo.seed, noise=demo.noise,
                        outlier_share=demo.outliers, crs=DEMO_CRS, report=progress)
    geoparquet.write(out / "truth.parquet", truth, r["true_line"], DEMO_CRS)
    progress(f"demo: {demo.n_shells} shells, {n:,} points in {len(paths)} file(s) -> {out}")
