"""The reef-wide shells table: the tile tables merged, checked and measured.

The tile jobs (docs/architecture.md) each write one table of their shells.
:func:`merge` concatenates them, sorts by ``shell_id``, checks that every
outline appears exactly once (``ok`` or ``failed:<reason>``), and adds the
per-shell metrics and flags (:mod:`oysterflow.metrics`), the outline
attributes (overlap level, convexity, complete shell or fragment) and the
length intervals (:mod:`oysterflow.uncertainty`), from the ``length_spread``
each tile job gave its ok shells. The tile jobs also give the outlines' Feret
length: the merge reads no outline geometry.
:func:`summary` gives the reef-wide counts and statistics; the length,
residual and orientation statistics count complete shells only, as the paper's
1121 complete shells among 10,284 outlined objects (Djuricic et al. 2016,
section 3).

Lengths are metres, angles degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from oysterflow import geoparquet, metrics, uncertainty
from oysterflow.errors import OysterflowError


@dataclass(frozen=True)
class Settings:
    """The merge's settings: the keys of the workflow config's ``metrics:``
    section, and the options of ``oysterflow merge`` of the same names.

    Attributes
    ----------
    overlap_field : str or None
        Outline field with the overlap level (0 = free, 1-3 = encrusted); None: not read.
    convexity_field : str or None
        Outline field with the convexity (up/down); None: not read.
    complete_field : str or None
        Outline field marking complete shells (complete/fragment, 1/0, yes/no);
        fragments keep their rows but leave the length statistics; None: all
        complete.
    curved_threshold : float
        rel_residual above which a shell is flagged (paper, section 3: 0.20).
    """

    overlap_field: str | None = None
    convexity_field: str | None = None
    complete_field: str | None = None
    curved_threshold: float = metrics.CURVED_THRESHOLD

    @property
    def fields(self) -> list[str]:
        """The outline fields to read."""
        return [f for f in (self.overlap_field, self.convexity_field, self.complete_field) if f]


def read_tiles(paths):
    """Concatenate tile tables; return (arrow table, geometry, crs)."""
    tables, geoms, crs = [], [], None
    for path in paths:
        table, geometry, tile_crs = geoparquet.read(path)
        if "shell_id" not in table.column_names or "status" not in table.column_names:
            raise OysterflowError(f"{path} is not a tile table: it needs shell_id and status "
                                  f"columns, it has {table.column_names}")
        if tables and tile_crs != crs:
            raise OysterflowError(f"{path} has CRS {getattr(tile_crs, 'name', None)!r}, but "
                                  f"{paths[0]} has {getattr(crs, 'name', None)!r}")
        crs = tile_crs
        tables.append(table)
        geoms.append(geometry)
    try:
        table = pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise OysterflowError(f"the tile tables do not share their columns' types: {exc}"
                              ) from None
    return table, np.concatenate(geoms), crs


def sort_order(ids):
    """Stable order by id: numerically for numbers, as text otherwise.

    Examples
    --------
    >>> sort_order([10, 2, 33]).tolist()
    [1, 0, 2]
    """
    ids = np.asarray(ids)
    keys = ids if ids.dtype.kind in "iuf" else ids.astype(str)
    return np.argsort(keys, kind="stable")


def check_complete(ids, outline_ids=None):
    """Every id once, and (when given) exactly the outline ids; else a clear error.

    Examples
    --------
    >>> check_complete([1, 2], [1, 2, 3])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    oysterflow.errors.OysterflowError: 1 outline(s) have no row in the tile tables ...: 3
    """
    keys = np.asarray(ids).astype(str)
    uniq, counts = np.unique(keys, return_counts=True)
    dup = uniq[counts > 1]
    if len(dup):
        raise OysterflowError(f"{len(dup)} shell id(s) appear in more than one tile row: "
                              f"{_shown(dup)}")
    if outline_ids is None:
        return
    outline_ids = np.asarray(outline_ids)
    expected = outline_ids.astype(str)
    missing = outline_ids[~np.isin(expected, keys)]
    missing = missing[sort_order(missing)]
    extra = np.asarray(ids)[~np.isin(keys, expected)]
    extra = extra[sort_order(extra)]
    if len(missing):
        raise OysterflowError(f"{len(missing)} outline(s) have no row in the tile tables "
                              f"(was a tile left out?): {_shown(missing)}")
    if len(extra):
        raise OysterflowError(f"{len(extra)} shell id(s) of the tile tables are not in the "
                              f"outline file: {_shown(extra)}")


def _shown(values, limit=20):
    return ", ".join(map(str, values[:limit])) + (" ..." if len(values) > limit else "")


def _column(table, name, fill=np.nan):
    if name in table.column_names:
        return table.column(name).to_numpy(zero_copy_only=False)
    return np.full(table.num_rows, fill)


def outline_attributes(outline_ids, fields, ids, settings: Settings, source="outlines"):
    """Overlap, convexity and completeness per shell, as asked.

    Parameters
    ----------
    outline_ids : array
        The ids of the outline file.
    fields : dict of str -> ndarray
        Its fields ``settings.fields``, one value per outline
        (:func:`oysterflow.outlines.read_features` with ``keep_fields=settings.fields``;
        no geometry is needed).
    ids : array
        The shell ids of the tile tables' rows.
    settings : Settings
    source : str
        Names the outline file in errors.

    Returns
    -------
    dict of str -> ndarray
        One value per row of ``ids``: ``overlap``, ``convexity``, ``complete``.

    Examples
    --------
    >>> attrs = outline_attributes(np.array([1, 2]), {"level": np.array([0, 3])},
    ...                            np.array([2, 5]), Settings(overlap_field="level"))
    >>> attrs["overlap"].tolist()
    [3.0, nan]
    """
    from oysterflow.evaluate import match

    index = match(ids, outline_ids)
    found = index >= 0
    at = np.maximum(index, 0)
    out = {}
    if settings.overlap_field:
        try:
            values = np.asarray(fields[settings.overlap_field], dtype=float)
        except (TypeError, ValueError):
            raise OysterflowError(f"{source}: overlap field {settings.overlap_field!r} must "
                                  "hold numbers (levels 0-3)") from None
        out["overlap"] = np.where(found, values[at], np.nan)
    if settings.convexity_field:
        values = np.asarray(fields[settings.convexity_field], dtype=object)
        out["convexity"] = np.where(found, values[at], None)
    if settings.complete_field:
        try:
            complete = metrics.complete_mask(fields[settings.complete_field],
                                             f"{source}: field {settings.complete_field!r}")
        except ValueError as exc:
            raise OysterflowError(str(exc)) from None
        out["complete"] = np.where(found, complete[at], True)
    return out


def merge(table, geometry, attributes, threshold: float = metrics.CURVED_THRESHOLD):
    """Sort by id, add the attributes and the metrics.

    Parameters
    ----------
    table : pyarrow.Table
        The concatenated tile tables (:func:`read_tiles`).
    geometry : ndarray of shapely.LineString
        The 3D central lines, one per row.
    attributes : dict of str -> ndarray
        Per-row columns to add (:func:`outline_attributes`), in table order.
    threshold : float
        rel_residual flag threshold.

    Returns
    -------
    columns : dict of str -> array
    geometry : ndarray
        Both in shell_id order.
    """
    ids = table.column("shell_id").to_numpy(zero_copy_only=False)
    order = sort_order(ids)
    table = table.take(pa.array(order))
    geometry = geometry[order]
    attributes = {k: v[order] for k, v in attributes.items()}
    columns = {name: table.column(name) for name in table.column_names
               if name not in attributes}
    if "length_3d" not in columns:
        columns["length_3d"] = pa.array(np.full(table.num_rows, np.nan))
    columns.update(attributes)
    values = metrics.shell_metrics(
        _column(table, "length_2d"), np.asarray(columns["length_3d"], dtype=float),
        _column(table, "max_width"), geometry, attributes.get("overlap"), threshold)
    columns.update(values)
    return columns, geometry


def intervals(columns) -> dict:
    """The length intervals and qa_score of every row (NaN where a length is),
    from the rows' ``length_spread`` (:func:`oysterflow.uncertainty.intervals`)."""
    spread = columns["length_spread"]
    if spread.null_count:
        raise OysterflowError(f"{spread.null_count} shell(s) come from tile tables without "
                              "length_spread: the tiles were run with different "
                              "uncertainty_draws; run them again with the same settings")
    ok = np.asarray(columns["status"]).astype(str) == "ok"
    l2 = np.where(ok, np.asarray(columns["length_2d"], dtype=float), np.nan)
    return uncertainty.intervals(l2, np.asarray(columns["length_3d"], dtype=float),
                                 np.asarray(spread, dtype=float))


def shells_table(table, geometry, settings: Settings = Settings(), outline_ids=None,
                 fields=None, source="outlines"):
    """The reef-wide shells table from the concatenated tile tables.

    Parameters
    ----------
    table, geometry
        :func:`read_tiles`'s table and central lines.
    settings : Settings
    outline_ids : array, optional
        The ids of the outline file: every outline must then have exactly
        one row (``ok`` or ``failed:<reason>``, as its tile gave it).
    fields : dict of str -> ndarray, optional
        The outline file's fields ``settings.fields``, one value per id of
        ``outline_ids``: the attributes come from them.
    source : str
        Names the outline file in errors.

    Returns
    -------
    columns : dict of str -> array
        With the length intervals and ``qa_score`` when the tile tables have
        ``length_spread`` (tiles run with ``uncertainty_draws`` >= 2).
    geometry : ndarray
        In shell_id order.
    """
    if settings.fields and outline_ids is None:
        raise OysterflowError("the overlap, convexity and complete fields need the outlines")
    ids = table.column("shell_id").to_numpy(zero_copy_only=False)
    attributes = ({} if outline_ids is None
                  else outline_attributes(outline_ids, fields or {}, ids, settings, source))
    check_complete(ids, outline_ids)
    columns, geometry = merge(table, geometry, attributes, settings.curved_threshold)
    if "length_spread" in columns:
        columns.update(intervals(columns))
    return columns, geometry


def summary(columns) -> dict:
    """Reef-wide counts and statistics as (quantity, value, unit) rows.

    The length, residual, azimuth and plunge statistics count complete shells
    only (all objects when there is no ``complete`` column); fragments are
    counted and their outline area summed apart.

    Examples
    --------
    >>> rows = summary({"status": np.array(["ok", "failed:empty"]),
    ...                 "length_2d": np.array([0.3, np.nan]),
    ...                 "length_3d": np.array([0.31, np.nan])})
    >>> shown = dict(zip(rows["quantity"], rows["value"]))
    >>> int(shown["n_ok"]), int(shown["n_failed:empty"]), float(shown["mean_length_3d"])
    (1, 1, 0.31)
    """
    status = np.asarray(columns["status"]).astype(str)
    n = len(status)
    ok = status == "ok"
    complete = (np.asarray(columns["complete"], dtype=bool) if "complete" in columns
                else np.ones(n, dtype=bool))

    def of_complete(name):
        values = (np.asarray(columns[name], dtype=float) if name in columns
                  else np.full(n, np.nan))
        return np.where(complete, values, np.nan)

    rows = [("n_outlines", n, "shells"), ("n_ok", ok.sum(), "shells"),
            ("n_failed", (~ok).sum(), "shells"), ("n_complete", complete.sum(), "shells"),
            ("n_fragments", (~complete).sum(), "shells")]
    names, counts = np.unique(status[~ok], return_counts=True)
    rows += [(f"n_{name}", count, "shells") for name, count in zip(names, counts, strict=True)]
    if "tile" in columns:
        rows.append(("n_tiles", len(np.unique(np.asarray(columns["tile"]).astype(str))),
                     "tiles"))
    for name in ("length_2d", "length_3d", "feret_length"):
        good = _finite(of_complete(name))
        rows += [(f"n_{name}", len(good), "shells"),
                 (f"sum_{name}", good.sum(), "m"),
                 (f"mean_{name}", _stat(np.mean, good), "m"),
                 (f"median_{name}", _stat(np.median, good), "m")]
    good = _finite(of_complete("rel_residual"))
    rows += [("mean_rel_residual", _stat(np.mean, good), "ratio"),
             ("median_rel_residual", _stat(np.median, good), "ratio"),
             ("max_rel_residual", _stat(np.max, good), "ratio")]
    for flag in ("flag_residual", "flag_curved", "flag_encrusted"):
        values = np.asarray(columns[flag], dtype=bool) if flag in columns else np.zeros(n, bool)
        rows.append((f"n_{flag}", values.sum(), "shells"))
    for end in ("hinge_rule", "distal_rule"):
        if end in columns:
            rule = np.asarray(columns[end]).astype(str)
            rows.append((f"n_{end}_fit", (rule == "fit").sum(), "shells"))
    if "area" in columns:
        area = np.asarray(columns["area"], dtype=float)
        rows.append(("sum_area", np.nansum(area), "m2"))
        rows.append(("sum_area_fragments", np.nansum(area[~complete]), "m2"))
    azimuth = of_complete("azimuth")
    for axial, label in ((False, "azimuth"), (True, "axis")):
        mean, r, p = metrics.rayleigh(azimuth, axial)
        rows += [(f"{label}_mean", mean, "deg"), (f"{label}_resultant_length", r, "ratio"),
                 (f"{label}_rayleigh_p", p, "probability")]
    plunge = of_complete("plunge")
    rows.append(("mean_plunge", np.nanmean(plunge) if np.isfinite(plunge).any() else np.nan,
                 "deg"))
    return {"quantity": np.array([r[0] for r in rows], dtype=object),
            "value": np.array([float(r[1]) for r in rows]),
            "unit": np.array([r[2] for r in rows], dtype=object)}


def _finite(values):
    return values[np.isfinite(values)]


def _stat(function, values):
    return function(values) if len(values) else np.nan
