"""Statistics of a stream of durations in fixed memory: the shells' step times, round trips,
periods and tick lateness over runs of any length (issue 11: memory bounded).

`RunningStats` keeps n, mean, std (population, as np.std), min and max exactly (Chan et al.'s
pairwise update of mean and M2 per block), exact counts above given thresholds, and a histogram
of log-spaced bins for the percentiles: bins RATIO = 1.01 wide from LO_S = 0.1 us to HI_S =
1000 s (2315 bins + one below + one above, 18.5 kB). A percentile is NumPy's default (linear
interpolation between the two order statistics around rank q/100 (n-1)) with each order
statistic replaced by the geometric centre of its bin, then clamped to [min, max]: relative
error at most sqrt(RATIO) - 1 = 0.499 % for values in [LO_S, HI_S) (tests/test_data.py
checks it against np.percentile). Values below LO_S (zero, negative) share one bin represented
by their mean, values at or above HI_S likewise.

`append(x)` only appends to a list of at most BLOCK values (~40 ns); the block is folded into
the histogram with NumPy when full (~30 us per 1024 values) or when the statistics are read.
"""

from __future__ import annotations

import math

import numpy as np

LO_S = 1e-7
HI_S = 1e3
RATIO = 1.01
BLOCK = 1024
_LOG_RATIO = math.log(RATIO)
N_BINS = math.ceil(math.log(HI_S / LO_S) / _LOG_RATIO)
REL_TOL = math.sqrt(RATIO) - 1.0  # bound on a percentile's relative error inside [LO_S, HI_S)


class RunningStats:
    """Streaming n / mean / std / min / max / percentiles of durations in seconds."""

    def __init__(self, over: tuple[float, ...] = ()) -> None:
        self._buf: list[float] = []
        self._counts = np.zeros(N_BINS + 2, dtype=np.int64)  # [below LO, bins..., >= HI]
        self._edge_sum = [0.0, 0.0]  # sums of the values below LO_S and at or above HI_S
        self.n = 0
        self.mean = 0.0
        self._m2 = 0.0
        self.min = math.inf
        self.max = -math.inf
        self._over = tuple(float(t) for t in over)
        self._n_over = [0] * len(self._over)

    def append(self, x: float) -> None:
        """Add one value (as list.append; only the statistics are kept)."""
        buf = self._buf
        buf.append(x)
        if len(buf) >= BLOCK:
            self._fold()

    def __len__(self) -> int:
        return self.n + len(self._buf)

    def _fold(self) -> None:
        if not self._buf:
            return
        x = np.asarray(self._buf, dtype=float)
        self._buf = []
        x = x[np.isfinite(x)]
        nb = x.size
        if nb == 0:
            return
        mb = float(np.mean(x))
        m2b = float(np.sum((x - mb) ** 2))
        n = self.n + nb
        delta = mb - self.mean
        self.mean += delta * nb / n
        self._m2 += m2b + delta * delta * self.n * nb / n
        self.n = n
        self.min = min(self.min, float(x.min()))
        self.max = max(self.max, float(x.max()))
        for i, t in enumerate(self._over):
            self._n_over[i] += int(np.count_nonzero(x > t))
        below, above = x < LO_S, x >= HI_S
        self._edge_sum[0] += float(np.sum(x[below]))
        self._edge_sum[1] += float(np.sum(x[above]))
        inside = x[~(below | above)]
        idx = np.floor(np.log(inside / LO_S) / _LOG_RATIO).astype(np.int64) + 1
        np.clip(idx, 1, N_BINS, out=idx)  # rounding at the top edge
        self._counts += np.bincount(idx, minlength=N_BINS + 2)
        self._counts[0] += int(np.count_nonzero(below))
        self._counts[-1] += int(np.count_nonzero(above))

    @property
    def std(self) -> float:
        self._fold()
        return math.sqrt(self._m2 / self.n) if self.n else math.nan

    def count_over(self, threshold: float) -> int:
        """Exact number of values > threshold (a threshold given at construction)."""
        self._fold()
        return self._n_over[self._over.index(float(threshold))]

    def _value_of_rank(self, cum: np.ndarray, k: int) -> float:
        i = int(np.searchsorted(cum, k, side="right"))
        c = self._counts
        if i == 0:
            return self._edge_sum[0] / c[0]
        if i == N_BINS + 1:
            return self._edge_sum[1] / c[-1]
        return LO_S * RATIO ** (i - 0.5)

    def percentile(self, q: float) -> float:
        """The q-th percentile (s), within REL_TOL of np.percentile(values, q)."""
        self._fold()
        if self.n == 0:
            return math.nan
        cum = np.cumsum(self._counts)
        r = q / 100.0 * (self.n - 1)
        lo, hi = math.floor(r), math.ceil(r)
        a = self._value_of_rank(cum, lo)
        b = a if hi == lo else self._value_of_rank(cum, hi)
        return min(self.max, max(self.min, a + (r - lo) * (b - a)))

    def summary_ms(self) -> dict:
        """The keys of `transport.stats_ms` (n, mean, std, p50, p99, max), in ms."""
        self._fold()
        if self.n == 0:
            return {"n": 0}
        return {
            "n": self.n,
            "mean": self.mean * 1e3,
            "std": self.std * 1e3,
            "p50": self.percentile(50) * 1e3,
            "p99": self.percentile(99) * 1e3,
            "max": self.max * 1e3,
        }


class IntervalStats(RunningStats):
    """`append(t)` of instants (s); the statistics are those of the intervals between them."""

    def __init__(self) -> None:
        super().__init__()
        self._last: float | None = None

    def append(self, t: float) -> None:
        last = self._last
        self._last = t
        if last is not None:
            RunningStats.append(self, t - last)
