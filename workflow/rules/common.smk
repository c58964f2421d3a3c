# Configuration, input checks and the per-tile bookkeeping shared by all rules.
#
# All of this runs at parse time, and every cluster job parses the Snakefile
# again: keep it cheap. The tile list and the per-tile digests come from
# oysterflow.rebuild (from the tile index while it is current), the store's
# parts from the cloud files' headers (oysterflow.tiling.store.part_names).

import glob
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
STORE_DIR = f"{RESULTS}/store"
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
        "--min-points", c["min_points"],
    ]))


def crs_options():
    return shlex.join(["--crs-mode", config["points_crs"]])


@cache
def _index():
    """Tile id -> its digest and outline count (oysterflow.rebuild.tile_summary)."""
    from oysterflow import rebuild
    from oysterflow.errors import OysterflowError

    try:
        return rebuild.tile_summary(TILE_INDEX, OUTLINES, config["tile_size"],
                                    config["layer"], config["id_field"])
    except OysterflowError as exc:
        raise WorkflowError(f"config key 'outlines': {exc}") from None


def tiles_input(wildcards):
    """The outline file, by content (ancient); on the demo, once the checkpoint made it."""
    if USES_DEMO:
        checkpoints.demo.get()
    return ancient(OUTLINES)


def outlines_digest():
    """Digest of every tile's outlines and halo: the tile index is rebuilt when it
    changes, not when the outline file is merely saved again."""
    from oysterflow import rebuild

    if USES_DEMO and not os.path.exists(OUTLINES):
        return "demo not generated yet"  # the job is made again after the checkpoint

    return rebuild.settings_digest(tile_table())


def tile_table():
    """Tile id -> content digest of its outlines and halo (sorted by grid position)."""
    return {tile: row["digest"] for tile, row in _index().items()}


def tile_priority(wildcards):
    """A tile job's priority: its number of outlines. The largest tiles start first,
    so that none is left to run alone at the end (both schedulers honour it)."""
    return _index()[wildcards.tile]["n_outlines"]


def tiles(wildcards=None):
    """The tile ids. On the demo, wait for the demo data (a checkpoint) first."""
    if USES_DEMO:
        checkpoints.demo.get()
    return list(_index())


# The settings a tile's table depends on, by value (a reformatted flag re-runs nothing).
TILE_SETTINGS = ("layer", "id_field", "points_crs", "centerline", "cleaning", "lift")


@cache
def _tile_inputs_digest():
    from oysterflow import rebuild

    settings = rebuild.settings_digest({k: config[k] for k in TILE_SETTINGS})
    return rebuild.cloud_digest(POINTS), settings


def tile_digest(tile):
    """Everything a tile's table depends on: outlines, halo, cloud files, settings."""
    from oysterflow import rebuild

    return rebuild.tile_digest(tile_table()[tile], *_tile_inputs_digest())


@cache
def _store_parts():
    """Part name -> (cloud file, part, parts) of the point store (oysterflow.tiling.store)."""
    from oysterflow import pointcloud
    from oysterflow.tiling import store
    from oysterflow.errors import OysterflowError

    try:
        files = [pointcloud.check_file(p) for p in POINTS]
        return store.part_names(files, config["store"]["part_points"])
    except OysterflowError as exc:
        raise WorkflowError(f"config key 'points': {exc}") from None


def store_parts(wildcards=None):
    """The point store's part files (none for COPC input: tiles read it by bounds)."""
    if COPC:
        return []
    if USES_DEMO:
        checkpoints.demo.get()
    return [f"{STORE_DIR}/{name}.cells" for name in _store_parts()]


def store_part(wildcards):
    """The cloud file, part number and part count of one part of the store."""
    if USES_DEMO:
        checkpoints.demo.get()
    try:
        path, part, parts = _store_parts()[wildcards.part]
    except KeyError:
        raise WorkflowError(f"{wildcards.part!r} is not a part of the point store") from None
    return {"points": str(path), "part": part, "parts": parts}


def partition_threads(wildcards):
    """store.threads, or the cores shared among the parts (at least one each)."""
    if config["store"]["threads"]:
        return config["store"]["threads"]
    return max(1, workflow.cores // max(1, len(store_parts())))


def tile_points_input(wildcards):
    return POINTS if COPC else ancient(store_parts())


def tile_points_option(wildcards, input):
    return shlex.join(input.points)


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


# What each figure draws besides the shells table (oysterflow.cli.plots).
FIGURE_INPUTS = {"reef_map": ("outlines", "tiles"), "qa_gallery": ("outlines",),
                 "buffer_accuracy": ("evaluation",)}


def plot_inputs(wildcards):
    """One figure's inputs; the outline file by content (ancient: the tiles decide)."""
    inputs = {"shells": f"{RESULTS}/shells.parquet"}
    wanted = FIGURE_INPUTS.get(wildcards.figure, ())
    if "outlines" in wanted:
        inputs["outlines"] = ancient(OUTLINES)
    if "tiles" in wanted:
        inputs["tiles"] = ancient(TILE_INDEX)
    if "evaluation" in wanted:
        inputs["evaluation"] = f"{EVALUATION_DIR}/buffers.parquet"
    return inputs


def figure_caption(wildcards):
    """A figure's report caption (report(caption=...) takes no wildcards)."""
    with open(os.path.join(workflow.basedir, "workflow", "report", f"{wildcards.figure}.rst")) as f:
        return f.read()


def plot_options(wildcards, input):
    opts = []
    if "outlines" in input.keys():
        opts += ["--outlines", input.outlines]
    if "tiles" in input.keys():
        opts += ["--tiles", input.tiles]
    if "evaluation" in input.keys():
        opts += ["--evaluation", os.path.dirname(input.evaluation)]
    layer = outline_options() if "outlines" in input.keys() else ""
    return " ".join(part for part in (shlex.join(opts), layer) if part)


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
    part=r"[^/]+",
    figure=r"[a-z0-9_]+",
