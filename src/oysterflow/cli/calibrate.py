"""``oysterflow calibrate SPECIMENS.csv [-o carbonate.yaml]``.

Fits the length-mass (or length-volume) allometry ``mass_a * L**mass_b`` (L in
m) from measured specimens by least squares on the logarithms
(:func:`oysterflow.carbonate.fit_allometry`), reports R², the residual spread
and the confidence intervals of both coefficients, and writes them as the
``carbonate:`` section of the workflow config.

The CSV needs one length column, ``length_m``, ``length_cm`` or
``length_mm``, and one of ``mass_g`` (shell mass, g) or ``volume_cm3``
(shell volume, cm³).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from oysterflow import carbonate
from oysterflow.atomic import atomic_path
from oysterflow.errors import OysterflowError


def add_arguments(parser):
    parser.add_argument("specimens", help="CSV of measured specimens: a length column "
                        f"({', '.join(carbonate.LENGTH_COLUMNS)}) and "
                        f"{' or '.join(carbonate.VALUE_COLUMNS)}")
    parser.add_argument("-o", "--output", default=None,
                        help="YAML file to write (the config's carbonate: section); "
                        "printed when not given")
    parser.add_argument("--confidence", type=float, default=carbonate.CONFIDENCE,
                        help="confidence level of the intervals (default: %(default)s)")
    parser.add_argument("--density", type=float, default=carbonate.Coefficients.density,
                        help="shell density, g/cm³, written with a volume fit "
                        "(default: %(default)s, calcite)")


def run(args):
    if not 0 < args.confidence < 1:
        raise OysterflowError("--confidence must lie between 0 and 1")
    length, value, relation = carbonate.read_specimens(args.specimens)
    fit = carbonate.fit_allometry(length, value, relation, args.confidence)
    level = f"{fit.confidence:.0%}"
    print(f"{fit.n} specimens, {relation} = mass_a * (length [m])^mass_b")
    print(f"mass_a = {fit.mass_a:.6g}  ({level} CI {fit.a_ci[0]:.6g} .. {fit.a_ci[1]:.6g})")
    print(f"mass_b = {fit.mass_b:.6g}  ({level} CI {fit.b_ci[0]:.6g} .. {fit.b_ci[1]:.6g})")
    print(f"R^2 (log-log) = {fit.r2:.4f}; residual sd (natural log) = {fit.residual_sd:.4f} "
          f"(a typical specimen lies {np.expm1(fit.residual_sd):.0%} off the curve)")
    text = carbonate.fit_to_yaml(fit, Path(args.specimens).name, args.density)
    if args.output is None:
        print(text, end="")
    else:
        _write_text(args.output, text)
        print(f"coefficients written to {args.output}")
    return 0


def _write_text(path, text):
    with atomic_path(path) as tmp:
        tmp.write_text(text)
