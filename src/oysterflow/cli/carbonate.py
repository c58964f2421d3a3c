"""``oysterflow carbonate shells.parquet -o carbonate.csv [coefficients...]``.

Turns the merged shell lengths into mass, age and carbonate production
(:mod:`oysterflow.carbonate`) and writes the reef tables (total, per tile,
per size class, per age class) as one long CSV. When the shells table has a
``complete`` column (``oysterflow merge --complete-field``), fragments stay out
of every class and are counted apart, with their outline area. Coefficients come from
``--coefficients`` (a YAML file with a ``carbonate:`` section: the workflow
config or the output of ``oysterflow calibrate``), then from the options
below; without either the EXAMPLE values are used and labelled so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from oysterflow import carbonate, geoparquet
from oysterflow.errors import OysterflowError
from oysterflow.evaluate import write_csv

# carbonate: keys of the config that set up the tables rather than the model
TABLE_KEYS = {"size_class": 0.05, "age_class": 1.0, "reef_area_m2": None,
              "length_column": "length_3d"}
MODEL_OPTIONS = ("mass_a", "mass_b", "relation", "density", "l_inf", "k", "t0")


def add_arguments(parser):
    parser.add_argument("shells", help="merged shells GeoParquet (oysterflow merge)")
    parser.add_argument("-o", "--output", required=True, help="carbonate tables CSV")
    parser.add_argument("--coefficients", default=None,
                        help="YAML file with a carbonate: section (config or calibrate output)")
    parser.add_argument("--mass-a", type=float, help="a of mass [g] = a * (L [m])^b")
    parser.add_argument("--mass-b", type=float, help="b of mass [g] = a * (L [m])^b")
    parser.add_argument("--relation", choices=carbonate.RELATIONS,
                        help="a * L^b gives the mass (g) or the volume (cm³)")
    parser.add_argument("--density", type=float, help="shell density, g/cm³ (volume relation)")
    parser.add_argument("--l-inf", type=float, help="von Bertalanffy L_inf, m")
    parser.add_argument("--k", type=float, help="von Bertalanffy k, 1/year")
    parser.add_argument("--t0", type=float, help="von Bertalanffy t0, years")
    parser.add_argument("--size-class", type=float, default=None,
                        help="size class width, m (default: 0.05)")
    parser.add_argument("--age-class", type=float, default=None,
                        help="age class width, years (default: 1)")
    parser.add_argument("--reef-area-m2", type=float, default=None,
                        help="outlined reef area, m², for the production per m² (default: the "
                        "convex hull of the central lines)")
    parser.add_argument("--length-column", default=None,
                        help="length used: length_3d (default) or length_2d")
    parser.add_argument("--per-shell", default=None,
                        help="also write per-shell mass, age and production (.parquet or .csv)")


def load_section(path):
    """The ``carbonate:`` mapping of a YAML file (empty when it has none)."""
    import yaml

    path = Path(path)
    if not path.exists():
        raise OysterflowError(f"coefficient file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise OysterflowError(f"{path} is not valid YAML: {exc}") from None
    section = data.get("carbonate", {}) if isinstance(data, dict) else None
    if not isinstance(section, dict):
        raise OysterflowError(f"{path}: 'carbonate' must be a mapping of coefficients")
    return section


def settings(args):
    """(Coefficients, table settings, label) from the file and the options."""
    section = load_section(args.coefficients) if args.coefficients else {}
    tables = {k: section.pop(k, default) for k, default in TABLE_KEYS.items()}
    for key in TABLE_KEYS:
        if getattr(args, key) is not None:
            tables[key] = getattr(args, key)
    section.update({k: getattr(args, k) for k in MODEL_OPTIONS if getattr(args, k) is not None})
    coefficients = carbonate.coefficients_from_mapping(section)
    for key in ("size_class", "age_class"):
        if not float(tables[key]) > 0:
            raise OysterflowError(f"{key} must be > 0, got {tables[key]}")
    c = coefficients
    label = (f"{'EXAMPLE (not fitted) ' if c.example else ''}{c.relation}: mass_a={c.mass_a:g} "
             f"mass_b={c.mass_b:g}"
             f"{f' density={c.density:g}' if c.relation == 'volume' else ''} "
             f"l_inf={c.l_inf:g} m k={c.k:g}/yr t0={c.t0:g} yr")
    return coefficients, tables, label


def run(args):
    coefficients, tables, label = settings(args)
    columns, geometry, _ = geoparquet.read(args.shells)
    name = tables["length_column"]
    if name not in columns.column_names:
        raise OysterflowError(f"{args.shells} has no column {name!r}; its columns are "
                              f"{columns.column_names}")
    length = columns.column(name).to_numpy(zero_copy_only=False).astype(float)
    if "status" in columns.column_names:
        status = columns.column("status").to_numpy(zero_copy_only=False)
        length = np.where(status == "ok", length, np.nan)
    tile = (columns.column("tile").to_numpy(zero_copy_only=False)
            if "tile" in columns.column_names else None)
    complete = (columns.column("complete").to_numpy(zero_copy_only=False).astype(bool)
                if "complete" in columns.column_names else None)
    outline_area = (columns.column("area").to_numpy(zero_copy_only=False).astype(float)
                    if "area" in columns.column_names else None)
    area = tables["reef_area_m2"]
    if area is None:
        present = geometry[~shapely.is_missing(geometry)]
        area = float(shapely.convex_hull(shapely.multilinestrings(present)).area) if len(
            present) else np.nan
        print(f"reef area: {area:.2f} m² (convex hull of the central lines; set "
              "--reef-area-m2 for the surveyed area)")
    result = carbonate.reef_tables(length, tile, coefficients, reef_area_m2=area,
                                   size_class=float(tables["size_class"]),
                                   age_class=float(tables["age_class"]),
                                   complete=complete, outline_area=outline_area)
    result["length_column"] = np.full(len(result["table"]), name, dtype=object)
    result["coefficients"] = np.full(len(result["table"]), label, dtype=object)
    write_csv(args.output, result)
    if args.per_shell:
        _write_per_shell(args.per_shell, columns, length, coefficients, tile, complete)
    total = result["table"] == "total"
    print(f"{int(result['n_shells'][total][0])} shells "
          f"({int(result['n_not_measured'][total][0])} without {name} or age): "
          f"{result['mass_kg'][total][0]:.1f} kg of shell, "
          f"{result['carbonate_kg_per_yr'][total][0]:.2f} kg carbonate/yr, "
          f"{result['carbonate_g_per_yr_per_shell'][total][0]:.0f} g/yr per shell, "
          f"{result['carbonate_g_per_yr_per_m2'][total][0]:.1f} g/yr per m²")
    fragments = result["table"] == "fragments"
    if fragments.any():
        print(f"{int(result['n_shells'][fragments][0])} fragments counted apart "
              f"({result['area_m2'][fragments][0]:.3f} m² of outline), outside every class")
    print(f"coefficients: {label}")
    print(f"carbonate tables written to {args.output}")
    return 0


def _write_per_shell(path, columns, length, coefficients, tile, complete):
    from oysterflow.evaluate import to_arrow
    from oysterflow.geoparquet import write_table

    out = {"shell_id": columns.column("shell_id").to_numpy(zero_copy_only=False)}
    if tile is not None:
        out["tile"] = tile
    out["length_m"] = length
    if complete is not None:
        out["complete"] = complete
        length = np.where(complete, length, np.nan)  # a fragment has no mass or age
    out.update(carbonate.per_shell(length, coefficients))
    if str(path).endswith(".parquet"):
        write_table(path, to_arrow(out))
    else:
        write_csv(path, out)
