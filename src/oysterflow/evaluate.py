"""Comparison of extracted central lines with reference (hand-drawn) central lines.

The paper's section 3.1 judges the automatic lines by three criteria: the
length differences (Table 2: min, max, sum, mean and std of both lengths and
the ratio of the sums, 101.5% on 500 shells), the centring of the line (6
buffers of 0.5 cm around the reference; the share of the extracted line's
length inside each, 58% in the first and 28% in the second, 100% within 3 cm;
Fig. 9) and the visual appearance (the QA gallery of :mod:`oysterflow.plots`).
Every figure is given overall and split by convexity (convex up / down), as
the paper does for its 248 convex up and 252 convex down shells.

Lengths are metres. Lines are compared in 2D: references are drawn on the
orthophoto or DSM, so a 3D extracted line is projected first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from oysterflow.atomic import atomic_path
from oysterflow.errors import OysterflowError


@dataclass(frozen=True)
class Settings:
    """The buffers of the centring test: the keys of the workflow config's
    ``evaluation:`` section and the options of ``oysterflow evaluate``.

    Attributes
    ----------
    ring_width : float
        Width of each buffer ring around the reference line, m (paper,
        section 3.1: 0.5 cm).
    rings : int
        Number of rings (paper: 6).
    """

    ring_width: float = 0.005
    rings: int = 6

    def __post_init__(self):
        if not self.ring_width > 0 or self.rings < 1:
            raise OysterflowError("ring_width must be > 0 and rings >= 1")


RING_WIDTH = Settings.ring_width
RINGS = Settings.rings


def read_reference(path, layer=None, id_field: str | None = None, keep_fields=()) -> dict:
    """Read reference central lines from any vector file pyogrio reads.

    Parameters
    ----------
    path : str or Path
        GeoPackage, Shapefile, GeoJSON, FlatGeobuf, GeoParquet... of lines.
    layer : str or int, optional
    id_field : str, optional
        Field matching the outlines' ids; auto-detected as ``shell_id``, ``id``
        or ``fid`` like :func:`oysterflow.outlines.read_outlines`.
    keep_fields : sequence of str or "all"
        Further fields to return (e.g. the convexity); ``"all"``: every field.

    Returns
    -------
    dict
        ``ids``, ``lines`` (2D LineStrings; None where the feature is empty,
        NaN or not a single line), ``attributes`` (dict), ``crs``.

    Raises
    ------
    OysterflowError
        Missing or unreadable file, missing id field, duplicate ids, or a
        layer holding no lines.
    """
    from oysterflow.outlines import read_features

    features = read_features(path, layer, id_field, keep_fields, what="reference lines")
    meta, ids = features["meta"], features["ids"]
    geoms = shapely.force_2d(features["geometry"])
    kinds = shapely.get_type_id(geoms)
    multi = kinds == shapely.GeometryType.MULTILINESTRING
    geoms[multi] = shapely.line_merge(geoms[multi])
    kinds = shapely.get_type_id(geoms)
    line = kinds == shapely.GeometryType.LINESTRING
    present = ~shapely.is_missing(geoms) & ~shapely.is_empty(geoms)
    if present.any() and not (line | multi)[present].any():
        raise OysterflowError(
            f"{path} holds {meta.get('geometry_type') or 'no'} geometries, not lines; "
            "reference central lines must be (Multi)LineStrings")
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    nan = np.zeros(len(geoms), dtype=bool)
    nan[index[~np.isfinite(coords).all(axis=1)]] = True
    lines = np.where(line & present & ~nan, geoms, None)
    return {"ids": ids, "lines": lines, "attributes": features["attributes"],
            "crs": features["crs"]}


def match(ids, reference_ids):
    """Index of each id in ``reference_ids``, -1 where there is none.

    Ids match by value whatever their type (``7`` matches ``"7"``).

    Examples
    --------
    >>> match(np.array([3, 1, 9]), np.array(["1", "2", "3"]))
    array([ 2,  0, -1])
    """
    keys = _keys(reference_ids)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    wanted = _keys(ids)
    pos = np.clip(np.searchsorted(sorted_keys, wanted), 0, max(len(keys) - 1, 0))
    found = len(keys) > 0
    hit = (sorted_keys[pos] == wanted) if found else np.zeros(len(wanted), dtype=bool)
    return np.where(hit, order[pos] if found else -1, -1)


def _keys(ids):
    """Ids as strings, integral floats (a Shapefile's 7.0) written as integers."""
    ids = np.asarray(ids)
    if ids.dtype.kind == "f" and np.all(np.isfinite(ids)) and np.all(ids == np.round(ids)):
        ids = ids.astype(np.int64)
    return ids.astype(str)


def check_crs(lines_crs, reference_crs, lines="the central lines",
              reference="the reference lines"):
    """A clear error when both CRSs are known and differ (lines are compared as drawn)."""
    if lines_crs is not None and reference_crs is not None and not lines_crs.equals(
            reference_crs, ignore_axis_order=True):
        raise OysterflowError(
            f"the reference lines ({reference}) are in {reference_crs.name}, the central "
            f"lines ({lines}) in {lines_crs.name}; reproject the references first")


def convexity_of(ids, name, columns: dict, reference: dict, outlines=None,
                 required: bool = False, what: str = "the central lines"):
    """Convexity (up/down) per shell, looked up in the lines' own columns, then
    the reference file's attributes, then the outlines' attributes.

    Parameters
    ----------
    ids : array
        Shell ids of the lines.
    name : str
        The convexity field.
    columns : dict of str -> array
        The lines' own columns, one value per id.
    reference : dict
        :func:`read_reference`'s result (read with ``keep_fields="all"``).
    outlines : callable, optional
        Returns an :class:`oysterflow.outlines.Outlines` read with every field;
        called only when neither of the others has the field.
    required : bool
        The field was named: not finding it is an error rather than no groups.
    what : str
        Names the sources in that error.

    Returns
    -------
    ndarray of object
        The convexity of each id; ``""`` where unknown.
    """
    if name in columns:
        return np.asarray(columns[name]).astype(object)
    if name in reference["attributes"]:
        return _matched(ids, reference["ids"], reference["attributes"][name])
    if outlines is not None:
        found = outlines()
        if name in found.attributes:
            return _matched(ids, found.ids, found.attributes[name])
    if required:
        raise OysterflowError(f"convexity field {name!r} is not found in {what}")
    return np.full(len(ids), "", dtype=object)


def _matched(ids, source_ids, values):
    index = match(ids, source_ids)
    values = np.asarray(values, dtype=object)
    return np.where(index >= 0, values[np.maximum(index, 0)], "")


def evaluate_lines(ids, extracted, reference: dict, convexity=None, partial: bool = False,
                   ring_width: float = RING_WIDTH, rings: int = RINGS,
                   complete=None) -> dict:
    """Match extracted lines with references by id and compute every table.

    Parameters
    ----------
    ids : array
        Shell ids of the extracted lines.
    extracted : array of shapely LineString (Z) or None
        Extracted central lines; None for failed shells.
    reference : dict
        As returned by :func:`read_reference` (``ids``, ``lines``).
    convexity : array of str, optional
        Per extracted shell.
    partial : bool
        The extracted lines are part of the reef (one tile): references of
        other shells are expected and not listed as unmatched.
    complete : array of bool, optional
        False for fragments: they stay out of the comparison (only complete
        shells inform the lengths, paper section 3) and are listed as
        unmatched with reason ``fragment``.

    Returns
    -------
    dict of str -> dict of columns
        ``per_shell`` (:func:`compare`), ``table2`` (:func:`length_table`),
        ``buffers`` (:func:`buffer_table`) and ``unmatched``: ``shell_id`` and
        ``reason`` (``fragment``, ``no_reference``, ``no_extracted_line``,
        ``reference_without_shell``) of every shell left out.

    Examples
    --------
    >>> line = shapely.LineString([(0, 0), (1, 0)])
    >>> ref = {"ids": np.array([1, 2]), "lines": np.array([line, line])}
    >>> t = evaluate_lines([1, 2, 3], np.array([line, None, line]), ref)
    >>> t["unmatched"]["shell_id"].tolist(), t["unmatched"]["reason"].tolist()
    ([3, 2], ['no_reference', 'no_extracted_line'])
    """
    ids = np.asarray(ids)
    extracted = np.asarray(extracted, dtype=object)
    index = match(ids, reference["ids"])
    ref_lines = np.full(len(ids), None, dtype=object)
    ref_lines[index >= 0] = reference["lines"][index[index >= 0]]
    fragment = (np.zeros(len(ids), dtype=bool) if complete is None
                else ~np.asarray(complete, dtype=bool))
    kept = ~fragment
    per_shell = compare(ids[kept], extracted[kept], ref_lines[kept],
                        None if convexity is None else np.asarray(convexity, dtype=object)[kept],
                        ring_width, rings)
    no_ref = shapely.is_missing(ref_lines) & kept
    no_line = shapely.is_missing(extracted) & ~shapely.is_missing(ref_lines) & kept
    unmatched_ids = [ids[fragment], ids[no_ref], ids[no_line]]
    reasons = [np.full(fragment.sum(), "fragment", dtype=object),
               np.full(no_ref.sum(), "no_reference", dtype=object),
               np.full(no_line.sum(), "no_extracted_line", dtype=object)]
    if not partial:
        orphan = ~np.isin(np.arange(len(reference["ids"])), index)
        unmatched_ids.append(np.asarray(reference["ids"])[orphan])
        reasons.append(np.full(orphan.sum(), "reference_without_shell", dtype=object))
    return {
        "per_shell": per_shell,
        "table2": length_table(per_shell),
        "buffers": buffer_table(per_shell, ring_width),
        "unmatched": {"shell_id": np.concatenate(unmatched_ids),
                      "reason": np.concatenate(reasons)},
    }


def ring_shares(extracted, reference, ring_width: float = RING_WIDTH, rings: int = RINGS):
    """Length of each extracted line inside growing buffers around its reference.

    Parameters
    ----------
    extracted, reference : arrays of shapely LineString, same length
    ring_width : float
        Buffer step, m (paper: 0.005).
    rings : int
        Number of buffers (paper: 6, so up to 3 cm).

    Returns
    -------
    ndarray, shape (n, rings)
        Length (m) of the extracted line within ``k * ring_width`` of the
        reference, k = 1..rings (cumulative). Differences along axis 1 give
        the length in each ring.

    Examples
    --------
    >>> ext = np.array([shapely.LineString([(0, 0.007), (0.3, 0.007)])])
    >>> ref = np.array([shapely.LineString([(0, 0), (0.3, 0)])])
    >>> (ring_shares(ext, ref)[0] / 0.3).round(3)
    array([0., 1., 1., 1., 1., 1.])
    """
    n = len(extracted)
    radii = ring_width * np.arange(1, rings + 1)
    buffers = shapely.buffer(np.repeat(reference, rings), np.tile(radii, n), quad_segs=8)
    inside = shapely.intersection(np.repeat(shapely.force_2d(extracted), rings), buffers)
    return shapely.length(inside).reshape(n, rings)


def compare(ids, extracted, reference, convexity=None, ring_width: float = RING_WIDTH,
            rings: int = RINGS) -> dict:
    """Per-shell comparison of extracted and reference central lines.

    Parameters
    ----------
    ids : array
        Shell ids.
    extracted, reference : arrays of shapely LineString or None
        Matched lines (same order as ``ids``); None where missing.
    convexity : array of str, optional
        ``"up"`` / ``"down"`` (any labels work) for the split figures.

    Returns
    -------
    dict of str -> ndarray
        Per-shell columns for the shells with both lines: ``shell_id``,
        ``convexity``, ``length_extracted``, ``length_reference`` (m),
        ``ratio`` (extracted / reference), ``within_1`` ... ``within_<n>``
        (share of the extracted length within k rings) and ``ring_1`` ...
        (share in each ring), ``beyond`` (share outside the last ring).

    Examples
    --------
    >>> ext = np.array([shapely.LineString([(0, 0.002), (0.31, 0.002)])])
    >>> ref = np.array([shapely.LineString([(0, 0), (0.30, 0)])])
    >>> c = compare([1], ext, ref)
    >>> round(float(c["ratio"][0]), 4), round(float(c["within_1"][0]), 2)
    (1.0333, 0.98)
    """
    ids = np.asarray(ids)
    extracted = shapely.force_2d(np.asarray(extracted, dtype=object))
    reference = np.asarray(reference, dtype=object)
    both = ~shapely.is_missing(extracted) & ~shapely.is_missing(reference)
    extracted, reference = extracted[both], reference[both]
    length = shapely.length(extracted)
    within = ring_shares(extracted, reference, ring_width, rings)
    with np.errstate(divide="ignore", invalid="ignore"):
        cum = within / length[:, None]
    share = np.diff(cum, axis=1, prepend=0.0)
    out = {
        "shell_id": ids[both],
        "convexity": (np.asarray(convexity, dtype=object)[both] if convexity is not None
                      else np.full(both.sum(), "", dtype=object)),
        "length_extracted": length,
        "length_reference": shapely.length(reference),
    }
    out["ratio"] = out["length_extracted"] / out["length_reference"]
    for k in range(rings):
        out[f"within_{k + 1}"] = cum[:, k]
    for k in range(rings):
        out[f"ring_{k + 1}"] = share[:, k]
    out["beyond"] = 1.0 - cum[:, -1]
    return out


def _groups(convexity):
    """('all', mask) and one (label, mask) per convexity value present."""
    convexity = np.asarray(convexity, dtype=object).astype(str)
    groups = [("all", np.ones(len(convexity), dtype=bool))]
    for label in sorted(set(convexity) - {"", "None", "nan"}):
        groups.append((label, convexity == label))
    return groups


def length_table(per_shell: dict) -> dict:
    """The paper's Table 2, overall and by convexity.

    Returns one row per group (``all``, then each convexity) and line
    (``extracted``, ``reference``): ``n``, ``min``, ``max``, ``sum``,
    ``mean``, ``std`` (sample, m) and ``ratio_of_sums`` (extracted /
    reference, the paper's 101.5%) on both rows of the group.

    Examples
    --------
    >>> t = length_table({"length_extracted": np.array([0.2, 0.3]),
    ...                   "length_reference": np.array([0.2, 0.28]),
    ...                   "convexity": np.array(["up", "down"], dtype=object)})
    >>> t["group"].tolist()[:2], round(float(t["ratio_of_sums"][0]), 4)
    (['all', 'all'], 1.0417)
    """
    rows = []
    for group, mask in _groups(per_shell["convexity"]):
        ext, ref = per_shell["length_extracted"][mask], per_shell["length_reference"][mask]
        ratio = ext.sum() / ref.sum() if len(ref) else np.nan
        for line, values in (("extracted", ext), ("reference", ref)):
            empty = len(values) == 0
            rows.append({
                "group": group, "line": line, "n": len(values),
                "min": np.nan if empty else values.min(),
                "max": np.nan if empty else values.max(),
                "sum": values.sum(),
                "mean": np.nan if empty else values.mean(),
                "std": values.std(ddof=1) if len(values) > 1 else np.nan,
                "ratio_of_sums": ratio,
            })
    return _columns(rows)


def buffer_table(per_shell: dict, ring_width: float = RING_WIDTH) -> dict:
    """Length-weighted share of the extracted lines in each ring (paper Fig. 9).

    One row per group (``all``, each convexity) and ring: ``ring`` (1..n, and
    ``beyond``), ``inner_m``, ``outer_m`` (ring radii, m), ``share`` (of the
    group's total extracted length in this ring) and ``cumulative``.

    Examples
    --------
    >>> t = buffer_table({"length_extracted": np.array([1.0, 3.0]),
    ...                   "within_1": np.array([1.0, 0.0]), "within_2": np.array([1.0, 1.0]),
    ...                   "convexity": np.array(["", ""], dtype=object)})
    >>> t["share"].tolist(), t["cumulative"].tolist()
    ([0.25, 0.75, 0.0], [0.25, 1.0, 1.0])
    """
    rings = sum(1 for k in per_shell if k.startswith("within_"))
    length = per_shell["length_extracted"]
    rows = []
    for group, mask in _groups(per_shell["convexity"]):
        total = length[mask].sum()
        cum = np.array([(per_shell[f"within_{k + 1}"][mask] * length[mask]).sum()
                        for k in range(rings)]) / total if total > 0 else np.full(rings,
                                                                                     np.nan)
        share = np.diff(cum, prepend=0.0)
        for k in range(rings):
            rows.append({"group": group, "n": int(mask.sum()), "ring": str(k + 1),
                         "inner_m": k * ring_width, "outer_m": (k + 1) * ring_width,
                         "share": share[k], "cumulative": cum[k]})
        rows.append({"group": group, "n": int(mask.sum()), "ring": "beyond",
                     "inner_m": rings * ring_width, "outer_m": np.inf,
                     "share": 1.0 - cum[-1], "cumulative": 1.0})
    return _columns(rows)


def _columns(rows):
    return {name: np.array([r[name] for r in rows]) for name in rows[0]}


def write_csv(path, columns: dict) -> None:
    """Write columns as CSV atomically (temporary file renamed into place)."""
    import pyarrow.csv

    from oysterflow.geoparquet import arrow_table

    with atomic_path(path) as tmp:
        pyarrow.csv.write_csv(arrow_table(columns, nan_as_null=True), tmp)


def write_tables(stem, columns: dict) -> list[Path]:
    """Write columns as ``<stem>.csv`` and ``<stem>.parquet``; return both paths."""
    from oysterflow.geoparquet import arrow_table, write_table

    stem = Path(stem)
    csv, parquet = stem.with_suffix(".csv"), stem.with_suffix(".parquet")
    write_csv(csv, columns)
    write_table(parquet, arrow_table(columns, nan_as_null=True))
    return [csv, parquet]
