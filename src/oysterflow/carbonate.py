"""Shell mass, age and carbonate production from central-line lengths.

Harzhauser et al. (2016, Biogeosciences 13, 1223-1235) turned the Stetten
reef's central-line lengths (1121 complete *Crassostrea gryphoides* shells on
459 m²) into an age structure and a carbonate production of about 150 g of
carbonate per shell per year. This module does the same chain:

1. length -> mass by the allometry ``mass = mass_a * L**mass_b`` (L in m,
   mass in g), or ``volume = mass_a * L**mass_b`` (cm³) times a shell
   density (g/cm³);
2. length -> age by inverting a von Bertalanffy growth curve
   ``L(t) = L_inf * (1 - exp(-k * (t - t0)))`` (L_inf in m, k per year,
   t0 in years);
3. carbonate per shell per year = mass / age (the mean over the shell's life);
4. reef tables: total, per m² of reef, per tile, per size class, per age class.

Only complete shells enter the chain: a fragment's length is not the shell's,
so it gives neither a mass nor an age. Fragments (an outline attribute,
``metrics.complete_field``) are counted apart in a ``fragments`` row with
their projected outline area.

Neither paper publishes the coefficients. :data:`EXAMPLE` holds clearly
labelled example values (see its comment); fit your own with
:func:`fit_allometry` (``oysterflow calibrate``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import ClassVar, Literal, get_args

import numpy as np
import shapely

from oysterflow.errors import OysterflowError

Relation = Literal["mass", "volume"]
RELATIONS = get_args(Relation)


@dataclass(frozen=True)
class Coefficients:
    """Length-mass relation and growth curve.

    Attributes
    ----------
    mass_a, mass_b : float
        ``mass [g] = mass_a * (L [m]) ** mass_b`` (``relation="mass"``), or
        ``volume [cm³] = mass_a * (L [m]) ** mass_b`` (``relation="volume"``).
        The names are the keys of the workflow config's ``carbonate:`` section.
    relation : str
        ``"mass"`` or ``"volume"``.
    density : float
        Shell density, g/cm³, used with ``relation="volume"`` (calcite 2.71).
    l_inf : float
        von Bertalanffy asymptotic length L_inf, m.
    k : float
        von Bertalanffy growth constant, 1/year.
    t0 : float
        von Bertalanffy age at length zero, years.
    example : bool
        True for the shipped example values, which are not a fit to data; a
        label, not a setting (:data:`INTERNAL`).
    """

    INTERNAL: ClassVar[tuple[str, ...]] = ("example",)

    mass_a: float
    mass_b: float
    l_inf: float
    k: float
    t0: float = 0.0
    relation: Relation = "mass"
    density: float = 2.71
    example: bool = False

    def __post_init__(self):
        if self.relation not in RELATIONS:
            raise OysterflowError(
                f"carbonate relation must be one of {RELATIONS}, not {self.relation!r}")
        bad = [name for name in ("mass_a", "mass_b", "l_inf", "k", "density")
               if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0)]
        if bad:
            raise OysterflowError(f"carbonate coefficients {bad} must be positive numbers")


#: EXAMPLE values, not a fit to measured specimens. They were chosen so that a
#: reef with the paper's length distribution (Table 2: mean 0.268 m, std
#: 0.085 m) gives about 150 g of carbonate per shell per year, as Harzhauser et
#: al. (2016) report, with the largest Stetten shells (0.58 m) about 15 years
#: old (a 0.268 m shell: 669 g, 4.4 years). mass_b = 2.5 lies in the usual
#: range of bivalve shell allometries (2-3).
EXAMPLE = Coefficients(mass_a=18000.0, mass_b=2.5, l_inf=0.75, k=0.10, example=True)


@dataclass(frozen=True)
class Tables:
    """The keys of the config's ``carbonate:`` section that set up the tables
    rather than the model (and the options of ``oysterflow carbonate``).

    Attributes
    ----------
    size_class : float
        Width of the size classes, m.
    age_class : float
        Width of the age classes, years.
    reef_area_m2 : float or None
        Outlined reef area, m², for the production per m²; None: the convex
        hull of the central lines (:func:`reef_area`).
    length_column : str
        The shells table's length used: ``length_3d`` or ``length_2d``.
    """

    size_class: float = 0.05
    age_class: float = 1.0
    reef_area_m2: float | None = None
    length_column: Literal["length_3d", "length_2d"] = "length_3d"

    def __post_init__(self):
        for key in ("size_class", "age_class"):
            if not float(getattr(self, key)) > 0:
                raise OysterflowError(f"{key} must be > 0, got {getattr(self, key)}")


def shell_mass(length_m, coefficients: Coefficients = EXAMPLE):
    """Shell (carbonate) mass in grams from the central-line length in metres.

    Examples
    --------
    >>> round(float(shell_mass(0.268)), 1)
    669.3
    """
    c = coefficients
    value = c.mass_a * np.asarray(length_m, dtype=float) ** c.mass_b
    return value * c.density if c.relation == "volume" else value


def age_from_length(length_m, coefficients: Coefficients = EXAMPLE):
    """Age in years from length by inverting the von Bertalanffy growth curve.

    ``t = t0 - ln(1 - L / L_inf) / k``. Lengths at or above L_inf have no age
    under the curve and get NaN.

    Examples
    --------
    >>> round(float(age_from_length(0.268)), 2)
    4.42
    """
    c = coefficients
    ratio = np.asarray(length_m, dtype=float) / c.l_inf
    with np.errstate(divide="ignore", invalid="ignore"):
        age = c.t0 - np.log1p(-ratio) / c.k
    return np.where(ratio < 1, age, np.nan)


def per_shell(length_m, coefficients: Coefficients = EXAMPLE) -> dict:
    """Mass (g), age (years) and carbonate production (g/year) of each shell.

    The production is the mass divided by the age: the shell's mean annual
    carbonate production over its life.

    Examples
    --------
    >>> round(float(per_shell([0.268])["carbonate_g_per_yr"][0]), 1)
    151.4
    """
    mass = shell_mass(length_m, coefficients)
    age = age_from_length(length_m, coefficients)
    with np.errstate(divide="ignore", invalid="ignore"):
        production = np.where(age > 0, mass / age, np.nan)
    return {"mass_g": mass, "age_yr": age, "carbonate_g_per_yr": production}


def class_edges(values, width: float):
    """Lower edges of the classes of ``width`` holding each value (NaN stays NaN).

    Examples
    --------
    >>> class_edges([0.26, 0.31, 0.05], 0.05)
    array([0.25, 0.3 , 0.05])
    """
    values = np.asarray(values, dtype=float)
    # Round first so that 0.3 / 0.05 lands in class 6, not 5.999...
    return np.floor(np.round(values / width, 9)) * width


FRAGMENT_NOTE = ("fragments: counted apart, outside mass, age and production (a fragment's "
                 "length is not the shell's); area_m2 = their projected outline area")


def reef_tables(length_m, tile=None, coefficients: Coefficients = EXAMPLE, *,
                reef_area_m2: float | None = None, size_class: float = Tables.size_class,
                age_class: float = Tables.age_class, complete=None,
                outline_area=None) -> dict:
    """Reef-wide carbonate tables, stacked in one long table.

    Parameters
    ----------
    length_m : array of float
        Shell lengths, m; NaN for shells without a measured length (they are
        counted in ``n_not_measured`` of the total row).
    tile : array of str, optional
        Tile of each shell, for the per-tile rows.
    coefficients : Coefficients
    reef_area_m2 : float, optional
        Area of the outlined reef surface, m² (Stetten: 459 m²), for the
        production per m².
    size_class : float
        Width of the size classes, m.
    age_class : float
        Width of the age classes, years.
    complete : array of bool, optional
        False for fragments: they stay out of every class and are counted in
        a ``fragments`` row. All objects are complete shells when not given.
    outline_area : array of float, optional
        Projected outline area of each object, m², summed for the fragments.

    Returns
    -------
    dict of str -> ndarray
        One row per class: ``table`` (``total``, ``tile``, ``size_class``,
        ``age_class``), ``class`` (label), ``class_min``, ``class_max``,
        ``n_shells``, ``mean_length_m``, ``mean_age_yr``, ``mass_kg``,
        ``carbonate_kg_per_yr``, ``carbonate_g_per_yr_per_shell``, and on the
        total row ``n_not_measured``, ``area_m2`` and ``carbonate_g_per_yr_per_m2``.
        With ``complete`` a last row, table ``fragments``, has the number of
        fragments in ``n_shells``, their outline area in ``area_m2`` and says
        how they were counted in ``note`` (empty on the other rows).

    Examples
    --------
    >>> t = reef_tables([0.2, 0.3, np.nan], reef_area_m2=10.0)
    >>> t["table"].tolist()
    ['total', 'size_class', 'size_class', 'age_class', 'age_class']
    >>> int(t["n_shells"][0]), int(t["n_not_measured"][0])
    (2, 1)
    """
    length_m = np.asarray(length_m, dtype=float)
    fragment = (np.zeros(len(length_m), dtype=bool) if complete is None
                else ~np.asarray(complete, dtype=bool))
    shells = per_shell(np.where(fragment, np.nan, length_m), coefficients)
    # A shell counts when it has a length and an age (shorter than L_inf).
    measured = np.isfinite(shells["carbonate_g_per_yr"])
    groups = [("total", np.array(["all"] * len(length_m), dtype=object), None)]
    if tile is not None:
        groups.append(("tile", np.asarray(tile).astype(str).astype(object), None))
    for table, values, width, unit in (("size_class", length_m, size_class, "m"),
                                       ("age_class", shells["age_yr"], age_class, "yr")):
        edges = class_edges(values, width)
        groups.append((table, edges, (width, unit)))
    rows = []
    for table, keys, classes in groups:
        keys = keys[measured]
        order = np.argsort(keys, kind="stable")
        uniq, start = np.unique(keys[order], return_index=True)
        groups_of = np.split(order, start[1:]) if len(order) else []
        if table == "total" and not len(order):  # nothing measured: the total row says so
            uniq, groups_of = np.array(["all"], dtype=object), [order]
        for key, members in zip(uniq, groups_of, strict=True):
            rows.append(_row(table, key, classes, {k: v[measured][members]
                                                   for k, v in shells.items()},
                             length_m[measured][members]))
    out = {name: np.array([r[name] for r in rows]) for name in rows[0]}
    total = out["table"] == "total"
    area = np.nan if reef_area_m2 is None else float(reef_area_m2)
    out["n_not_measured"] = np.where(total, int((~measured & ~fragment).sum()),
                                     None).astype(object)
    out["area_m2"] = np.where(total, area, np.nan)
    out["carbonate_g_per_yr_per_m2"] = np.where(
        total, out["carbonate_kg_per_yr"] * 1000.0 / area, np.nan)
    if complete is None:
        return out
    fragment_area = (np.nan if outline_area is None
                     else float(np.nansum(np.asarray(outline_area, dtype=float)[fragment])))
    row = {name: np.nan for name in out}
    row.update({"table": "fragments", "class": "all", "n_shells": int(fragment.sum()),
                "n_not_measured": None, "area_m2": fragment_area})
    out = {name: np.array([*values.tolist(), row[name]], dtype=values.dtype
                          if values.dtype == object else None) for name, values in out.items()}
    out["note"] = np.where(out["table"] == "fragments", FRAGMENT_NOTE, "").astype(object)
    return out


def _row(table, key, classes, shells, length):
    if classes is None:
        label, lo, hi = str(key), np.nan, np.nan
    else:
        width, unit = classes
        lo, hi = float(key), float(key) + width
        label = f"{lo:g}-{hi:g} {unit}"
    return {
        "table": table,
        "class": label,
        "class_min": lo,
        "class_max": hi,
        "n_shells": len(length),
        "mean_length_m": float(length.mean()) if len(length) else np.nan,
        "mean_age_yr": float(shells["age_yr"].mean()) if len(length) else np.nan,
        "mass_kg": float(shells["mass_g"].sum() / 1000.0),
        "carbonate_kg_per_yr": float(shells["carbonate_g_per_yr"].sum() / 1000.0),
        "carbonate_g_per_yr_per_shell": (float(shells["carbonate_g_per_yr"].mean())
                                         if len(length) else np.nan),
    }


@dataclass(frozen=True)
class AllometryFit:
    """Result of :func:`fit_allometry`.

    ``a_ci`` and ``b_ci`` are the confidence intervals of mass_a and mass_b at
    ``confidence``; ``residual_sd`` is the standard deviation of the log residuals (natural
    log: 0.1 means a typical specimen lies about 10% off the curve).
    """

    mass_a: float
    mass_b: float
    a_ci: tuple
    b_ci: tuple
    r2: float
    residual_sd: float
    n: int
    relation: str
    confidence: float


CONFIDENCE = 0.95  # level of the fit's confidence intervals
#: Specimen CSV columns: the length (and its unit in m), the measured value
LENGTH_COLUMNS = {"length_m": 1.0, "length_cm": 0.01, "length_mm": 0.001}
VALUE_COLUMNS = {"mass_g": "mass", "volume_cm3": "volume"}


def read_specimens(path):
    """Lengths (m), values and the relation ('mass' or 'volume') of a specimen CSV.

    The CSV needs one length column of :data:`LENGTH_COLUMNS` and one value
    column of :data:`VALUE_COLUMNS`; a missing, zero or negative value is an
    error naming its lines.
    """
    import pyarrow as pa
    import pyarrow.csv

    path = Path(path)
    if not path.exists():
        raise OysterflowError(f"specimen file not found: {path}")
    try:
        table = pyarrow.csv.read_csv(path)
    except pa.ArrowInvalid as exc:
        raise OysterflowError(f"cannot read specimen CSV {path}: {exc}") from None
    names = table.column_names
    length_col = next((c for c in LENGTH_COLUMNS if c in names), None)
    value_col = next((c for c in VALUE_COLUMNS if c in names), None)
    if length_col is None or value_col is None:
        raise OysterflowError(
            f"{path} needs a length column ({', '.join(LENGTH_COLUMNS)}) and a "
            f"{' or '.join(VALUE_COLUMNS)} column; it has {names}")
    try:
        length = table.column(length_col).to_numpy(zero_copy_only=False).astype(float)
        value = table.column(value_col).to_numpy(zero_copy_only=False).astype(float)
    except (ValueError, TypeError) as exc:
        raise OysterflowError(f"{path}: {length_col} and {value_col} must be numbers: {exc}"
                              ) from None
    bad = np.flatnonzero(~(np.isfinite(length) & np.isfinite(value) & (length > 0)
                           & (value > 0)))
    if len(bad):
        rows = ", ".join(str(r + 2) for r in bad[:20])  # +2: header line, 1-based
        raise OysterflowError(f"{path}: lines {rows} have a missing, zero or negative "
                              f"{length_col} or {value_col}")
    return length * LENGTH_COLUMNS[length_col], value, VALUE_COLUMNS[value_col]


def fit_to_yaml(fit: AllometryFit, source, density: float = Coefficients.density) -> str:
    """The fit as the config's ``carbonate:`` section, its statistics as comments."""
    import yaml

    level = f"{fit.confidence:.0%}"
    section = {"relation": fit.relation, "mass_a": _round(fit.mass_a),
               "mass_b": _round(fit.mass_b)}
    if fit.relation == "volume":
        section["density"] = density
    comments = [
        f"# fitted by `oysterflow calibrate {source}` from {fit.n} specimens",
        f"# {'mass [g]' if fit.relation == 'mass' else 'volume [cm3]'} = "
        "mass_a * (length [m])^mass_b",
        f"# mass_a {level} CI: [{fit.a_ci[0]:.6g}, {fit.a_ci[1]:.6g}]",
        f"# mass_b {level} CI: [{fit.b_ci[0]:.6g}, {fit.b_ci[1]:.6g}]",
        f"# R^2 (log-log): {fit.r2:.4f}; residual sd (natural log): {fit.residual_sd:.4f}",
    ]
    return "\n".join(comments) + "\n" + yaml.safe_dump({"carbonate": section}, sort_keys=False)


def _round(value):
    return float(f"{value:.6g}")


def fit_allometry(length_m, value, relation: str = "mass",
                  confidence: float = CONFIDENCE) -> AllometryFit:
    """Fit ``value = mass_a * (L [m]) ** mass_b`` by least squares on the logarithms.

    Parameters
    ----------
    length_m : array of float
        Specimen lengths, m.
    value : array of float
        Specimen masses (g) or volumes (cm³).
    relation : str
        ``"mass"`` or ``"volume"``: what ``value`` is.
    confidence : float
        Level of the confidence intervals of mass_a and mass_b (Student t, n - 2 dof).

    Returns
    -------
    AllometryFit

    Examples
    --------
    >>> L = np.array([0.1, 0.2, 0.3, 0.4])
    >>> fit = fit_allometry(L, 20000 * L ** 2.5)
    >>> round(fit.mass_a, 3), round(fit.mass_b, 6), round(fit.r2, 6)
    (20000.0, 2.5, 1.0)
    """
    from scipy import stats

    if relation not in RELATIONS:
        raise OysterflowError(f"relation must be one of {RELATIONS}, not {relation!r}")
    x = np.log(np.asarray(length_m, dtype=float))
    y = np.log(np.asarray(value, dtype=float))
    n = len(x)
    if n < 3:
        raise OysterflowError(f"need at least 3 specimens to fit mass_a and mass_b, got {n}")
    if np.ptp(x) == 0:
        raise OysterflowError("all specimens have the same length; mass_b cannot be fitted")
    res = stats.linregress(x, y)
    t = stats.t.ppf(0.5 + confidence / 2, n - 2)
    resid = y - (res.intercept + res.slope * x)
    return AllometryFit(
        mass_a=float(np.exp(res.intercept)),
        mass_b=float(res.slope),
        a_ci=(float(np.exp(res.intercept - t * res.intercept_stderr)),
              float(np.exp(res.intercept + t * res.intercept_stderr))),
        b_ci=(float(res.slope - t * res.stderr), float(res.slope + t * res.stderr)),
        r2=float(res.rvalue**2),
        residual_sd=float(np.sqrt(np.sum(resid**2) / (n - 2))),
        n=n,
        relation=relation,
        confidence=confidence,
    )


def coefficients_from_mapping(mapping: dict | None, base: Coefficients = EXAMPLE):
    """Coefficients from a config mapping (the ``carbonate:`` section), over ``base``.

    Unknown keys are an error naming them. Values given replace those of
    ``base``; the result is labelled an example exactly when it equals
    :data:`EXAMPLE` (so the shipped values stay labelled however they are
    passed).

    Examples
    --------
    >>> coefficients_from_mapping({"mass_a": 20000, "mass_b": 2.4}).example
    False
    >>> coefficients_from_mapping({"mass_a": 18000, "mass_b": 2.5}).example
    True
    """
    mapping = dict(mapping or {})
    known = set(asdict(base)) - {"example"}
    unknown = sorted(set(mapping) - known)
    if unknown:
        raise OysterflowError(
            f"unknown carbonate key(s) {unknown}; known keys are {sorted(known)}")
    try:
        values = {k: (str(v) if k == "relation" else float(v)) for k, v in mapping.items()}
    except (TypeError, ValueError) as exc:
        raise OysterflowError(f"carbonate coefficients must be numbers: {exc}") from None
    result = replace(base, example=False, **values)
    return replace(result, example=result == replace(EXAMPLE, example=False))


def load_section(path) -> dict:
    """The ``carbonate:`` mapping of a YAML file (the workflow config or
    ``oysterflow calibrate``'s output); empty when it has none."""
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


def settings_from_mapping(mapping: dict | None) -> tuple[Coefficients, Tables]:
    """Coefficients (over :data:`EXAMPLE`) and table settings from a ``carbonate:``
    mapping; unset (None) values keep their defaults.

    Examples
    --------
    >>> c, t = settings_from_mapping({"mass_a": 20000, "size_class": 0.1, "k": None})
    >>> c.mass_a, c.k, t.size_class, t.age_class
    (20000.0, 0.1, 0.1, 1.0)
    """
    mapping = {k: v for k, v in (mapping or {}).items() if v is not None}
    table_keys = {f.name for f in fields(Tables)}
    tables = Tables(**{k: v for k, v in mapping.items() if k in table_keys})
    coefficients = coefficients_from_mapping(
        {k: v for k, v in mapping.items() if k not in table_keys})
    return coefficients, tables


def label(c: Coefficients) -> str:
    """The coefficients in one line, EXAMPLE values labelled so.

    Examples
    --------
    >>> label(EXAMPLE)
    'EXAMPLE (not fitted) mass: mass_a=18000 mass_b=2.5 l_inf=0.75 m k=0.1/yr t0=0 yr'
    """
    return (f"{'EXAMPLE (not fitted) ' if c.example else ''}{c.relation}: mass_a={c.mass_a:g} "
            f"mass_b={c.mass_b:g}"
            f"{f' density={c.density:g}' if c.relation == 'volume' else ''} "
            f"l_inf={c.l_inf:g} m k={c.k:g}/yr t0={c.t0:g} yr")


def reef_area(lines) -> float:
    """Area of the convex hull of the central lines, m² (NaN without any line).

    Stands in for the outlined reef area when it is not given.

    Examples
    --------
    >>> reef_area([shapely.LineString([(0, 0), (2, 0)]), None,
    ...            shapely.LineString([(0, 1), (1, 1)])])  # a trapezoid
    1.5
    """
    lines = np.asarray(lines, dtype=object)
    present = lines[~shapely.is_missing(lines)]
    if not len(present):
        return np.nan
    return float(shapely.convex_hull(shapely.multilinestrings(present)).area)


def shell_columns(table, length_column: str = Tables.length_column, source="shells") -> dict:
    """The columns of a shells table (``oysterflow merge``) the chain uses.

    Returns ``length`` (m, NaN for a shell whose status is not ``ok``) and, where
    the table has them, ``tile``, ``complete`` and ``outline_area``; an absent
    column is None.
    """
    names = table.column_names

    def column(name):
        return table.column(name).to_numpy(zero_copy_only=False) if name in names else None

    if length_column not in names:
        raise OysterflowError(f"{source} has no column {length_column!r}; its columns are "
                              f"{names}")
    length = column(length_column).astype(float)
    status = column("status")
    if status is not None:
        length = np.where(status == "ok", length, np.nan)
    complete, area = column("complete"), column("area")
    return {"length": length, "tile": column("tile"),
            "complete": None if complete is None else complete.astype(bool),
            "outline_area": None if area is None else area.astype(float)}


def shells_tables(shells: dict, coefficients: Coefficients, tables: Tables,
                  reef_area_m2: float) -> dict:
    """:func:`reef_tables` of :func:`shell_columns`' columns, with the length
    column and the coefficients' :func:`label` on every row."""
    result = reef_tables(shells["length"], shells["tile"], coefficients,
                         reef_area_m2=reef_area_m2, size_class=float(tables.size_class),
                         age_class=float(tables.age_class), complete=shells["complete"],
                         outline_area=shells["outline_area"])
    n = len(result["table"])
    result["length_column"] = np.full(n, tables.length_column, dtype=object)
    result["coefficients"] = np.full(n, label(coefficients), dtype=object)
    return result


def shells_per_shell(shell_id, shells: dict, coefficients: Coefficients) -> dict:
    """Per-shell length, mass, age and production; a fragment has no mass or age."""
    out = {"shell_id": shell_id}
    if shells["tile"] is not None:
        out["tile"] = shells["tile"]
    length = shells["length"]
    out["length_m"] = length
    if shells["complete"] is not None:
        out["complete"] = shells["complete"]
        length = np.where(shells["complete"], length, np.nan)
    out.update(per_shell(length, coefficients))
    return out
