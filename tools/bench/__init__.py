"""Benchmark suite (issue 6): controller step time, allocation quality, simulation and link speed.

Usage: .venv/bin/python tools/bench.py [--json FILE] [--markdown FILE] [--quick | --smoke]
[--skip-mavlink] (or `python -m tools.bench ...` from the repository root).

Measures in one run (definitions in docs/benchmarks.md), one module per job:
1. `controller`: controller step time, total (as it flies: the fast path on the usual periods)
   and per component (navigation, estimation, position, attitude, allocation, other = the rest
   of Controller.step; from a replay without the fast path), in three phases of a
   hover with rotor 3 failing (healthy; failed transient, the 3 s after the failure; failed
   steady). Sensor samples are recorded once from the closed loop, then replayed `repeats` times
   into fresh controllers (same inputs -> same computation, checked bit for bit). Per step index
   the median over the repeats removes OS preemption but keeps the controller's own variation
   (GPS steps, allocator iterations); median and p99 are then taken over the steps. Component
   times come from a separate replay in which the component classes are swapped, in this
   process only, for subclasses whose methods are wrapped with timers (no instrumentation in
   the product code). Plus a cProfile of the failed transient (hot spots).
2. `allocation`: allocation quality on the seeded case set of tools/alloc_quality.py (cold and
   warm): J eq. (17) over its true minimum, r'Wr over the lsq_linear optimum, fraction not worse
   than pinv, per-call time; and whether any allocator can meet the cost and residual targets
   together (per warm case, the least r'Wr with J <= 1.05 J_min: `compatibility`).
3. `sim`: in-process simulation speed on the paper scenario (hexftc.sim.run), with a profile.
4. `link`: the MAVLink pair (`hexftc launch`): lockstep speed, real time overruns, jitter, latency.
5. `budget`: the companion's 3 ms budget on a slower computer: the controller replayed in a
   process pinned to one CPU (command, then learn, as the MAVLink node), its step times scaled
   by the CPU share of a 25 % / 10 % quota; the margin against 3 ms.
The other parts: `machine` (speed probe, CPU share of each section, the commit and machine
strings, from `hexftc.outputs.provenance`), `report` (the terminal table and the
docs/benchmarks.md targets table), `suite` (runs the parts in order: the results dict, whose
top-level keys `suite.SCHEMA_KEYS` lists, and the command line), `common` (paths, percentiles,
the cProfile summary). Run on their own (not by the suite): `pair_phases` (wall-clock
accumulators around each phase of both lockstep processes) and `pair_profile` (both lockstep
processes under cProfile, the CPU per period by part of the shell, `--tree` for another
checkout: docs/benchmarks.md, "The shells' hot path").

Prints a table and writes JSON (--json). --quick: smaller everything, < 60 s. --smoke: tiny
everything (~15 s; the tests' run: every figure computed, none of them meaningful).
"""

import sys
from pathlib import Path

_TOOLS = str(Path(__file__).resolve().parent.parent)
if _TOOLS not in sys.path:  # tools/alloc_quality.py, imported as `alloc_quality`
    sys.path.insert(0, _TOOLS)
