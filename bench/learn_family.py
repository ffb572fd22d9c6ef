"""Fixed against learned hyperparameters on a family of fields, from two summaries of
`gpht compare --family` (one scenario with `[gp] learn = "none"`, one with "ml2", the
same family, fields and seeds):

    python -m bench.learn_family FIXED_DIR ML2_DIR

For each method, the per-field change in RMSE (ml2 against fixed), its median over
the fields whose typical length scale is far from the fixed beta = 0.1 (more than a
factor 1.5 away) and over those near it, with a bootstrap 95% interval of the median.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from planner.cli.offline import spread

FAR = 1.5  # a length scale beyond 0.1 / FAR .. 0.1 * FAR is "far from 0.1"


def rows(fixed: dict, learned: dict) -> list[str]:
    out = []
    by_index = {p["index"]: p for p in learned["per_field"]}
    methods = [m for m in fixed["methods"] if m in learned["methods"]]
    for m in methods:
        far, near, every = [], [], []
        for p in fixed["per_field"]:
            q = by_index[p["index"]]
            change = q[m]["rmse"] / p[m]["rmse"] - 1
            every.append(change)
            ratio = p["length_scale"] / 0.1
            (far if ratio > FAR or ratio < 1 / FAR else near).append(change)
        for name, v in (("all", every), ("far from 0.1", far), ("near 0.1", near)):
            s = spread(v)
            out.append(f"{m:<6} {name:<13} fields {s['n']:>3}   rmse change median "
                       f"{100 * s['median']:+6.1f}%  (95% CI {100 * s['ci_lo']:+.1f}.."
                       f"{100 * s['ci_hi']:+.1f}; p10/p90 {100 * s['p10']:+.1f}/"
                       f"{100 * s['p90']:+.1f})")
        inside = spread([by_index[p["index"]][m]["inside_count"] / p[m]["inside_count"] - 1
                         for p in fixed["per_field"] if p[m]["inside_count"]])
        out.append(f"{m:<6} inside_count change median {100 * inside['median']:+.1f}%")
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m bench.learn_family FIXED_DIR ML2_DIR", file=sys.stderr)
        return 2
    fixed, learned = (json.loads((Path(d) / "summary.json").read_text()) for d in argv)
    print(f"{fixed['family']} x {fixed['fields']} fields, {fixed['seeds']} seeds each; "
          f"sensor noise {fixed.get('noise_of_range') or 0:g} of each field's range")
    scales = [p["length_scale"] for p in fixed["per_field"]]
    print(f"length scales {np.min(scales):.3f} .. {np.max(scales):.3f}")
    for line in rows(fixed, learned):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
