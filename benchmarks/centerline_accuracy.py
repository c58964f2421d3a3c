"""Accuracy of the 2D central line on generated shells with a known true line.

Prints, for a generated reef (``oysterflow.synth.reef``), the figures the paper
reports against manual references (section 3.1): the ratio of the sums of
lengths, the share of the extracted length within 0.5-3 cm of the true line,
the lines with some length beyond 3 cm, and the hinge end and azimuth figures;
then the same length figures for the wide curved shells of the mix alone
(``--wide-share``, :func:`oysterflow.synth.wide_shell_params`; 0 gives the reefs
of earlier versions).

Usage: ``python benchmarks/centerline_accuracy.py [--n 3000] [--seed 21]
[--wide-share 0.2]``
"""

from __future__ import annotations

import argparse

import numpy as np
import shapely

from oysterflow import synth
from oysterflow.centerline import centerlines


def share_within(lines, truths, tolerances):
    """Share of the lines' length within each tolerance of the truth, m, and
    the indices of the lines with some length beyond the largest one."""
    pieces = shapely.segmentize(lines, 0.001)
    xy, index = shapely.get_coordinates(pieces, return_index=True)
    same = index[1:] == index[:-1]
    mid = ((xy[1:] + xy[:-1]) / 2)[same]
    seg = np.hypot(*np.diff(xy, axis=0).T)[same]
    owner = index[:-1][same]
    dist = shapely.distance(shapely.points(mid), truths[owner])
    beyond = np.unique(owner[dist > max(tolerances)])
    return [seg[dist <= t].sum() / seg.sum() for t in tolerances], beyond


def azimuth(lines):
    a = shapely.get_coordinates(shapely.get_point(lines, 0))
    b = shapely.get_coordinates(shapely.get_point(lines, -1))
    return np.degrees(np.arctan2(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])) % 360


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--wide-share", type=float, default=0.2,
                    help="share of wide curved shells (default: %(default)s)")
    args = ap.parse_args()

    reef = synth.reef(args.n, seed=args.seed, wide_share=args.wide_share)
    out = centerlines(reef["outline"])
    ok = out["status"] == "ok"
    lines, truth = out["geometry"][ok], reef["true_line"][ok]
    print(f"{args.n} generated shells (seed {args.seed}, wide share {args.wide_share}), "
          f"{ok.sum()} ok")
    ratio = out["length_2d"][ok].sum() / reef["length"][ok].sum()
    rel = out["length_2d"][ok] / reef["length"][ok] - 1
    print(f"sum of lengths, extracted / true: {ratio:.5f} (paper vs manual: 1.015)")
    print(f"per shell: median {np.median(rel):+.2%}, worst {rel.min():+.1%} / {rel.max():+.1%}")
    within, beyond = share_within(lines, truth, [0.005, 0.01, 0.02, 0.03])
    print("share of extracted length within 0.5 / 1 / 2 / 3 cm of the true line: "
          + " / ".join(f"{w:.3%}" for w in within) + " (paper: 58% / 86% / - / 100%)")
    print(f"lines with some length beyond 3 cm: {len(beyond)}"
          + (f" (rows {', '.join(map(str, np.flatnonzero(ok)[beyond]))})" if len(beyond) else ""))
    start, hinge = shapely.get_point(lines, 0), shapely.get_point(truth, 0)
    right = shapely.distance(start, hinge) < shapely.distance(start, shapely.get_point(truth, -1))
    print(f"hinge end found: {right.mean():.2%}")
    turn = np.abs((azimuth(lines) - azimuth(truth) + 180) % 360 - 180)
    print(f"azimuth within 2 degrees: {(turn < 2).mean():.2%}, median error {np.median(turn):.2f}")
    wide = ok & (reef["width"] >= 0.15) & (reef["length"] >= 0.35)
    if wide.any():
        ratio = out["length_2d"][wide].sum() / reef["length"][wide].sum()
        within, beyond = share_within(out["geometry"][wide], reef["true_line"][wide],
                                      [0.01, 0.03])
        print(f"wide shells (15-25 cm wide, 35 cm long or more): {wide.sum()} "
              f"({wide.mean():.1%}), sum of lengths {ratio:.5f}, within 1 / 3 cm "
              f"{within[0]:.3%} / {within[1]:.3%}, lines beyond 3 cm {len(beyond)}")


if __name__ == "__main__":
    main()
