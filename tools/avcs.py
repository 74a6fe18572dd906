"""Draw the attainable virtual control set (Fig. 3 / Fig. 4 slices) for any lambda vectors.

.venv/bin/python tools/avcs.py --lam 1 1 0 1 1 1 --lam 1 1 0.3 1 1 1 --out avcs
-> avcs_T.png (slice T = m g in (L, M, N)) and avcs_LM0.png (slice L = M = 0 in (T, N)),
   nominal always drawn first; prints the yaw-moment range at the hover point per lambda.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from hexftc.model.vehicle import G_M_S2, Vehicle  # noqa: E402
from hexftc.outputs import (
    avcs,  # noqa: E402
    figures,  # noqa: E402
)

COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lam", nargs=6, type=float, action="append", metavar="L",
                   help="six effectiveness values in [0, 1]; repeat for more cases")  # fmt: skip
    p.add_argument("--thrust", type=float, help="T of the (L, M, N) slice [N], default m g")
    p.add_argument("--out", default="avcs", help="output prefix (default: avcs)")
    a = p.parse_args(argv)
    v = Vehicle()
    T = v.mass_kg * G_M_S2 if a.thrust is None else a.thrust
    cases = [("nominal", np.ones(6), COLORS[0])]
    for k, lam in enumerate(a.lam or []):
        try:
            lam = avcs.check_lam(lam)
        except ValueError as e:
            p.error(str(e))
        cases.append((f"case {k + 1}", lam, COLORS[(k + 1) % len(COLORS)]))
    for name, lam, _ in cases:
        rng = figures.yaw_range_at_hover(v, lam, T)
        txt = "empty" if rng is None else f"[{rng[0]:+.4f}, {rng[1]:+.4f}] N m"
        print(f"{name}: lam = {figures.lam_text(lam)}, N at (T={T:.2f} N, L=M=0): {txt}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for path in (
        figures.plot_avcs_T(v, cases, Path(f"{out}_T.png"), T_N=T),
        figures.plot_avcs_LM0(v, cases, Path(f"{out}_LM0.png")),
    ):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
