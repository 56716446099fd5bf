"""Fixed-bin latency histogram that the 1 kHz tick can feed without allocating.

Wake latency and compute time are recorded every tick for the life of the daemon, so a list of
samples is out (it grows, and a growing list is a GC and memory-locking problem). Fixed bins of
``bin_ns`` (1 us by default) up to ``range_ns`` (20 ms) plus one overflow bin live in a
preallocated ``array.array('Q')``: ``record_ns`` is one integer division and one increment.
Percentiles are read off the cumulative counts, off the tick path (O(number of bins)).

Percentile convention: the smallest bin lower edge ``v`` such that at least p % of the samples are
<= v (numpy's ``method="inverted_cdf"``); exact for samples on bin edges, otherwise at most one bin
width low. A percentile that falls in the overflow bin reports the exact ``max_ns``. The same code
reads cyclictest's histogram (1 us bins) so that the two are compared with one definition.
"""

from __future__ import annotations

from array import array

US = 1000  # ns per microsecond


class LatencyHistogram:
    __slots__ = ("bin_ns", "range_ns", "_nbins", "_bins", "count", "max_ns", "min_ns", "sum_ns", "negatives")

    def __init__(self, bin_ns: int = US, range_ns: int = 20_000 * US) -> None:
        if bin_ns <= 0 or range_ns < bin_ns:
            raise ValueError("need 0 < bin_ns <= range_ns")
        self.bin_ns = int(bin_ns)
        self.range_ns = int(range_ns)
        self._nbins = -(-self.range_ns // self.bin_ns)  # regular bins; index _nbins is the overflow bin
        self._bins = array("Q", bytes(8 * (self._nbins + 1)))
        self.reset()

    def reset(self) -> None:
        """Zero in place (no reallocation: the array may be memory-locked already)."""
        bins = self._bins
        for i in range(len(bins)):
            bins[i] = 0
        self.count = 0
        self.max_ns = 0
        self.min_ns = 0
        self.sum_ns = 0
        self.negatives = 0  # samples < 0 (a clock that woke early), counted in bin 0

    def record_ns(self, value_ns: int, n: int = 1) -> None:
        """Count ``n`` samples of ``value_ns``. O(1), allocates nothing beyond small ints."""
        i = value_ns // self.bin_ns
        if i < 0:
            i = 0
            self.negatives += n
        elif i > self._nbins:
            i = self._nbins
        self._bins[i] += n
        if self.count == 0 or value_ns < self.min_ns:
            self.min_ns = value_ns
        if self.count == 0 or value_ns > self.max_ns:
            self.max_ns = value_ns
        self.count += n
        self.sum_ns += value_ns * n

    @property
    def overflow(self) -> int:
        """Samples at or beyond ``range_ns``."""
        return self._bins[self._nbins]

    def percentile(self, p: float) -> int:
        """p in percent (50, 99, 99.9); ns. 0 on an empty histogram."""
        if not 0.0 <= p <= 100.0:
            raise ValueError("p is a percentage in [0, 100]")
        if self.count == 0:
            return 0
        # Rank of the wanted sample, 1-based, as inverted_cdf: smallest k with k >= p/100 * n.
        # Integer arithmetic on p * 1e6 avoids 99.9 % of 1000 landing on 998.9999.
        scaled = round(p * 1_000_000)
        rank = max(1, -(-(scaled * self.count) // 100_000_000))
        seen = 0
        bins = self._bins
        for i in range(self._nbins):
            seen += bins[i]
            if seen >= rank:
                return i * self.bin_ns
        return self.max_ns

    def count_above_ns(self, threshold_ns: int) -> int:
        """Samples whose value, truncated to a bin edge, is above ``threshold_ns`` (a bin edge).

        With 1 us bins and threshold = the period, this is "latency in whole us > period in us",
        the overrun definition applied to both our loop and cyclictest.
        """
        first = threshold_ns // self.bin_ns + 1
        if first > self._nbins:
            return self.overflow
        return sum(self._bins[first:])

    def mean_ns(self) -> float:
        return self.sum_ns / self.count if self.count else 0.0

    def merge(self, other: LatencyHistogram) -> None:
        """Add ``other``'s counts into this one (same binning required)."""
        if other.bin_ns != self.bin_ns or other._nbins != self._nbins:
            raise ValueError("cannot merge histograms with different bins")
        if other.count == 0:
            return
        mine, theirs = self._bins, other._bins
        for i in range(len(mine)):
            mine[i] += theirs[i]
        self.min_ns = other.min_ns if self.count == 0 else min(self.min_ns, other.min_ns)
        self.max_ns = other.max_ns if self.count == 0 else max(self.max_ns, other.max_ns)
        self.count += other.count
        self.sum_ns += other.sum_ns
        self.negatives += other.negatives

    def bins_copy(self) -> array:
        """A copy of the counts (off the tick), to diff against later with ``since``."""
        return array("Q", self._bins)

    def since(self, earlier: array | None) -> LatencyHistogram:
        """The samples recorded after ``earlier`` (a ``bins_copy``) as a new histogram: interval
        figures for a periodic summary. min/max are bin edges (the exact extremes are not kept); a
        sample in the overflow bin shows as ``range_ns`` (at least that much: which of the
        overflowed samples fell in the interval, and how large it was, is not kept)."""
        out = LatencyHistogram(self.bin_ns, self.range_ns)
        bins = out._bins
        for i, c in enumerate(self._bins):
            d = c - (earlier[i] if earlier is not None else 0)
            if d:
                bins[i] = d
                edge = i * self.bin_ns if i < self._nbins else self.range_ns
                if out.count == 0:
                    out.min_ns = edge
                out.max_ns = edge
                out.count += d
                out.sum_ns += edge * d
        return out

    def nonzero_bins(self) -> dict[int, int]:
        """{bin lower edge in ns: count}, overflow under ``range_ns``: for a full dump."""
        out = {}
        for i, c in enumerate(self._bins):
            if c:
                out[min(i * self.bin_ns, self.range_ns)] = c
        return out

    def snapshot(self, include_bins: bool = False) -> dict:
        """Plain, JSON-serialisable figures in microseconds (what logs and reports want)."""
        snap: dict[str, object] = {
            "count": self.count,
            "p50_us": self.percentile(50) / US,
            "p99_us": self.percentile(99) / US,
            "p99_9_us": self.percentile(99.9) / US,
            "max_us": self.max_ns / US,
            "min_us": self.min_ns / US,
            "mean_us": round(self.mean_ns() / US, 3),
            "overflow": self.overflow,
            "bin_us": self.bin_ns / US,
            "range_us": self.range_ns / US,
        }
        if include_bins:
            snap["bins_us"] = {str(k / US): v for k, v in self.nonzero_bins().items()}
        return snap
