"""The ``oysterflow`` command line.

Each subcommand lives in its own module under :mod:`oysterflow.cli` with two
functions, ``add_arguments(parser)`` and ``run(args)``; none imports another,
and the options they share, those of the settings dataclasses among them, come
from :mod:`oysterflow.cli.options`. Only the chosen subcommand's module is
imported, so start-up stays cheap.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import os
import sys

# Read by numpy when it is first imported, below: without it numpy asks the kernel for
# transparent huge pages on every array of 4 MB or more (madvise), and a kernel that
# then compacts memory synchronously on first touch costs the tile jobs much system
# time (docs/benchmarks.md, "Tile job and partition CPU").
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

from oysterflow.errors import OysterflowError  # noqa: E402

# name -> (module, one-line help)
COMMANDS = {
    "centerlines": ("centerlines", "2D central lines of shell outlines -> GeoParquet"),
    "demo": ("demo", "generate a synthetic demo reef (outlines, point cloud, references)"),
    "tiles": ("tiles", "tile index of an outline file"),
    "partition": ("partition", "one part of the point store: a LAS/LAZ file's points by cell"),
    "tile-points": ("tile_points", "one streaming pass writing each tile's points"),
    "clip": ("clip", "clean (outlier/Poisson) and clip a tile's points to its outlines"),
    "lift": ("lift", "lift a tile's 2D central lines to 3D"),
    "tile": ("tile", "central lines, cleaning, clipping and lifting of one tile in one job"),
    "evaluate": ("evaluate", "compare central lines with reference lines (Table 2, buffers)"),
    "merge": ("merge", "merge tile tables into the reef-wide shells table and summaries"),
    "carbonate": ("carbonate", "carbonate production tables from shell lengths"),
    "calibrate": ("calibrate", "fit the length-mass relation from measured specimens"),
    "plots": ("plots", "figures for the report"),
    "preflight": ("preflight", "check outlines and cloud headers before a run (as snakemake -n)"),
}


def _available():
    found = {}
    for name, (module, help_) in COMMANDS.items():
        if importlib.util.find_spec(f"oysterflow.cli.{module}") is not None:
            found[name] = (module, help_)
    return found


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="oysterflow",
        description="3D central lines of fossil oyster shells (Djuricic et al. 2016). "
        "All lengths are in metres.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == command:
            importlib.import_module(f"oysterflow.cli.{module}").add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    return _dispatch(argv)[0]


def _dispatch(argv):
    """Run the command of ``argv``; return its exit code and its module (None
    when no command was given)."""
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2, None
    module = importlib.import_module(f"oysterflow.cli.{COMMANDS[args.command][0]}")
    try:
        return module.run(args) or 0, module
    except (OysterflowError, OSError) as exc:
        # an OSError here is the file system's answer (a full disk, an output
        # path under a file): its message names the file
        print(f"oysterflow {args.command}: error: {exc}", file=sys.stderr)
        return 2, module
    except KeyboardInterrupt:
        print(f"oysterflow {args.command}: interrupted", file=sys.stderr)
        return 130, module


# The command never uses pandas, but pyogrio (through geopandas) and pyarrow (in
# pa.array and to_numpy) import it whenever it is installed: 0.3-0.5 s of each job.
NEVER_IMPORTED = ("pandas", "geopandas")


class _NeverImported:
    """A meta path finder that makes importing ``names`` (:data:`NEVER_IMPORTED`
    by default) fail, as if they were not installed (pyogrio and pyarrow then
    go without them)."""

    def __init__(self, names=NEVER_IMPORTED):
        self.names = names

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in self.names:
            raise ModuleNotFoundError(f"{name} is not used by the oysterflow command",
                                      name=name)
        return None


def hide_unused_imports() -> None:
    """Make importing :data:`NEVER_IMPORTED` fail in this process, as the command does."""
    if not own_process():
        sys.meta_path.insert(0, _NeverImported())


def own_process() -> bool:
    """Whether this process is the command's own (:func:`entry_point`), not
    one that calls :func:`main` among other work."""
    return any(type(f) is _NeverImported and f.names == NEVER_IMPORTED for f in sys.meta_path)


@contextlib.contextmanager
def imported_without(*names):
    """Within the block, importing ``names`` fails as if they were not
    installed (modules imported already stay): for a library that imports
    optional packages it has no use for here, when the command imports them
    itself later, while other work runs."""
    finder = _NeverImported(names)
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)


def entry_point() -> int:
    """The ``oysterflow`` command: :func:`main` in a process of its own, where
    pandas and geopandas are never imported (:func:`hide_unused_imports`). Called
    as a function, :func:`main` leaves imports as any other caller would have them.

    When the command is done, the objects left are frozen (:func:`gc.freeze`):
    the process is about to end, and the interpreter's last garbage
    collections need not walk every object of numpy, pyproj, pyarrow and GDAL's
    bindings. A command whose module sets ``QUICK_EXIT = True`` (its files
    are closed and renamed into place when ``run`` returns, and it leaves no
    thread running) ends the process at once, after flushing the standard
    streams: the interpreter would spend as long freeing every geometry and
    module as some commands spend reading their input."""
    import gc

    hide_unused_imports()
    code, module = _dispatch(None)
    gc.freeze()
    if getattr(module, "QUICK_EXIT", False):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(entry_point())
