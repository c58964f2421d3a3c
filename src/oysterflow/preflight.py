"""Refuse, before any job, what a run would fail on: from headers only.

The workflow calls :func:`check` at parse time, so ``snakemake -n`` already
refuses (each with a message naming the file and the reason):

* an outline file that cannot be read, duplicate or missing ids, a
  geographic or non-metre CRS (:func:`oysterflow.outlines.read_features`);
* a cloud file that is missing, unreadable or corrupt
  (:func:`oysterflow.pointcloud.check_file`: header, VLRs, point counts, the
  LAZ chunk table);
* the ``points_crs`` policy (:func:`oysterflow.pointcloud.check_cloud`): a
  cloud without CRS takes the outlines', the files must agree, a declared
  CRS goes by the mode;
* a cloud file whose header bounds hold no outline: the wrong file, or a
  cloud in another CRS than it declares (a cloud 1 km away gives only
  ``failed:no_points`` rows after the whole run).

No point is decoded. ``oysterflow preflight`` runs the same checks by hand.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from oysterflow.atomic import atomic_path
from oysterflow.errors import OysterflowError

# Words that unset an optional config key on the command line
# (`--config reference=null`); Snakemake passes them on as strings.
UNSET = ("null", "none", "")


@dataclass
class Report:
    """What the checks found: the counts and the notes to tell the user once."""

    n_outlines: int
    n_files: int
    n_points: int
    notes: list = field(default_factory=list)


def unset_optional(config: dict, schema: dict) -> dict:
    """Turn ``null``, ``none`` or an empty value into None wherever the schema allows null.

    Parameters
    ----------
    config : dict
        The workflow config, changed in place (nested sections included).
    schema : dict
        Its JSON schema (``workflow/schemas/config.schema.yaml``).

    Returns
    -------
    dict
        ``config``.

    Examples
    --------
    >>> schema = {"properties": {"reference": {"type": ["string", "null"]},
    ...                          "results": {"type": "string"}}}
    >>> unset_optional({"reference": "None", "results": "null"}, schema)
    {'reference': None, 'results': 'null'}
    """
    for key, spec in schema.get("properties", {}).items():
        value = config.get(key)
        if isinstance(value, dict):
            unset_optional(value, spec)
        elif (isinstance(value, str) and value.strip().lower() in UNSET
              and "null" in np.atleast_1d(spec.get("type", [])).tolist()):
            config[key] = None
    return config


def outline_bounds(path, layer=None, id_field=None):
    """Ids, envelopes ``(n, 4)`` and CRS of the outlines; ids checked unique.

    Raises
    ------
    OysterflowError
        Unreadable file or layer, no id field, duplicate or missing ids, a
        geographic or non-metre CRS.
    """
    import shapely

    from oysterflow.outlines import read_features

    features = read_features(path, layer, id_field)
    return features["ids"], shapely.bounds(features["geometry"]), features["crs"]


def check(outlines, points, layer=None, id_field=None, points_crs: str = "check") -> Report:
    """Check the outlines and every cloud header against each other.

    Parameters
    ----------
    outlines : str or Path
        The outline file.
    points : path, glob or list of them
        The cloud files (LAS/LAZ/COPC).
    layer, id_field : str, optional
        As for :func:`oysterflow.outlines.read_outlines`.
    points_crs : {"check", "transform", "ignore"}
        The CRS mode (:func:`oysterflow.pointcloud.crs_transform`).

    Returns
    -------
    Report

    Raises
    ------
    OysterflowError
        The first problem found, naming the file.

    Examples
    --------
    >>> check("reef.gpkg", ["scans/*.laz"]).notes    # doctest: +SKIP
    ["the point cloud declares no CRS: taken to be the outlines' (ETRS89 / UTM zone 33N)"]
    """
    from oysterflow.pointcloud import check_cloud

    ids, bounds, crs = outline_bounds(outlines, layer, id_field)
    notes: list[str] = []
    files, transforms = check_cloud(points, crs, points_crs, report=notes.append)
    drawn = bounds[~np.isnan(bounds).any(axis=1)]
    if len(drawn):
        for f, transform in zip(files, transforms, strict=True):
            if f.point_count:
                _check_overlap(f, _file_box(f, transform), drawn, outlines)
    return Report(len(ids), len(files), sum(f.point_count for f in files), notes)


def _file_box(f, transform):
    """The file's header bounds in the outlines' CRS (x0, y0, x1, y1)."""
    box = (f.mins[0], f.mins[1], f.maxs[0], f.maxs[1])
    if transform is None:
        return box
    return transform.transformer.transform_bounds(*box)


def _check_overlap(f, box, drawn, outlines_path, slack: float = 1e-3):
    """Refuse a file whose bounds meet no outline's envelope (``slack`` m: the
    header bounds are rounded to the file's scale)."""
    x0, y0, x1, y1 = box
    meets = ((drawn[:, 0] <= x1 + slack) & (drawn[:, 2] >= x0 - slack)
             & (drawn[:, 1] <= y1 + slack) & (drawn[:, 3] >= y0 - slack))
    if meets.any():
        return
    ext = (drawn[:, 0].min(), drawn[:, 1].min(), drawn[:, 2].max(), drawn[:, 3].max())
    raise OysterflowError(
        f"{f.path}: no outline lies within the file's bounds: its points cover "
        f"{_extent(box)}, the {len(drawn)} outlines of {outlines_path} cover {_extent(ext)} "
        "(in the outlines' CRS). Is it the wrong file, or is the cloud in another CRS than "
        "its header says (see points_crs)?")


def _extent(box) -> str:
    x0, y0, x1, y1 = box
    return f"x {x0:.2f} to {x1:.2f}, y {y0:.2f} to {y1:.2f}"


def check_once(stamp, outlines, points, layer=None, id_field=None,
               points_crs: str = "check") -> Report:
    """:func:`check`, skipped while the inputs are those of the last check that passed.

    ``stamp`` (a small JSON file) keeps the size and modification time of
    every input and the settings of the last check that passed, with its
    report; a repeated dry run then reads no header again.

    Parameters
    ----------
    stamp : str or Path
        Where the last passed check is kept (the workflow: ``.snakemake/oysterflow/``).
    outlines, points, layer, id_field, points_crs
        As for :func:`check`.
    """
    from oysterflow.pointcloud import expand_paths

    stamp = Path(stamp)
    files = [outlines, *expand_paths(points)]
    key = hashlib.sha256(repr(([(os.path.abspath(f), os.stat(f).st_size, os.stat(f).st_mtime_ns)
                                for f in files], layer, id_field, points_crs)).encode()).hexdigest()
    try:
        kept = json.loads(stamp.read_text())
        if kept["key"] == key:
            return Report(**kept["report"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    report = check(outlines, points, layer, id_field, points_crs)
    with atomic_path(stamp) as tmp:
        tmp.write_text(json.dumps({"key": key, "report": asdict(report)}))
    return report


def summary(report: Report) -> str:
    """One line for the log."""
    return (f"preflight: {report.n_outlines:,} outlines, {report.n_files} cloud file(s) of "
            f"{report.n_points:,} points: headers, CRS, extents and ids are fine")
