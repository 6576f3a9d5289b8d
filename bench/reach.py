"""Which (alpha, mu) each T-S structure can reach: max decay rate by bisection per input bound.

    python -m bench.reach
"""

from __future__ import annotations

import time

from bench.common import table, write
from control_design.conditions import DesignOptions
from control_design.errors import DesignError
from control_design.synthesis import max_alpha
from control_design.tsmodel import build_ts_model

MUS = (2.0, 5.0, 10.0, 20.0, 50.0, None)


def main(argv=None) -> int:
    rows, figures = [], []
    for structure in ("reduced4", "paper16"):
        ts = build_ts_model(structure=structure)
        for mu in MUS:
            t = time.perf_counter()
            try:
                d = max_alpha(ts, DesignOptions(mu=mu, contain_region=mu is not None))
                alpha = d.options.alpha
            except DesignError:
                alpha = None
            wall = time.perf_counter() - t
            figures.append({"structure": structure, "mu": mu, "max_alpha": alpha, "wall_s": wall})
            rows.append([structure, "none" if mu is None else f"{mu:g}",
                         "infeasible" if alpha is None else f"{alpha:.3f}", f"{wall:.2f}"])
    print(table(rows, ["structure", "mu N.m", "max alpha 1/s", "wall s"]))
    print(f"wrote {write('reach', {'cases': figures})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
