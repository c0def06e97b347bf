"""Per-episode metrics and the batch summary (host side, NumPy)."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav.sim._observe import FAR
from jaxnav.sim._status import Status

# L = v^2/2 may rise by this fraction of L(0) between steps and still count as monotone:
# float32 round-off of (d/d0)^4 near the turning points, not a physical rise.
LYAPUNOV_TOL = 1e-6

RATE_FIELDS = (
    ("success", Status.REACHED),
    ("collision", Status.COLLIDED),
    ("out_of_bounds", Status.OUT_OF_BOUNDS),
    ("joint_limit", Status.JOINT_LIMIT),
    ("timeout", Status.TIMEOUT),
    ("numerical", Status.NUMERICAL),
)


EPISODE_FIELDS = (
    "status",
    "time",
    "path_length",
    "min_clearance",
    "final_distance",
    "max_abs_eps",
    "max_lyapunov_rise",
    "d0",
    "t_star",
)
"""The per-episode arrays the simulator returns and `Episodes.from_arrays` reads, each `[B]`;
`Episodes` adds the two ratios computed from them."""


class Episodes(NamedTuple):
    """Per-episode results, NumPy arrays of shape `[B]`.

    `time_ratio` is the time to target over the obstacle-free `t*`, and
    `path_length_ratio` the path length over the straight-line distance to the
    target boundary `d0 - rT`; both are NaN unless the episode REACHED.
    """

    status: np.ndarray
    time: np.ndarray
    path_length: np.ndarray
    min_clearance: np.ndarray
    final_distance: np.ndarray
    max_abs_eps: np.ndarray
    max_lyapunov_rise: np.ndarray
    d0: np.ndarray
    t_star: np.ndarray
    time_ratio: np.ndarray
    path_length_ratio: np.ndarray

    @classmethod
    def from_arrays(cls, arrays: dict, target_radius: float) -> Episodes:
        a = {k: np.asarray(arrays[k]) for k in EPISODE_FIELDS}
        # No obstacle at all (every slot masked): the clearance is infinite, not the FAR placeholder.
        a["min_clearance"] = np.where(a["min_clearance"] >= FAR / 2, np.inf, a["min_clearance"])
        reached = a["status"] == Status.REACHED
        with np.errstate(divide="ignore", invalid="ignore"):
            a["time_ratio"] = np.where(reached, a["time"] / a["t_star"], np.nan)
            a["path_length_ratio"] = np.where(reached, a["path_length"] / (a["d0"] - target_radius), np.nan)
        return cls(**a)


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial share `k / n` (95 % by default).

    The bounds always bracket `k / n` and stay in `[0, 1]`; the lower bound is
    exactly 0.0 when `k == 0` and the upper bound exactly 1.0 when `k == n`
    (round-off would otherwise leave them a few ulps inside, and error bars
    computed as `share - lower` would come out negative).

    Args:
        k: successes, an integer in `[0, n]`.
        n: trials, an integer >= 0.
        z: the normal quantile of the confidence level (1.96 for 95 %).

    Returns:
        `(lower, upper)`, shares in `[0, 1]`; `(nan, nan)` when `n == 0`.

    Raises:
        JaxnavError: if `k` is outside `[0, n]`.
    """
    if n == 0:
        return (math.nan, math.nan)
    if not 0 <= k <= n:
        raise JaxnavError(f"wilson_interval: need 0 <= k <= n, got k = {k}, n = {n}")
    p = k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    lo = 0.0 if k == 0 else min(p, max(0.0, centre - half))
    hi = 1.0 if k == n else max(p, min(1.0, centre + half))
    return (lo, hi)


def _median(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def _min(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.min(x)) if x.size else math.nan


# Bits of the sort key resolved per pass of `StreamedMedian`: a histogram of 2^16 counts.
_DIGIT_BITS = 16


def _sort_keys(x: np.ndarray) -> np.ndarray:
    """Unsigned integers of the float bits of `x`, in the order of the (non-NaN) values.

    Positive floats get the sign bit set, negative ones all bits flipped, so that
    integer order is value order; the one pair of equal values with distinct keys is
    -0.0 < +0.0.
    """
    width = 8 * x.dtype.itemsize
    u = np.ascontiguousarray(x).view(f"u{x.dtype.itemsize}")
    top = np.array(1 << (width - 1), u.dtype)
    return np.where(u & top, ~u, u | top)


def _from_sort_key(key: int, dtype: np.dtype) -> np.ndarray:
    """The float of `dtype` whose `_sort_keys` is `key` (a 0-d array)."""
    width = 8 * dtype.itemsize
    u = np.array(key, f"u{dtype.itemsize}")
    top = np.array(1 << (width - 1), u.dtype)
    return (u ^ top if u & top else ~u).view(dtype)


class StreamedMedian:
    """`_median` of an array seen block by block, in a few passes over the blocks, out of core.

    A radix selection over the float bits (`_sort_keys`) of the finite values: the
    first pass counts them and histograms the top 16 bits of their keys, which gives
    the bin of each middle rank (one for an odd count, two for an even one); each
    further pass histograms the next 16 bits of the values in that bin, so that after
    `8 * itemsize / 16` passes (2 for float32) the middle values are known exactly.
    Their `np.median` (the value, or the mean of the two in the field's dtype, as
    `np.median` averages them) is `_median` of the whole array. Memory: one block and
    a histogram of 2^16 counts per middle rank.

    Use: each pass, `feed` every block (the same blocks in every pass, in any
    order), then `end_pass`; until `done`, then read `value`.
    """

    def __init__(self):
        self.dtype = None
        self.count = 0
        self.done = False
        self.value = math.nan
        self._shift = None  # low bit of the digit histogrammed in this pass
        self._targets = None  # per middle rank: [rank among the values of its bin, key prefix]
        self._hists = {}

    def feed(self, x: np.ndarray) -> None:
        """Counts one block of this pass (any shape; non-finite values are left out)."""
        if self.done:
            return
        x = np.asarray(x).ravel()
        if self.dtype is None:
            self.dtype = x.dtype
            self._shift = 8 * x.dtype.itemsize - _DIGIT_BITS
        elif x.dtype != self.dtype:
            raise JaxnavError(f"StreamedMedian: a block of {x.dtype} after blocks of {self.dtype}")
        x = x[np.isfinite(x)]
        if self._targets is None:
            self.count += x.size
        if not x.size:
            return
        keys = _sort_keys(x)
        digit_mask = (1 << _DIGIT_BITS) - 1
        prefixes = [None] if self._targets is None else sorted({p for _, p in self._targets})
        for p in prefixes:
            k = keys if p is None else keys[(keys >> (self._shift + _DIGIT_BITS)) == p]
            d = ((k >> self._shift) & digit_mask).astype(np.intp)
            h = np.bincount(d, minlength=1 << _DIGIT_BITS)
            self._hists[p] = h if p not in self._hists else self._hists[p] + h

    def end_pass(self) -> bool:
        """Ends a pass over the blocks; returns `done`."""
        if self.done:
            return True
        if self._targets is None:
            if self.count == 0:
                self.done = True
                return True
            ranks = sorted({(self.count - 1) // 2, self.count // 2})
            self._targets = [[r, None] for r in ranks]
        for t in self._targets:
            cum = np.cumsum(self._hists[t[1]])
            b = int(np.searchsorted(cum, t[0], side="right"))
            t[0] -= int(cum[b - 1]) if b else 0
            t[1] = b if t[1] is None else (t[1] << _DIGIT_BITS) | b
        self._hists = {}
        self._shift -= _DIGIT_BITS
        if self._shift < 0:
            middle = np.array([_from_sort_key(p, self.dtype) for _, p in self._targets], self.dtype)
            self.value = float(np.median(middle))
            self.done = True
        return self.done


def streamed_median(blocks) -> float:
    """`_median` of the concatenation of the arrays that `blocks()` iterates over, out of core.

    Args:
        blocks: a callable returning a fresh iterator over the blocks (called once per pass).

    Returns:
        The median of the finite values, equal to `_median` of the whole to the bit; NaN if none.
    """
    m = StreamedMedian()
    while True:
        for x in blocks():
            m.feed(x)
        if m.end_pass():
            return m.value


@dataclasses.dataclass(frozen=True)
class Summary:
    """Aggregate statistics of a batch; the per-episode arrays are in `episodes`.

    Non-finite (NUMERICAL) episodes are counted in `numerical_rate` and left out
    of every median and minimum, so they cannot poison the statistics.
    """

    n: int
    success_rate: float
    success_ci95: tuple[float, float]
    collision_rate: float
    collision_ci95: tuple[float, float]
    out_of_bounds_rate: float
    out_of_bounds_ci95: tuple[float, float]
    joint_limit_rate: float
    joint_limit_ci95: tuple[float, float]
    timeout_rate: float
    timeout_ci95: tuple[float, float]
    numerical_rate: float
    numerical_ci95: tuple[float, float]
    time_ratio_median: float
    path_length_ratio_median: float
    min_clearance_min: float
    min_clearance_median: float
    lyapunov_monotone_rate: float
    lyapunov_tolerance: float
    final_distance_median: float
    episodes: Episodes = dataclasses.field(repr=False, compare=False)

    def to_dict(self) -> dict:
        """JSON-ready dict of the summary fields (NaN becomes None)."""

        def clean(v):
            if isinstance(v, tuple):
                return [clean(x) for x in v]
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v

        return {f.name: clean(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "episodes"}

    def table(self, title: str = "") -> str:
        """A readable plain-text table of the summary."""
        rows = [f"{title}" if title else "", f"{'episodes':<26}{self.n:>10d}"]
        for name, _ in RATE_FIELDS:
            rate = getattr(self, f"{name}_rate")
            lo, hi = getattr(self, f"{name}_ci95")
            rows.append(f"{name + ' rate':<26}{100 * rate:>9.2f}%   [{100 * lo:.2f}, {100 * hi:.2f}]")
        for name in (
            "time_ratio_median",
            "path_length_ratio_median",
            "min_clearance_min",
            "min_clearance_median",
            "final_distance_median",
        ):
            rows.append(f"{name:<26}{getattr(self, name):>10.4f}")
        rows.append(f"{'lyapunov_monotone_rate':<26}{100 * self.lyapunov_monotone_rate:>9.2f}%")
        return "\n".join(r for r in rows if r != "" or title)


def summarize(episodes: Episodes, lyapunov_tol: float = LYAPUNOV_TOL) -> Summary:
    """Builds the `Summary` from per-episode arrays."""
    status = episodes.status
    n = int(status.size)
    fields = {}
    for name, code in RATE_FIELDS:
        k = int(np.sum(status == code))
        fields[f"{name}_rate"] = k / n if n else math.nan
        fields[f"{name}_ci95"] = wilson_interval(k, n)
    finite = status != Status.NUMERICAL
    monotone = episodes.max_lyapunov_rise[finite] <= lyapunov_tol
    return Summary(
        n=n,
        time_ratio_median=_median(episodes.time_ratio),
        path_length_ratio_median=_median(episodes.path_length_ratio),
        min_clearance_min=_min(episodes.min_clearance[finite]),
        min_clearance_median=_median(episodes.min_clearance[finite]),
        lyapunov_monotone_rate=float(np.mean(monotone)) if monotone.size else math.nan,
        lyapunov_tolerance=float(lyapunov_tol),
        final_distance_median=_median(episodes.final_distance[finite]),
        episodes=episodes,
        **fields,
    )


# The medians of a summary, and whether they are over the finite (not NUMERICAL) episodes only.
_MEDIANS = (
    ("time_ratio", False),
    ("path_length_ratio", False),
    ("min_clearance", True),
    ("final_distance", True),
)


def summarize_blocks(blocks, lyapunov_tol: float = LYAPUNOV_TOL, episodes=None) -> Summary:
    """`summarize` of a batch seen block by block, equal to it to the bit, out of core.

    The rates, the Lyapunov rate and the minimum are counted in the first pass over
    the blocks; the medians are `StreamedMedian` selections, which take one more pass
    for float32 fields (three more for float64). Memory: one block and a few
    histograms, whatever the batch size.

    Args:
        blocks: a callable returning a fresh iterator over `Episodes` (the parts of the
            batch, each once, in any order); called once per pass.
        lyapunov_tol: as for `summarize`.
        episodes: what the `Summary` keeps as its `episodes` (say a `ChunkedEpisodes`).

    Returns:
        The `Summary` that `summarize` gives for the concatenated blocks.
    """
    medians = {name: StreamedMedian() for name, _ in _MEDIANS}
    counts = dict.fromkeys((name for name, _ in RATE_FIELDS), 0)
    n = finite_n = monotone_k = 0
    least = None
    first = True
    while True:
        for ep in blocks():
            finite = ep.status != Status.NUMERICAL
            for name, only_finite in _MEDIANS:
                x = getattr(ep, name)
                medians[name].feed(x[finite] if only_finite else x)
            if not first:
                continue
            n += int(ep.status.size)
            for name, code in RATE_FIELDS:
                counts[name] += int(np.sum(ep.status == code))
            finite_n += int(np.sum(finite))
            monotone_k += int(np.sum(ep.max_lyapunov_rise[finite] <= lyapunov_tol))
            c = ep.min_clearance[finite]
            c = c[np.isfinite(c)]
            if c.size:
                m = np.min(c)
                least = m if least is None or m < least else least
        first = False
        if all([m.end_pass() for m in medians.values()]):
            break
    fields = {}
    for name, _ in RATE_FIELDS:
        fields[f"{name}_rate"] = counts[name] / n if n else math.nan
        fields[f"{name}_ci95"] = wilson_interval(counts[name], n)
    return Summary(
        n=n,
        time_ratio_median=medians["time_ratio"].value,
        path_length_ratio_median=medians["path_length_ratio"].value,
        min_clearance_min=math.nan if least is None else float(least),
        min_clearance_median=medians["min_clearance"].value,
        lyapunov_monotone_rate=monotone_k / finite_n if finite_n else math.nan,
        lyapunov_tolerance=float(lyapunov_tol),
        final_distance_median=medians["final_distance"].value,
        episodes=episodes,
        **fields,
    )
