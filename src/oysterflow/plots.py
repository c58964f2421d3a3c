"""Figures of the reef and its shells for the Snakemake report.

Each function takes columns (numpy arrays, shapely geometries) and returns a
:class:`matplotlib.figure.Figure`; :func:`save` writes it as PNG atomically.
Figures are built without pyplot, so nothing depends on a display or a
global backend. Lengths are shown in cm (the paleontologist's unit for
shells of 8-58 cm), areas in cm², map coordinates in m.

The figures follow Djuricic et al. (2016): 2D vs 3D length with the 10% line
and the flag threshold's (the paper's 20%; Fig. 5 left), residual vs projected
area (Fig. 5 right), the histogram of absolute residuals by overlap level (Fig. 7), the buffer-wise
centring accuracy (Fig. 9), and a gallery for the third evaluation criterion,
visual appearance (section 3.1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from oysterflow import metrics
from oysterflow.atomic import atomic_path

CM = 100.0
COLORS = {"ok": "#4a6fa5", "curved": "#d62728", "encrusted": "#ff7f0e", "residual": "#9467bd",
          "fit": "#2ca02c", "failed": "#7f7f7f"}
STYLE = {"font.size": 11, "axes.titlesize": 12, "axes.labelsize": 11, "legend.fontsize": 10}
GALLERY_SIZE = 24


def save(fig: Figure, path, dpi: int = 120) -> Path:
    """Write a figure as PNG atomically (temporary file renamed into place)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    return Path(path)


def _figure(width=7.5, height=5.0, **kw) -> Figure:
    return Figure(figsize=(width, height), layout="constrained", **kw)


def _styled(plot):
    """Draw with the report's font sizes without touching global settings."""
    import functools

    import matplotlib

    @functools.wraps(plot)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(STYLE):
            return plot(*args, **kwargs)

    return wrapper


def shell_classes(shells):
    """Display class of each shell: curved, encrusted, residual, failed or ok."""
    n = len(shells["status"])
    out = np.full(n, "ok", dtype=object)
    for name in ("residual", "encrusted", "curved"):
        flag = shells.get(f"flag_{name}")
        if flag is not None:
            out[np.asarray(flag, dtype=bool)] = name
    out[np.asarray(shells["status"]).astype(str) != "ok"] = "failed"
    return out


def _finite(*arrays):
    keep = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        keep &= np.isfinite(np.asarray(a, dtype=float))
    return keep


@_styled
def size_frequency(length_2d, length_3d=None, bin_width: float = 0.02) -> Figure:
    """Size-frequency histogram of the central-line lengths (2D and, if given, 3D).

    Examples
    --------
    >>> fig = size_frequency(np.random.default_rng(0).normal(0.27, 0.08, 500))
    >>> fig.axes[0].get_xlabel()
    'Central line length (cm)'
    """
    fig = _figure()
    ax = fig.add_subplot()
    series = [("2D", np.asarray(length_2d, dtype=float), COLORS["ok"])]
    if length_3d is not None and np.isfinite(np.asarray(length_3d, dtype=float)).any():
        series.append(("3D", np.asarray(length_3d, dtype=float), COLORS["curved"]))
    values = np.concatenate([s[1][np.isfinite(s[1])] for s in series])
    if len(values) == 0:
        return _empty(fig, ax, "no measured shells")
    top = np.ceil(values.max() / bin_width) * bin_width
    bins = np.arange(0, top + bin_width / 2, bin_width) * CM
    for label, v, color in series:
        v = v[np.isfinite(v)] * CM
        ax.hist(v, bins=bins, histtype="bar" if label == "2D" else "step", lw=2,
                alpha=0.6 if label == "2D" else 1.0, color=color,
                label=f"{label}: n={len(v)}, mean {v.mean():.1f} cm, median {np.median(v):.1f} cm")
    ax.set_xlabel("Central line length (cm)")
    ax.set_ylabel(f"Number of shells per {bin_width * CM:g} cm class")
    ax.set_title("Size-frequency distribution")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return fig


def _empty(fig, ax, message):
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes, fontsize=14)
    ax.set_axis_off()
    return fig


@_styled
def length_2d_3d(shells, threshold: float = metrics.CURVED_THRESHOLD) -> Figure:
    """3D vs 2D central-line length with the 1:1, +10% and flag threshold lines
    (paper Fig. 5, whose threshold is +20%).

    ``shells`` is a dict of columns (``length_2d``, ``length_3d``, ``status``
    and the flags) as in ``shells.parquet``; ``threshold`` is the merge's
    ``curved_threshold``.
    """
    fig = _figure(7.0, 6.5)
    ax = fig.add_subplot()
    l2 = np.asarray(shells["length_2d"], dtype=float) * CM
    l3 = np.asarray(shells["length_3d"], dtype=float) * CM
    keep = _finite(l2, l3)
    if not keep.any():
        return _empty(fig, ax, "no shell has both a 2D and a 3D length")
    top = max(l2[keep].max(), l3[keep].max()) * 1.05
    x = np.array([0, top])
    for factor, style, label in ((1.0, "-", "3D = 2D"), (1.1, "--", "+10%"),
                                 (1 + threshold, ":", f"+{threshold:.0%} (flag threshold)")):
        ax.plot(x, factor * x, style, color="black", lw=1.2, label=label)
    _scatter_classes(ax, l2, l3, keep, shell_classes(shells), threshold)
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_aspect("equal")
    ax.set_xlabel("2D central line length (cm)")
    ax.set_ylabel("3D central line length (cm)")
    ax.set_title(f"2D vs 3D length, {keep.sum()} shells")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    return fig


def _scatter_classes(ax, x, y, keep, classes, threshold):
    """One scatter layer per shell class, flagged shells drawn larger on top."""
    for name in ("ok", "residual", "curved", "encrusted"):
        m = keep & (classes == name)
        if m.any():
            ax.scatter(x[m], y[m], s=14 if name == "ok" else 30, color=COLORS[name],
                       alpha=0.6 if name == "ok" else 0.9, label=_label(name, m.sum(), threshold),
                       edgecolor="none")


def _label(name, n, threshold):
    text = {"ok": "no flag", "residual": f"rel. residual > {threshold:.0%}, overlap unknown",
            "curved": "flag_curved (overlap 0)", "encrusted": "flag_encrusted (overlap > 0)",
            "failed": "failed", "fit": "fallback end (fit)"}[name]
    return f"{text} ({n})"


@_styled
def residual_histogram(residual, overlap=None, bin_width: float = 0.01) -> Figure:
    """Histogram of |3D - 2D| residuals, stacked by overlap level (paper Fig. 7).

    With overlap levels, a second panel shows the residuals of each level.
    """
    residual = np.abs(np.asarray(residual, dtype=float)) * CM
    keep = np.isfinite(residual)
    with_levels = overlap is not None and np.isfinite(np.asarray(overlap, dtype=float)).any()
    fig = _figure(11.0 if with_levels else 7.5, 5.0)
    ax = fig.add_subplot(1, 2 if with_levels else 1, 1)
    if not keep.any():
        return _empty(fig, ax, "no residuals (no 3D lengths)")
    bins = np.arange(0, np.ceil(residual[keep].max() / (bin_width * CM)) + 1) * bin_width * CM
    if len(bins) < 2:
        bins = np.array([0, bin_width * CM])
    if with_levels:
        level = np.asarray(overlap, dtype=float)
        levels = np.unique(level[keep & np.isfinite(level)]).astype(int)
        data = [residual[keep & (level == v)] for v in levels]
        ax.hist(data, bins=bins, stacked=True, label=[f"overlap {v} ({len(d)})"
                                                      for v, d in zip(levels, data, strict=True)],
                color=[_level_color(v) for v in levels])
        ax.legend(title="Overlap level")
        box = fig.add_subplot(1, 2, 2)
        box.boxplot(data, tick_labels=[str(v) for v in levels])
        for i, d in enumerate(data):
            jitter = np.random.default_rng(i).uniform(-0.15, 0.15, len(d))
            box.scatter(i + 1 + jitter, d, s=8, alpha=0.4, color=_level_color(levels[i]))
        box.set_xlabel("Overlap level")
        box.set_ylabel("|3D - 2D length| (cm)")
        box.set_title("Residuals by overlap level")
        box.grid(alpha=0.3)
    else:
        ax.hist(residual[keep], bins=bins, color=COLORS["ok"])
    ax.set_xlabel("|3D - 2D length| (cm)")
    ax.set_ylabel("Number of shells")
    ax.set_title(f"Absolute residuals, {keep.sum()} shells "
                 f"(median {np.median(residual[keep]):.1f} cm, max {residual[keep].max():.1f} cm)")
    ax.grid(alpha=0.3)
    return fig


def _level_color(level):
    return ["#4a6fa5", "#ffbb78", "#ff7f0e", "#d62728"][min(int(level), 3)]


@_styled
def residual_vs_area(shells, threshold: float = metrics.CURVED_THRESHOLD) -> Figure:
    """3D - 2D residual vs projected outline area (paper Fig. 5 right); ``threshold``
    names the flags in the legend."""
    fig = _figure()
    ax = fig.add_subplot()
    area = np.asarray(shells["area"], dtype=float) * CM**2
    residual = np.asarray(shells["residual"], dtype=float) * CM
    keep = _finite(area, residual)
    if not keep.any():
        return _empty(fig, ax, "no residuals (no 3D lengths)")
    _scatter_classes(ax, area, residual, keep, shell_classes(shells), threshold)
    ax.axhline(0, color="black", lw=1)
    ax.set_xlabel("Projected outline area (cm²)")
    ax.set_ylabel("Residual, 3D - 2D length (cm)")
    ax.set_title("Residual vs projected area")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    return fig


@_styled
def azimuth_rose(azimuth, bin_width: float = 15.0) -> Figure:
    """Rose diagram of hinge -> distal azimuths with the Rayleigh tests on it.

    The directional test asks whether shells point one way (e.g. a
    unidirectional current); the axial one (angles doubled) whether they lie
    along one axis (e.g. waves or a back-and-forth flow, as in storm or
    tsunami deposits).
    """
    azimuth = np.asarray(azimuth, dtype=float)
    azimuth = azimuth[np.isfinite(azimuth)]
    fig = _figure(7.0, 7.5)
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    if len(azimuth) == 0:
        return _empty(fig, ax, "no azimuths")
    edges = np.arange(0, 360 + bin_width / 2, bin_width)
    counts, _ = np.histogram(azimuth % 360, bins=edges)
    ax.bar(np.radians(edges[:-1]), counts, width=np.radians(bin_width), align="edge",
           color=COLORS["ok"], edgecolor="white", alpha=0.85)
    mean, r, p = metrics.rayleigh(azimuth)
    axis_mean, axis_r, axis_p = metrics.rayleigh(azimuth, axial=True)
    top = counts.max()
    ax.annotate("", xy=(np.radians(mean), r * top), xytext=(0, 0),
                arrowprops={"arrowstyle": "-|>", "color": COLORS["curved"], "lw": 2.5})
    ax.set_xticks(np.radians(np.arange(0, 360, 45)), ["N", "NE", "E", "SE", "S", "SW", "W",
                                                       "NW"])
    ax.set_title(f"Shell azimuths (hinge to distal), n = {len(azimuth)}\n"
                 f"{bin_width:g}° classes; radius = number of shells", pad=12)
    fig.text(0.5, 0.01,
             f"Rayleigh test, directions: mean {mean:.0f}°, R = {r:.2f}, {_p(p)} (red arrow)\n"
             f"Rayleigh test, axes: mean axis {axis_mean:.0f}°/{(axis_mean + 180) % 360:.0f}°, "
             f"R = {axis_r:.2f}, {_p(axis_p)}", ha="center", va="bottom", fontsize=11)
    fig.get_layout_engine().set(rect=(0, 0.09, 1, 0.91))
    return fig


def _p(p):
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


@_styled
def buffer_accuracy(buffers) -> Figure:
    """Share of the extracted line length per 0.5 cm ring around the reference (Fig. 9).

    ``buffers`` is the ``buffers`` table of :func:`oysterflow.evaluate.buffer_table`.
    """
    fig = _figure(11.0, 5.0)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    group = np.asarray(buffers["group"]).astype(str)
    ring = np.asarray(buffers["ring"]).astype(str)
    groups = list(dict.fromkeys(group))
    inner = np.asarray(buffers["inner_m"], dtype=float) * CM
    outer = np.asarray(buffers["outer_m"], dtype=float) * CM
    first = group == groups[0]
    labels = [f"{a:g}-{b:g}" if np.isfinite(b) else f"> {a:g}"
              for a, b in zip(inner[first], outer[first], strict=True)]
    x = np.arange(len(labels))
    width = 0.8 / len(groups)
    colors = {"all": "#4a6fa5", "down": "#ff7f0e", "up": "#2ca02c"}
    for i, g in enumerate(groups):
        m = group == g
        n = int(np.asarray(buffers["n"])[m][0])
        share = np.asarray(buffers["share"], dtype=float)[m] * 100
        color = colors.get(g, f"C{i}")
        name = "overall" if g == "all" else f"convex {g}"
        bars = left.bar(x + (i - (len(groups) - 1) / 2) * width, share, width, color=color,
                        label=f"{name} ({n} shells)")
        left.bar_label(bars, fmt="%.0f", fontsize=8, padding=1)
        cum = np.asarray(buffers["cumulative"], dtype=float)[m & (ring != "beyond")] * 100
        right.plot(x[:-1], cum, "o-", color=color, label=f"{name} ({n} shells)")
    left.set_xticks(x, labels, rotation=30)
    left.set_xlabel("Distance ring around the reference line (cm)")
    left.set_ylabel("Share of extracted line length (%)")
    left.set_title("Buffer-wise")
    left.legend()
    left.grid(alpha=0.3, axis="y")
    right.set_xticks(x[:-1], [f"≤ {b:g}" for b in outer[first][:-1]])
    right.set_xlabel("Distance from the reference line (cm)")
    right.set_ylabel("Cumulative share of extracted line length (%)")
    right.set_ylim(min(50, right.get_ylim()[0]), 101)
    right.set_title("Cumulative")
    right.legend(loc="lower right")
    right.grid(alpha=0.3)
    return fig


@_styled
def reef_map(outlines=None, lines=None, classes=None, tiles=None, tile_ids=None,
             threshold: float = metrics.CURVED_THRESHOLD) -> Figure:
    """Map of the outlines, central lines and tiles.

    Parameters
    ----------
    outlines : array of shapely Polygon or None, optional
    lines : array of shapely LineString (Z) or None, optional
    classes : array of str, optional
        Display class per line (``ok``, ``curved``, ``encrusted``...), to
        highlight flagged shells.
    tiles : array of shapely Polygon, optional
        Tile squares (the tile index).
    tile_ids : array of str, optional
        Labels of the tiles.
    threshold : float
        The flags' rel_residual threshold, for the legend.
    """
    geoms = [g for g in (outlines, lines, tiles) if g is not None]
    present = np.concatenate([np.asarray(g, dtype=object) for g in geoms]) if geoms else []
    present = [g for g in present if g is not None and not g.is_empty]
    if not present:
        fig = _figure()
        return _empty(fig, fig.add_subplot(), "nothing to map")
    xmin, ymin, xmax, ymax = shapely.total_bounds(np.array(present, dtype=object))
    origin = np.floor(np.array([xmin, ymin]))
    aspect = (ymax - ymin) / max(xmax - xmin, 1e-9)
    fig = _figure(10.0, float(np.clip(10.0 * aspect, 4, 14)) + 0.8)
    ax = fig.add_subplot()
    # Drawn at 120 dpi: detail under half a pixel is simplified away (a whole reef's
    # outlines have millions of vertices).
    pixel = max(xmax - xmin, ymax - ymin) / (10.0 * 120)
    if tiles is not None:
        for i, box in enumerate(tiles):
            bx0, by0, bx1, by1 = box.bounds
            ax.add_patch(Rectangle((bx0 - origin[0], by0 - origin[1]), bx1 - bx0, by1 - by0,
                                   fill=False, edgecolor="#999999", lw=1, ls="--"))
            if tile_ids is not None:
                ax.text(bx0 - origin[0] + 0.05, by1 - origin[1] - 0.05, str(tile_ids[i]),
                        ha="left", va="top", fontsize=8, color="#666666")
    if outlines is not None:
        outlines = np.asarray(outlines, dtype=object)
        kind = (np.full(len(outlines), "ok", dtype=object) if classes is None
                else np.asarray(classes, dtype=object))
        present = ~shapely.is_missing(outlines)
        polys = _pieces(shapely.get_exterior_ring(outlines[present]), origin, pixel)
        # Flagged outlines get a light tint of the flag's colour and its edge,
        # so their central line (drawn in the full colour) stays visible.
        names, which = np.unique(kind[present].astype(str), return_inverse=True)
        faces = np.array([to_rgba(COLORS[k], 0.3) if k != "ok" else to_rgba("#e8dcc2")
                          for k in names]).reshape(-1, 4)[which.ravel()]
        edges = np.array([to_rgba(COLORS[k] if k != "ok" else "#8c6d46")
                          for k in names]).reshape(-1, 4)[which.ravel()]
        ax.add_collection(PolyCollection(polys, facecolors=faces, edgecolors=edges, lw=0.6))
    if lines is not None:
        lines = np.asarray(lines, dtype=object)
        classes = np.full(len(lines), "ok", dtype=object) if classes is None else classes
        for name in ("ok", "residual", "encrusted", "curved"):
            m = (classes == name) & ~shapely.is_missing(lines)
            if m.any():
                segs = _pieces(lines[m], origin, pixel)
                ax.add_collection(LineCollection(segs, colors=COLORS[name],
                                                 lw=0.9 if name == "ok" else 1.8,
                                                 label=_label(name, m.sum(), threshold)))
    ax.set_xlim(xmin - origin[0] - 0.2, xmax - origin[0] + 0.2)
    ax.set_ylim(ymin - origin[1] - 0.2, ymax - origin[1] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel(f"Easting - {origin[0]:.0f} (m)")
    ax.set_ylabel(f"Northing - {origin[1]:.0f} (m)")
    n_out = 0 if outlines is None else int((~shapely.is_missing(np.asarray(outlines))).sum())
    ax.set_title(f"Reef map: {n_out} outlines, central lines"
                 + (f", {len(tiles)} tiles (dashed)" if tiles is not None else ""))
    if lines is not None:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3, fontsize=9,
                  frameon=False)
    return fig


def _pieces(geometries, origin, pixel):
    """The 2D vertex arrays of lines or rings, simplified to half a ``pixel``, minus
    ``origin``."""
    simple = shapely.simplify(geometries, pixel / 2, preserve_topology=False)
    xy, which = shapely.get_coordinates(simple, return_index=True)
    cuts = np.searchsorted(which, np.arange(1, len(geometries)))
    return np.split(xy - origin, cuts)


def suspicious(shells, n: int = GALLERY_SIZE):
    """Indices of the ``n`` most suspicious shells, most suspicious first, and why.

    Flagged shells (rel_residual over the threshold) come first, then shells
    whose hinge or distal end fell back to a line fit, then failed shells,
    then the least certain lengths (``qa_score``, :mod:`oysterflow.uncertainty`;
    the largest relative residuals when there is none); ties go by the same
    score, then id.

    Examples
    --------
    >>> s = {"status": np.array(["ok", "ok", "failed:x"]), "rel_residual": np.array(
    ...     [0.05, 0.3, np.nan]), "flag_residual": np.array([False, True, False])}
    >>> suspicious(s, 2)
    (array([1, 2]), ['rel. residual 30%', 'failed:x'])
    """
    status = np.asarray(shells["status"]).astype(str)
    rel = np.abs(np.asarray(shells.get("rel_residual", np.full(len(status), np.nan)),
                            dtype=float))
    flagged = np.zeros(len(status), dtype=bool)
    for name in ("flag_residual", "flag_curved", "flag_encrusted"):
        if name in shells:
            flagged |= np.asarray(shells[name], dtype=bool)
    fit = np.zeros(len(status), dtype=bool)
    for end in ("hinge_rule", "distal_rule"):
        if end in shells:
            fit |= np.asarray(shells[end]).astype(str) == "fit"
    rank = np.select([flagged, fit & (status == "ok"), status != "ok"], [3, 2, 1], 0)
    qa = np.asarray(shells["qa_score"], dtype=float) if "qa_score" in shells else None
    score = rel if qa is None else qa
    order = np.lexsort((np.arange(len(status)), -np.nan_to_num(score, nan=-1.0), -rank))[:n]
    reasons = []
    for i in order:
        if rank[i] == 3:
            reasons.append(f"rel. residual {rel[i]:.0%}")
        elif rank[i] == 2:
            ends = [e.split("_")[0] for e in ("hinge_rule", "distal_rule")
                    if e in shells and str(shells[e][i]) == "fit"]
            reasons.append(f"{'+'.join(ends)} end by fit")
        elif rank[i] == 1:
            reasons.append(str(status[i]))
        elif qa is not None and np.isfinite(qa[i]):
            reasons.append(f"length ±{qa[i]:.1%}")
        else:
            reasons.append(f"rel. residual {rel[i]:.0%}" if np.isfinite(rel[i]) else "")
    return order, reasons


@_styled
def qa_gallery(shells, outlines=None, n: int = GALLERY_SIZE, columns: int = 6) -> Figure:
    """The most suspicious shells, each with outline, central line and numbers.

    Serves the paper's third evaluation criterion, visual appearance. The
    hinge end of each line is marked with a dot.
    """
    order, reasons = suspicious(shells, n)
    classes = shell_classes(shells)
    kinds = ["fit" if "fit" in r and classes[i] == "ok" else classes[i]
             for i, r in zip(order, reasons, strict=True)]
    rows = max(1, int(np.ceil(len(order) / columns)))
    fig = _figure(3.0 * columns, 3.9 * rows)
    if len(order) == 0:
        return _empty(fig, fig.add_subplot(), "no shells")
    lines = np.asarray(shells["geometry"], dtype=object)
    ids = np.asarray(shells["shell_id"])
    for k, (i, reason) in enumerate(zip(order, reasons, strict=True)):
        ax = fig.add_subplot(rows, columns, k + 1)
        outline = None if outlines is None else outlines[i]
        if outline is not None:
            # a collection, not ax.fill: the panel's limits come from _scale_bar, and
            # a patch would walk its hundreds of vertices to update them
            ax.add_collection(PolyCollection([np.asarray(outline.exterior.coords)],
                                             facecolors="#e8dcc2", edgecolors="#8c6d46",
                                             lw=1), autolim=False)
        line = lines[i]
        if line is not None:
            xy = shapely.get_coordinates(line)
            ax.plot(xy[:, 0], xy[:, 1], color=COLORS["curved"], lw=1.8)
            ax.plot(*xy[0], "o", color="black", ms=5)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        _scale_bar(ax, outline if outline is not None else line)
        ax.set_title(f"#{ids[i]}: {reason}", fontsize=10, color=COLORS[kinds[k]])
        ax.set_xlabel(_numbers(shells, i), fontsize=8.5, family="monospace", loc="left")
    fig.suptitle("QA gallery: most suspicious shells (outline, central line, dot = hinge)",
                 fontsize=13)
    return fig


def _numbers(shells, i):
    def value(name, scale=1.0, fmt="{:.1f}"):
        if name not in shells:
            return "-"
        v = float(shells[name][i])
        return fmt.format(v * scale) if np.isfinite(v) else "-"

    text = [f"2D {value('length_2d', CM)} cm  3D {value('length_3d', CM)} cm",
            f"res {value('rel_residual', 100, '{:.0f}')}%  az {value('azimuth', 1, '{:.0f}')}°"]
    ends = [str(shells[e][i]) for e in ("hinge_rule", "distal_rule") if e in shells]
    if ends:
        text.append("ends " + "/".join(ends))
    if "overlap" in shells and np.isfinite(float(shells["overlap"][i])):
        text[-1] += f"  overlap {int(shells['overlap'][i])}"
    return "\n".join(text)


def _scale_bar(ax, geom):
    """A 5 cm bar (10 cm for large shells) in the panel's top right."""
    if geom is None:
        return
    x0, y0, x1, y1 = geom.bounds
    size = max(x1 - x0, y1 - y0)
    bar = 0.1 if size > 0.35 else 0.05
    pad = 0.08 * size
    ax.set_xlim(x0 - pad, x0 + size + pad)
    ax.set_ylim(y0 - pad, y0 + size + 2 * pad)
    ax.plot([x0 + size - bar, x0 + size], [y0 + size + pad] * 2, color="black", lw=2)
    ax.text(x0 + size - bar / 2, y0 + size + 1.2 * pad, f"{bar * CM:.0f} cm", ha="center",
            va="bottom", fontsize=8)


def complete_only(shells, name):
    """Column ``name`` with NaN for fragments (``complete`` false), for length figures."""
    values = np.asarray(shells[name], dtype=float)
    if "complete" not in shells:
        return values
    return np.where(np.asarray(shells["complete"], dtype=bool), values, np.nan)


@_styled
def feret_length(shells) -> Figure:
    """Central-line length (2D and 3D) against the Feret (caliper) length.

    The companion of :func:`length_2d_3d`: the maximum caliper length of the
    outline is what older collections and tools such as Momocs report; a
    curved shell's central line is longer than its caliper length, a wide
    short shell's shorter. Fragments (``complete`` false) are left out.

    Examples
    --------
    >>> fig = feret_length({"feret_length": np.array([0.2, 0.3]),
    ...                     "length_2d": np.array([0.21, 0.33]),
    ...                     "length_3d": np.array([0.22, np.nan])})
    >>> fig.axes[0].get_xlabel()
    'Feret (maximum caliper) length of the outline (cm)'
    """
    fig = _figure(7.0, 6.5)
    ax = fig.add_subplot()
    feret = complete_only(shells, "feret_length") * CM
    series = [(name, complete_only(shells, f"length_{name.lower()}") * CM, color)
              for name, color in (("2D", COLORS["ok"]), ("3D", COLORS["curved"]))
              if f"length_{name.lower()}" in shells]
    series = [(name, v, color) for name, v, color in series if _finite(feret, v).any()]
    if not series:
        return _empty(fig, ax, "no shell has a Feret and a central-line length")
    top = max(max(np.nanmax(feret[_finite(feret, v)]), np.nanmax(v[_finite(feret, v)]))
              for _, v, _ in series) * 1.05
    ax.plot([0, top], [0, top], "-", color="black", lw=1.2, label="central line = Feret")
    for name, v, color in series:
        keep = _finite(feret, v)
        ratio = np.median(v[keep] / feret[keep])
        ax.scatter(feret[keep], v[keep], s=14, color=color, alpha=0.6, edgecolor="none",
                   label=f"{name} central line: n={keep.sum()}, median ratio {ratio:.3f}")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_aspect("equal")
    ax.set_xlabel("Feret (maximum caliper) length of the outline (cm)")
    ax.set_ylabel("Central line length (cm)")
    ax.set_title("Central line vs Feret length, complete shells")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    return fig


@_styled
def yaw_rose(azimuth, yaw_to_bed, bin_width: float = 15.0) -> Figure:
    """Rose diagrams of the azimuth (to grid north) and of the yaw to the bed, side by side.

    The yaw is the hinge -> distal direction within the local bed plane
    (:mod:`oysterflow.orientation`); on a tilted bed it is the orientation a
    current acting along the bed left, the measure of Puttonen et al. (2018).
    Each panel gives the directional Rayleigh test.

    Examples
    --------
    >>> fig = yaw_rose(np.array([10.0, 20.0, 30.0]), np.array([12.0, 22.0, np.nan]))
    >>> [ax.get_title().split(",")[0] for ax in fig.axes]
    ['Azimuth (to grid north)', 'Yaw to the bed']
    """
    fig = _figure(12.0, 6.8)
    edges = np.arange(0, 360 + bin_width / 2, bin_width)
    for k, (title, angles) in enumerate((("Azimuth (to grid north)", azimuth),
                                         ("Yaw to the bed", yaw_to_bed))):
        ax = fig.add_subplot(1, 2, k + 1, projection="polar")
        ax.set_theta_zero_location("N")
        ax.set_theta_direction(-1)
        angles = np.asarray(angles, dtype=float)
        angles = angles[np.isfinite(angles)] % 360
        if len(angles) == 0:
            _empty(fig, ax, "no angles")
            ax.set_title(f"{title}, n = 0")
            continue
        counts, _ = np.histogram(angles, bins=edges)
        ax.bar(np.radians(edges[:-1]), counts, width=np.radians(bin_width), align="edge",
               color=COLORS["ok"] if k == 0 else COLORS["fit"], edgecolor="white", alpha=0.85)
        mean, r, p = metrics.rayleigh(angles)
        ax.annotate("", xy=(np.radians(mean), r * counts.max()), xytext=(0, 0),
                    arrowprops={"arrowstyle": "-|>", "color": COLORS["curved"], "lw": 2.5})
        ax.set_title(f"{title}, n = {len(angles)}\nmean {mean:.0f}°, R = {r:.2f}, {_p(p)}",
                     pad=12)
    fig.suptitle(f"Hinge to distal directions, {bin_width:g}° classes; radius = number of "
                 "shells", fontsize=12)
    return fig
