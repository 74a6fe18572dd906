"""Cyclic garbage collection at a loop's safe point instead of inside a 3 ms step."""

from __future__ import annotations

import gc


class GcPacer:
    """Garbage collection moved to a safe point of a shell's loop (not inside a step).

    At construction: a full collection, then `gc.freeze()` (everything alive after start-up,
    modules and models, is never scanned again) and `gc.disable()`. `tick()` at the safe point
    (after an answer is sent, before waiting for the next sample) runs the collection CPython
    would have run by now by the same thresholds (`gc.get_threshold()`: gen 0 after t0 net
    allocations, gen 1 after t1 gen-0 runs; no full pass, see `tick`). `close()` re-enables.
    """

    def __init__(self) -> None:
        gc.collect()
        gc.freeze()
        self._t0, self._t1, self._t2 = gc.get_threshold()
        self._was_enabled = gc.isenabled()
        gc.disable()
        self.collections = [0, 0, 0]  # per generation, run by tick()

    def tick(self) -> None:
        c0, c1, _ = gc.get_count()
        if c0 < self._t0:
            return
        # Never a full (generation-2) pass here: CPython itself defers those until the objects
        # awaiting one exceed 25 % of the long-lived heap; forcing them every t1 * t2 passes
        # rescans the whole growing trace and made a 140 s run 3x slower. Long-lived cycles
        # are left to `close()` (gc re-enabled).
        gen = 1 if c1 >= self._t1 else 0
        gc.collect(gen)
        self.collections[gen] += 1

    def close(self) -> None:
        if self._was_enabled:
            gc.enable()
