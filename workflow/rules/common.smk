# Configuration, input checks and the per-tile bookkeeping shared by all rules.
#
# All of this runs at parse time, and every cluster job parses the Snakefile
# again: keep it cheap. The tile list and the per-tile digests come from the
# tile index ({results}/tiles.parquet, a few kB) while it is newer than the
# outlines; only right after the outlines changed are they computed here, with
# the same library calls as `oysterflow tiles`, so that a dry run already
# lists exactly the tiles whose outlines changed.

import glob
import hashlib
import os
import shlex
import sys
from functools import cache

from snakemake.exceptions import WorkflowError
from snakemake.utils import validate


validate(config, "../schemas/config.schema.yaml")

# The `oysterflow` console script sits next to the Python running Snakemake
# (e.g. .venv/bin), which need not be on PATH; jobs inherit this PATH.
os.environ.update(
    PATH=os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")])
)

RESULTS = config["results"].rstrip("/")
TILES_DIR = f"{RESULTS}/tiles"
TILE_INDEX = f"{RESULTS}/tiles.parquet"
EVALUATION_DIR = f"{RESULTS}/evaluation"
PLOTS_DIR = f"{RESULTS}/plots"
DEMO_DIR = config["demo"]["dir"].rstrip("/")
DEMO_FILES = {
    "outlines": f"{DEMO_DIR}/outlines.gpkg",
    "reference": f"{DEMO_DIR}/reference.gpkg",
    "points": f"{DEMO_DIR}/cloud.laz",
    "truth": f"{DEMO_DIR}/truth.parquet",
}
# Figures of `oysterflow plots` (oysterflow.cli.plots.FIGURES); the buffer
# accuracy figure needs the evaluation against reference lines.
FIGURES = ["size_frequency", "length_2d_3d", "residual_histogram", "residual_vs_area",
           "azimuth_rose", "reef_map", "qa_gallery"]
EVALUATION_TABLES = ["table2", "buffers", "per_shell", "unmatched"]


def _is_demo(path):
    return os.path.normpath(path) in {os.path.normpath(p) for p in DEMO_FILES.values()}


def _expand_points(spec):
    """The cloud files named by config key ``points`` (a path, a glob, or a list of them)."""
    files = []
    for item in [spec] if isinstance(spec, str) else spec:
        if glob.has_magic(item):
            matched = sorted(glob.glob(item))
            if not matched:
                raise WorkflowError(f"config key 'points': the glob {item!r} matches no file")
            files.extend(matched)
        else:
            files.append(item)
    return files


def _check_inputs():
    """Fail before any job runs when a configured input file does not exist."""
    named = [("outlines", OUTLINES)] + [("points", f) for f in POINTS]
    if REFERENCE:
        named.append(("reference", REFERENCE))
    for key, path in named:
        if not _is_demo(path) and not os.path.exists(path):
            raise WorkflowError(
                f"config key '{key}': file {path!r} does not exist "
                f"(relative paths start at the working directory {os.getcwd()})"
            )


OUTLINES = config["outlines"]
POINTS = _expand_points(config["points"])
REFERENCE = config["reference"]
USES_DEMO = _is_demo(OUTLINES)
# COPC files are read by each tile job by its bounds: no tiling pass.
COPC = all(p.lower().endswith(".copc.laz") for p in POINTS)
_check_inputs()


def outline_options():
    """The `--layer` / `--id-field` options of every command reading the outlines."""
    opts = []
    if config["layer"]:
        opts += ["--layer", config["layer"]]
    if config["id_field"]:
        opts += ["--id-field", config["id_field"]]
    return shlex.join(opts)


def cleaning_options():
    c = config["cleaning"]
    return shlex.join(map(str, [
        "--cleaning", c["method"], "--outlier-k", c["outlier_neighbors"],
        "--outlier-std", c["outlier_std"], "--poisson-depth", c["poisson_depth"],
        "--poisson-trim", c["poisson_trim"], "--poisson-max-shift", c["poisson_max_shift"],
        "--poisson-cell", c["poisson_cell"], "--fit-radius", c["fit_radius"],
        "--fit-degree", c["fit_degree"],
    ]))


def centerline_options():
    c = config["centerline"]
    return shlex.join(map(str, [
        "--max-points", c["max_points"], "--junction-share", c["junction_share"],
        "--max-opening-angle", c["max_opening_angle"], "--prune-ratio", c["prune_ratio"],
    ]))


def lift_options():
    c = config["lift"]
    return shlex.join(map(str, [
        "--step", c["step"], "--corridor", c["corridor"], "--jump", c["jump"],
        "--min-points", c["min_points"], "--rim", c["rim"],
    ]))


def crs_options():
    return shlex.join(["--crs-mode", config["points_crs"]])


def _index_is_current():
    if not (os.path.exists(TILE_INDEX) and os.path.exists(OUTLINES)):
        return False
    return os.stat(TILE_INDEX).st_mtime_ns >= os.stat(OUTLINES).st_mtime_ns


def _read_index():
    import pyarrow.parquet as pq

    columns = ["tile", "digest", "n_outlines", "tile_size"]
    table = pq.read_table(TILE_INDEX, columns=columns).to_pydict()
    if table["tile_size"] and table["tile_size"][0] != config["tile_size"]:
        return None  # made with another tile size: `tiles` runs again
    return table


def _compute_index():
    """What `oysterflow tiles` will write, computed in this process (same library calls)."""
    from oysterflow import tiling
    from oysterflow.errors import OysterflowError

    try:
        tiles, _ = tiling.index_of_file(OUTLINES, config["tile_size"], layer=config["layer"],
                                        id_field=config["id_field"])
    except OysterflowError as exc:
        raise WorkflowError(f"config key 'outlines': {exc}") from None
    return {k: tiles[k].tolist() for k in ("tile", "digest", "n_outlines")}


@cache
def _index():
    table = _read_index() if _index_is_current() else None
    return table if table is not None else _compute_index()


@cache
def _per_tile(column):
    """Tile id -> one column of the tile index (sorted by grid position)."""
    return dict(zip(_index()["tile"], _index()[column]))


def tile_table():
    """Tile id -> content digest of its outlines and halo (sorted by grid position)."""
    return _per_tile("digest")


def tile_priority(wildcards):
    """A tile job's priority: its number of outlines. The largest tiles start first,
    so that none is left to run alone at the end (both schedulers honour it)."""
    return _per_tile("n_outlines")[wildcards.tile]


def tiles(wildcards=None):
    """The tile ids. On the demo, wait for the demo data (a checkpoint) first."""
    if USES_DEMO:
        checkpoints.demo.get()
    return list(tile_table())


def _digest(*parts):
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


@cache
def cloud_digest():
    """Size and modification time of every cloud file: a new cloud re-runs every tile."""
    return _digest([(p, os.stat(p).st_size, os.stat(p).st_mtime_ns)
                    for p in POINTS if os.path.exists(p)])


def tile_digest(tile):
    """Everything a tile's table depends on: outlines, halo, cloud files, settings."""
    return _digest(tile_table()[tile], cloud_digest(), outline_options(),
                   centerline_options(), cleaning_options(), lift_options(), crs_options())


def tile_points_input(wildcards):
    if COPC:
        return POINTS
    return ancient(f"{TILES_DIR}/points")


def tile_points_option(wildcards, input):
    if COPC:
        return shlex.join(input.points)
    return shlex.quote(f"{input.points}/{wildcards.tile}.xyz")


def tile_tables(wildcards):
    return [f"{TILES_DIR}/{tile}/{tile_digest(tile)}.parquet" for tile in tiles(wildcards)]


def metric_options():
    c = config["metrics"]
    opts = ["--curved-threshold", str(c["curved_threshold"])]
    if c["overlap_field"]:
        opts += ["--overlap-field", c["overlap_field"]]
    if c["convexity_field"]:
        opts += ["--convexity-field", c["convexity_field"]]
    return shlex.join(opts)


def carbonate_options():
    opts = []
    for key, value in config["carbonate"].items():
        if value is not None:
            flag = key.replace("_", "-")
            opts += [f"--{flag}", str(value)]
    return shlex.join(opts)


def plot_inputs(wildcards):
    inputs = {"shells": f"{RESULTS}/shells.parquet", "outlines": OUTLINES,
              "tiles": TILE_INDEX}
    if REFERENCE:
        inputs["evaluation"] = f"{EVALUATION_DIR}/buffers.parquet"
    return inputs


def final_outputs():
    out = [f"{RESULTS}/shells.parquet", f"{RESULTS}/reef_summary.csv",
           f"{RESULTS}/carbonate.csv"]
    out += expand(f"{PLOTS_DIR}/{{figure}}.png", figure=figure_names())
    if REFERENCE:
        out += expand(f"{EVALUATION_DIR}/{{table}}.csv", table=EVALUATION_TABLES)
    return out


def figure_names():
    return FIGURES + (["buffer_accuracy"] if REFERENCE else [])


def results_message():
    lines = [f"oysterflow: results in {os.path.abspath(RESULTS)}/"]
    for name in ("shells.parquet", "reef_summary.csv", "carbonate.csv"):
        lines.append(f"  {RESULTS}/{name}")
    if REFERENCE:
        lines.append(f"  {EVALUATION_DIR}/ (comparison with the reference lines)")
    lines.append(f"  {PLOTS_DIR}/ (figures; `snakemake --report report.html` bundles them)")
    return "\n".join(lines)


wildcard_constraints:
    tile=r"[^/]+",
    digest=r"[0-9a-f]{16}",
