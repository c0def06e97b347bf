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
