"""``oysterflow carbonate shells.parquet -o carbonate.csv [coefficients...]``.

Turns the merged shell lengths into mass, age and carbonate production
(:mod:`oysterflow.carbonate`) and writes the reef tables (total, per tile,
per size class, per age class) as one long CSV. When the shells table has a
``complete`` column (``oysterflow merge --complete-field``), fragments stay out
of every class and are counted apart, with their outline area. Coefficients come from
``--coefficients`` (a YAML file with a ``carbonate:`` section: the workflow
config or the output of ``oysterflow calibrate``), then from the options
below; without either the EXAMPLE values are used and labelled so. The options
are the fields of :class:`~oysterflow.carbonate.Coefficients` and
:class:`~oysterflow.carbonate.Tables`, the keys of the ``carbonate:`` section.
"""

from __future__ import annotations

from oysterflow import carbonate
from oysterflow.cli import options

SETTINGS = (carbonate.Coefficients, carbonate.Tables)


def add_arguments(parser):
    parser.add_argument("shells", help="merged shells GeoParquet (oysterflow merge)")
    parser.add_argument("-o", "--output", required=True, help="carbonate tables CSV")
    parser.add_argument("--coefficients", default=None,
                        help="YAML file with a carbonate: section (config or calibrate output)")
    parser.add_argument("--per-shell", default=None,
                        help="also write per-shell mass, age and production (.parquet or .csv)")
    # unset options leave the value to --coefficients, then to the defaults
    options.add_settings(parser, carbonate.Coefficients, "coefficients (config section "
                         "carbonate; default: the EXAMPLE values)", defaults=carbonate.EXAMPLE,
                         unset=True)
    options.add_settings(parser, carbonate.Tables, "tables (config section carbonate)",
                         unset=True)


def run(args):
    from oysterflow import geoparquet
    from oysterflow.evaluate import write_csv

    mapping = carbonate.load_section(args.coefficients) if args.coefficients else {}
    keys = [f.name for cls in SETTINGS for f in options.setting_fields(cls)]
    mapping.update({k: getattr(args, k) for k in keys if getattr(args, k) is not None})
    coefficients, tables = carbonate.settings_from_mapping(mapping)
    table, geometry, _ = geoparquet.read(args.shells)
    shells = carbonate.shell_columns(table, tables.length_column, source=args.shells)
    area = tables.reef_area_m2
    if area is None:
        area = carbonate.reef_area(geometry)
        print(f"reef area: {area:.2f} m² (convex hull of the central lines; set "
              "--reef-area-m2 for the surveyed area)")
    result = carbonate.shells_tables(shells, coefficients, tables, area)
    write_csv(args.output, result)
    if args.per_shell:
        out = carbonate.shells_per_shell(
            table.column("shell_id").to_numpy(zero_copy_only=False), shells, coefficients)
        if str(args.per_shell).endswith(".parquet"):
            geoparquet.write_table(args.per_shell, geoparquet.arrow_table(out, nan_as_null=True))
        else:
            write_csv(args.per_shell, out)
    total = result["table"] == "total"
    print(f"{int(result['n_shells'][total][0])} shells "
          f"({int(result['n_not_measured'][total][0])} without {tables.length_column} or "
          f"age): {result['mass_kg'][total][0]:.1f} kg of shell, "
          f"{result['carbonate_kg_per_yr'][total][0]:.2f} kg carbonate/yr, "
          f"{result['carbonate_g_per_yr_per_shell'][total][0]:.0f} g/yr per shell, "
          f"{result['carbonate_g_per_yr_per_m2'][total][0]:.1f} g/yr per m²")
    fragments = result["table"] == "fragments"
    if fragments.any():
        print(f"{int(result['n_shells'][fragments][0])} fragments counted apart "
              f"({result['area_m2'][fragments][0]:.3f} m² of outline), outside every class")
    print(f"coefficients: {carbonate.label(coefficients)}")
    print(f"carbonate tables written to {args.output}")
    return 0
