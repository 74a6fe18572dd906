"""Recorded allocator outputs: inputs and outputs of every allocator on a seeded call sequence.

`tests/allocation_reference.json` was written with this module from the allocators as they were
before the speed work of issue 6 (commit d15c4ec); `test_allocation.py` replays the stored
inputs and compares outputs and counters. Regenerate (only after a deliberate behaviour change):

    .venv/bin/python tests/allocation_reference.py
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from hexftc.control.allocation import make_allocator
from hexftc.model.vehicle import G_M_S2, Vehicle

PATH = pathlib.Path(__file__).with_name("allocation_reference.json")

# (allocator name, options): the defaults and the variants the docs/tools use.
VARIANTS = [
    ("wls", {}),
    ("wls", {"row_scaling": False}),
    ("wls", {"gamma": 1e3, "u_pref": [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]}),
    ("wls", {"max_iter": 2}),
    ("newton", {}),
    ("newton", {"row_scaling": False}),
    ("newton", {"max_iter": 100, "tol": 1e-22}),
    ("paper", {}),
    ("paper", {"i_max": 10}),
    ("paper", {"i_max": 10, "row_scaling": False}),
    ("pinv", {}),
]


def _demand(rng, mg):
    return [
        rng.uniform(0.6, 1.4) * mg,
        rng.uniform(-1.5, 1.5),
        rng.uniform(-1.5, 1.5),
        rng.uniform(-0.3, 0.3),
    ]


def calls(seed: int = 6) -> list[dict]:
    """The call sequence: dicts {nu, lam, u_prev ("out": last output, None, or a list), reset}.

    Cold calls (reset before each), controller-style ramps (u_prev = last output) with one
    rotor's lam falling from 1 to 0 (the active set changes), own-last warm starts (None),
    explicit u_prev outside the box, and absurd or degenerate inputs.
    """
    v = Vehicle()
    mg = v.mass_kg * G_M_S2
    rng = np.random.default_rng(seed)
    out = []
    for k in range(24):  # cold
        lam = np.ones(6)
        if k % 4:
            lam[k % 6] = (0.0, 0.3, 0.7)[k % 3]
        out.append({"nu": _demand(rng, mg), "lam": lam.tolist(), "u_prev": None, "reset": True})
    for ramp in range(6):  # controller-style: the rotors follow the last command
        i = ramp % 6
        a, b = _demand(rng, mg), _demand(rng, mg)
        n = 40
        for k in range(n):
            f = k / (n - 1)
            lam = np.ones(6)
            lam[i] = max(0.0, 1.0 - 1.5 * f)
            if ramp >= 4:
                lam[(i + 3) % 6] = 1.0 - 0.5 * f  # a second, partial fault
            nu = [x + (y - x) * f for x, y in zip(a, b, strict=True)]
            out.append({"nu": nu, "lam": lam.tolist(), "u_prev": "out", "reset": k == 0})
    for _ in range(20):  # own last output (u_prev None), random lam
        lam = rng.uniform(0.0, 1.0, 6)
        out.append({"nu": _demand(rng, mg), "lam": lam.tolist(), "u_prev": None, "reset": False})
    for _ in range(10):  # explicit u_prev, also outside [0, 1] (clipped)
        out.append(
            {
                "nu": _demand(rng, mg),
                "lam": rng.uniform(-0.2, 1.2, 6).tolist(),
                "u_prev": rng.uniform(-0.3, 1.3, 6).tolist(),
                "reset": False,
            }
        )
    absurd = [
        [1e6, 0.0, 0.0, 0.0],
        [-1e6, 1e6, -1e6, 1e6],
        [1e300, -1e300, 1e300, -1e300],
        [0.0, 0.0, 0.0, 0.0],
        [mg, 0.0, 0.0, -0.2],
    ]
    lams = [[1.0] * 6, [0.0] * 6, [1e-12] * 6, [1, 1, 0, 1, 1, 1], [0, 1, 0, 1, 1, 1]]
    for nu in absurd:
        for lam in lams:
            out.append({"nu": nu, "lam": lam, "u_prev": "out", "reset": False})
    return out


def replay(
    name: str, options: dict, seq: list[dict], fast: bool = False
) -> tuple[list[list[float]], dict]:
    """Outputs (one list of 6 per call) and the final stats of allocator `name` over `seq`.

    fast: call `allocate_fast` (lists and tuples in, list out) instead of `allocate`.
    """
    alloc = make_allocator(name, **options)
    last = None
    outs = []
    for c in seq:
        if c["reset"]:
            alloc.reset()
            last = None
        if c["u_prev"] == "out":
            u_prev = last
        elif c["u_prev"] is None:
            u_prev = None
        else:
            u_prev = np.array(c["u_prev"])
        if fast:
            u = alloc.allocate_fast(tuple(c["nu"]), c["lam"], u_prev)
        else:
            u = alloc.allocate(np.array(c["nu"]), np.array(c["lam"]), u_prev)
        last = u
        outs.append([float(x) for x in u])
    return outs, dict(alloc.stats)


def generate() -> dict:
    seq = calls()
    runs = []
    for name, options in VARIANTS:
        outs, stats = replay(name, options, seq)
        runs.append({"name": name, "options": options, "outputs": outs, "stats": stats})
    return {"calls": seq, "runs": runs}


if __name__ == "__main__":
    PATH.write_text(json.dumps(generate()) + "\n")
    print(f"wrote {PATH}")
