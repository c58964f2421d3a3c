"""What a re-run must redo: the tile list and the content digests behind it.

The workflow names each tile's table by a digest of everything the table
depends on (its outlines and halo, the cloud files, the settings), so that
after an edit only the tiles whose digest changed have a missing table and
run (docs/workflow.md, "Incremental re-runs"). Snakemake evaluates these at
parse time, and every cluster job parses the workflow again: the tile list
and the outline digests come from the tile index (a few kB) while it is newer
than the outlines and made at the configured tile size, and are computed
with the same calls as ``oysterflow tiles`` only right after an edit, so a
dry run already lists exactly the tiles to redo.

Digests hash setting *values* (a JSON dump with sorted keys), not the option
strings a rule formats from them: writing a flag another way re-runs nothing.

Examples
--------
>>> settings_digest({"lift": {"step": 0.01}}) == settings_digest({"lift": {"step": 1e-2}})
True
"""

from __future__ import annotations

import hashlib
import json
import os

from oysterflow.errors import OysterflowError

INDEX_COLUMNS = ("tile", "digest", "n_outlines")


def _hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def tile_summary(index_path, outlines_path, tile_size, layer=None, id_field=None,
                 points=()) -> dict:
    """Tile -> ``{"digest": ..., "n_outlines": ...}``, sorted by grid position.

    Read from the tile index at ``index_path`` when it is at least as new as
    the outline file and was made at ``tile_size`` (for ``"auto"``: from the
    same density of the cloud files ``points``, by their headers); else
    computed from the outlines as :func:`oysterflow.tiling.index_of_file`
    does. When that finds the index's content unchanged (an outline file
    saved again as it was), the index's modification time is set to now, so
    later calls read it.
    """
    if tile_size == "auto":
        from oysterflow.tiling import points_density

        made_with = ("auto", points_density(points))
    else:
        made_with = (float(tile_size), None)
    current = _is_current(index_path, outlines_path)
    columns = _read_index(index_path, made_with) if current else None
    if columns is None:
        from oysterflow import tiling

        tiles, _ = tiling.index_of_file(outlines_path, tile_size, layer=layer,
                                        id_field=id_field, points=points)
        columns = {k: tiles[k].tolist() for k in INDEX_COLUMNS}
        old = _read_index(index_path, made_with) if os.path.exists(index_path) else None
        if old is not None and all(old[k] == columns[k] for k in INDEX_COLUMNS):
            # the outline file was saved again with the same content: later parses
            # read the index instead of the outlines
            os.utime(index_path)
    return {t: {"digest": d, "n_outlines": int(n)}
            for t, d, n in zip(*(columns[k] for k in INDEX_COLUMNS), strict=True)}


def _is_current(index_path, outlines_path) -> bool:
    if not (os.path.exists(index_path) and os.path.exists(outlines_path)):
        return False
    return os.stat(index_path).st_mtime_ns >= os.stat(outlines_path).st_mtime_ns


def _read_index(path, made_with):
    """The index's columns, or None unless it was made with ``made_with``: ``(size,
    None)`` for a given size, ``("auto", density)`` for one chosen at that density."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, columns=[*INDEX_COLUMNS, "tile_size",
                                             "auto_density"]).to_pydict()
    except (OSError, KeyError, ValueError):
        return None  # not an index of this version: `oysterflow tiles` writes it again
    if table["tile"]:
        size, density = table["tile_size"][0], table["auto_density"][0]
        auto = density is not None and density == density  # NaN: a given size
        if made_with != (("auto", density) if auto else (size, None)):
            return None  # made with another tile size, or at another density
    return table


def cloud_digest(paths) -> str:
    """Digest of the cloud files' names, sizes and modification times (a new or
    rewritten cloud re-runs every tile; hashing 1e9 points would cost a decode)."""
    stats = []
    for p in paths:
        if os.path.exists(p):
            s = os.stat(p)
            stats.append([os.fspath(p), s.st_size, s.st_mtime_ns])
    return _hash(json.dumps(stats))


def settings_digest(settings) -> str:
    """Digest of setting values (any JSON-able mapping; numbers by value)."""
    try:
        text = json.dumps(settings, sort_keys=True, default=_plain)
    except TypeError as exc:
        raise OysterflowError(f"settings cannot be digested: {exc}") from None
    return _hash(text)


def _plain(value):
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    raise TypeError(f"{type(value).__name__} is not a setting value")


def tile_digest(outlines_digest: str, cloud: str, settings: str) -> str:
    """A tile table's name: its outlines-and-halo digest (the index's ``digest``),
    the cloud digest and the settings digest.

    Examples
    --------
    >>> tile_digest("a" * 16, "b" * 16, "c" * 16) != tile_digest("a" * 16, "b" * 16, "d" * 16)
    True
    """
    return _hash(json.dumps([outlines_digest, cloud, settings]))
