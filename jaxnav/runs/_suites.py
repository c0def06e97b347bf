"""Named hard world distributions for benchmarking controllers on held-out worlds.

A `Suite` fixes a world distribution (a `WorkspaceConfig`, or one of the samplers
`ClusterConfig` and `GapRowConfig` defined here) and the simulation settings that
go with it (`target_radius`, `robot_radius`, `v0`). `SUITES` maps each name to its
suite; `sample_suite(name, key, n, split=...)` draws its worlds.

Splits: `sample_suite` folds the suite's name and a constant of the split
(`"train"`, `"val"` or `"test"`) into the key, so the three splits of a suite are
independent streams and never share a world for the same key. Results are
reported on `"test"`; training and model selection (early stopping, picking a
checkpoint or a hyperparameter) must use only `"train"` and `"val"`.

`evaluate_suite` runs labelled controllers on the same test worlds of every
chosen suite and returns rows of success and failure rates with Wilson 95 %
intervals, plus the per-episode statuses for paired comparisons
(`paired_sign_test`). The result writes itself as a markdown table, CSV, JSON
and a figure.

Lengths are in workspace units, times in seconds, speeds in units per second.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
import time
import zlib
from collections.abc import Mapping, Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._checks import as_key, check_count
from jaxnav._errors import JaxnavError
from jaxnav.sim import _workspace as _workspace
from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._metrics import wilson_interval
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import (
    PAD_CENTER,
    PAD_RADIUS,
    Workspace,
    WorkspaceConfig,
    _first_true,
    _pick,
    sample_workspaces,
)

# The samplers draw and test in float32 whatever the default float, so a key gives the same
# worlds with and without x64 (`sample_workspaces` does the same).
F32 = jnp.float32

SPLITS = {"train": 0x747261, "val": 0x76616C, "test": 0x74657374}
"""The constant each split folds into the key."""

FAILURES = ("collision", "out_of_bounds", "timeout", "numerical")
"""Failure statuses reported per suite and controller (point-mass robots)."""

_RATES = (("success", Status.REACHED), ("collision", Status.COLLIDED), ("out_of_bounds", Status.OUT_OF_BOUNDS))
_RATES += (("timeout", Status.TIMEOUT), ("numerical", Status.NUMERICAL))


# ----------------------------------------------------------------------------- samplers


def _check_common(c) -> None:
    """Checks of the start/target fields shared by the samplers defined here."""
    nums = (c.robot_radius, c.target_radius, c.clearance, c.margin, c.min_start_target)
    if not all(math.isfinite(float(v)) and v >= 0 for v in nums):
        raise JaxnavError(
            f"{type(c).__name__}: robot_radius, target_radius, clearance, margin and "
            "min_start_target must be finite and >= 0"
        )
    w, h = c.size
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
        raise JaxnavError(f"{type(c).__name__}: size must be positive, got {c.size}")
    if c.candidates < 1 or c.max_rounds < 1:
        raise JaxnavError(f"{type(c).__name__}: candidates and max_rounds must be >= 1")
    lo = max(c.margin, c.robot_radius, c.target_radius)
    if 2 * lo >= min(w, h):
        raise JaxnavError(f"{type(c).__name__}: margin and radii leave no room in a {w:g} x {h:g} workspace")


def _endpoints(key, c, centers, radii, mask, start_x=None, target_x=None):
    """Start and target for `n` worlds, `c.candidates` uniform tries each.

    The rules are `WorkspaceConfig`'s: start and the whole target disk keep
    `c.clearance` from every obstacle inflated by `c.robot_radius`, both keep
    `max(margin, robot_radius, target_radius)` from the walls, and they lie at
    least `c.min_start_target` apart.

    Args:
        key: a JAX key.
        c: a sampler config with the start/target fields.
        centers: `[n, K, 2]` obstacle centres.
        radii: `[n, K]` obstacle radii.
        mask: `[n, K]` bool, real obstacles.
        start_x: optional `([n], [n])` bounds of the start's x coordinate.
        target_x: optional `([n], [n])` bounds of the target's x coordinate.

    Returns:
        `start [n, 2]`, `target [n, 2]` and `ok [n]` (False where no candidate fitted).
    """
    n = centers.shape[0]
    w, h = c.size
    lo = max(c.margin, c.robot_radius, c.target_radius)
    k_s, k_t = jax.random.split(key)

    def draw(k, xr):
        u = jax.random.uniform(k, (n, c.candidates, 2), F32)
        x0, x1 = (jnp.full((n,), lo, F32), jnp.full((n,), w - lo, F32)) if xr is None else xr
        x = x0[:, None] + u[..., 0] * (x1 - x0)[:, None]
        y = lo + u[..., 1] * (h - 2 * lo)
        return jnp.stack([x, y], axis=-1)  # [n, C, 2]

    def clear(p, extra):
        dist = jnp.linalg.norm(p[:, :, None] - centers[:, None], axis=-1)
        gap = dist - radii[:, None] - c.robot_radius - extra
        return jnp.all((gap >= c.clearance) | ~mask[:, None], axis=-1)

    ps = draw(k_s, start_x)
    i_s, ok_s = _first_true(clear(ps, 0.0))
    start = _pick(ps, i_s)
    pt = draw(k_t, target_x)
    far = jnp.linalg.norm(pt - start[:, None], axis=-1) >= max(c.min_start_target, c.target_radius * 1.0001)
    i_t, ok_t = _first_true(clear(pt, c.target_radius) & far)
    return start, _pick(pt, i_t), ok_s & ok_t


def _draw(round_fn, key, n: int, config, what: str) -> Workspace:
    """`n` worlds from `round_fn(key, block, config) -> (arrays, ok)`, in blocks of `SAMPLE_BLOCK`.

    Block `j` comes from `fold_in(key, j)`; worlds of a block that failed are redrawn
    from `fold_in(block_key, r)`, `r = 1 .. max_rounds - 1`. As for
    `sample_workspaces`, the first `n` worlds of a larger draw are the same.
    """
    blocks, block = [], _workspace.SAMPLE_BLOCK
    for j in range(-(-n // block)):
        bkey = jax.random.fold_in(key, j)
        arrays, ok = round_fn(jax.random.fold_in(bkey, 0), block, config)
        arrays = list(arrays)
        for r in range(1, config.max_rounds):
            if bool(ok.all()):
                break
            redo, ok_r = round_fn(jax.random.fold_in(bkey, r), block, config)
            take = ~ok & ok_r
            arrays = [jnp.where(take.reshape((-1,) + (1,) * (a.ndim - 1)), b, a) for a, b in zip(arrays, redo)]
            ok = ok | ok_r
        take = min(block, n - j * block)
        bad = int((~ok[:take]).sum())
        if bad:
            raise JaxnavError(
                f"{what}: {bad} worlds could not be drawn after {config.max_rounds} rounds of "
                f"{config.candidates} candidates; the request is too dense"
            )
        blocks.append([a[:take] for a in arrays])
    start, target, centers, radii, mask = (jnp.concatenate(p) if len(p) > 1 else p[0] for p in zip(*blocks))
    dtype = jnp.zeros(()).dtype
    size = jnp.broadcast_to(jnp.asarray(config.size, dtype), (n, 2))
    return Workspace(start.astype(dtype), target.astype(dtype), centers.astype(dtype), radii.astype(dtype), mask, size)


@dataclasses.dataclass(frozen=True)
class ClusterConfig:
    """Overlapping clusters of disks around a few cluster centres.

    Each world has `n_clusters` cluster centres, uniform in the workspace shrunk by
    `centre_margin`; around each, `disks_per_cluster` disks whose centres are
    uniform in a disk of radius `spread` and whose radii are uniform in
    `radius_range`. Disks of a cluster usually overlap into one blob with bays
    and pockets: concave shapes in which a reactive rule can be trapped. Start
    and target follow `WorkspaceConfig`'s rules.

    Attributes:
        n_clusters: clusters per world.
        disks_per_cluster: disks per cluster (obstacle slots `K = n_clusters * disks_per_cluster`).
        spread: radius of the disk around a cluster centre in which its disk centres lie, length.
        radius_range: `(min, max)` disk radius, length.
        centre_margin: distance of the cluster centres from the walls, length.
        size: `(W, H)` of the workspace, length.
        robot_radius: `rt`, length.
        target_radius: `rT`, length.
        clearance: clearance of start and target disk from every inflated disk, length.
        margin: distance of start and target from the walls, length.
        min_start_target: minimum start-target distance, length.
        candidates: candidate draws for start and target per round.
        max_rounds: rounds of redraws before giving up.
    """

    n_clusters: int = 4
    disks_per_cluster: int = 4
    spread: float = 2.0
    radius_range: tuple[float, float] = (0.5, 1.5)
    centre_margin: float = 3.0
    size: tuple[float, float] = (30.0, 25.0)
    robot_radius: float = 0.25
    target_radius: float = 1.0
    clearance: float = 0.5
    margin: float = 1.0
    min_start_target: float = 10.0
    candidates: int = 32
    max_rounds: int = 8

    @property
    def slots(self) -> int:
        """Obstacle slots `K` of a drawn batch."""
        return self.n_clusters * self.disks_per_cluster

    def check(self) -> None:
        """Rejects malformed settings.

        Raises:
            JaxnavError: naming the field.
        """
        _check_common(self)
        if self.n_clusters < 1 or self.disks_per_cluster < 1:
            raise JaxnavError("ClusterConfig: n_clusters and disks_per_cluster must be >= 1")
        rmin, rmax = self.radius_range
        if not 0 < rmin <= rmax or not math.isfinite(rmax):
            raise JaxnavError(f"ClusterConfig: radius_range needs 0 < min <= max, got {self.radius_range}")
        if not (math.isfinite(self.spread) and self.spread >= 0):
            raise JaxnavError(f"ClusterConfig: spread must be >= 0, got {self.spread}")
        if not 0 <= 2 * self.centre_margin < min(self.size):
            raise JaxnavError(f"ClusterConfig: centre_margin {self.centre_margin:g} leaves no room")

    def sample(self, key: jax.Array, n: int) -> Workspace:
        """Draws `n` worlds (`B = n`, `K = slots`)."""
        self.check()
        return _draw(_cluster_round, key, n, self, "clusters")


@partial(jax.jit, static_argnums=(1, 2))
def _cluster_round(key, n: int, c: ClusterConfig):
    k_c, k_o, k_a, k_r, k_e = jax.random.split(key, 5)
    m, nc = c.disks_per_cluster, c.n_clusters
    wh = jnp.asarray(c.size, F32)
    cc = c.centre_margin + jax.random.uniform(k_c, (n, nc, 2), F32) * (wh - 2 * c.centre_margin)
    rho = c.spread * jnp.sqrt(jax.random.uniform(k_o, (n, nc, m), F32))
    ang = 2 * jnp.pi * jax.random.uniform(k_a, (n, nc, m), F32)
    centers = cc[:, :, None] + rho[..., None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=-1)
    centers = centers.reshape(n, nc * m, 2)
    radii = jax.random.uniform(k_r, (n, nc * m), F32, minval=c.radius_range[0], maxval=c.radius_range[1])
    mask = jnp.ones((n, nc * m), bool)
    start, target, ok = _endpoints(k_e, c, centers, radii, mask)
    return (start, target, centers, radii, mask), ok


@dataclasses.dataclass(frozen=True)
class GapRowConfig:
    """A wall of disks across the workspace with narrow gaps; start and target on opposite sides.

    The disks' centres lie on the vertical line `x = x_row` (`x_row` uniform in
    `row_x`). From the bottom wall up, disk radii are uniform in `radius_range`
    and the surface-to-surface gap between consecutive disks is uniform in
    `gap_range` robot diameters (`2 * robot_radius`). The first disk crosses the
    bottom wall (its centre lies in `[0, r]`); the last one is grown, keeping its
    bottom, until it reaches the top wall (its radius can exceed
    `radius_range[1]` by up to half a gap), so the only passages from one side to
    the other are the gaps. Start lies left of the row and target right of it;
    each world is mirrored left-right with probability 1/2.

    Attributes:
        row_x: `(min, max)` of the row's x coordinate, length.
        radius_range: `(min, max)` disk radius, length.
        gap_range: `(min, max)` gap between consecutive disks, in robot diameters.
        size: `(W, H)` of the workspace, length.
        robot_radius: `rt`, length.
        target_radius: `rT`, length.
        clearance: clearance of start and target disk from every inflated disk, length.
        margin: distance of start and target from the walls, length.
        min_start_target: minimum start-target distance, length.
        candidates: candidate draws for start and target per round.
        max_rounds: rounds of redraws before giving up.
    """

    row_x: tuple[float, float] = (13.0, 17.0)
    radius_range: tuple[float, float] = (1.0, 2.0)
    gap_range: tuple[float, float] = (1.2, 2.0)
    size: tuple[float, float] = (30.0, 25.0)
    robot_radius: float = 0.25
    target_radius: float = 1.0
    clearance: float = 0.5
    margin: float = 1.0
    min_start_target: float = 10.0
    candidates: int = 32
    max_rounds: int = 8

    @property
    def slots(self) -> int:
        """Obstacle slots `K`: enough for the most disks a row can need."""
        rmin, rmax = self.radius_range
        pitch = 2 * rmin + self.gap_range[0] * 2 * self.robot_radius
        return int(math.ceil((self.size[1] + rmax) / pitch)) + 1

    def check(self) -> None:
        """Rejects malformed settings.

        Raises:
            JaxnavError: naming the field.
        """
        _check_common(self)
        rmin, rmax = self.radius_range
        if not 0 < rmin <= rmax or not math.isfinite(rmax):
            raise JaxnavError(f"GapRowConfig: radius_range needs 0 < min <= max, got {self.radius_range}")
        gmin, gmax = self.gap_range
        if not 0 < gmin <= gmax or not math.isfinite(gmax):
            raise JaxnavError(f"GapRowConfig: gap_range needs 0 < min <= max, got {self.gap_range}")
        if self.robot_radius <= 0:
            raise JaxnavError("GapRowConfig: robot_radius must be positive (gaps are in robot diameters)")
        x0, x1 = self.row_x
        if not 0 < x0 <= x1 < self.size[0]:
            raise JaxnavError(f"GapRowConfig: row_x needs 0 < min <= max < W, got {self.row_x}")

    def sample(self, key: jax.Array, n: int) -> Workspace:
        """Draws `n` worlds (`B = n`, `K = slots`)."""
        self.check()
        return _draw(_gap_row_round, key, n, self, "narrow gaps")


@partial(jax.jit, static_argnums=(1, 2))
def _gap_row_round(key, n: int, c: GapRowConfig):
    k_x, k_r, k_g, k_y, k_f, k_e = jax.random.split(key, 6)
    kk = c.slots
    w, h = c.size
    diameter = 2 * c.robot_radius
    x_row = jax.random.uniform(k_x, (n,), F32, minval=c.row_x[0], maxval=c.row_x[1])
    r = jax.random.uniform(k_r, (n, kk), F32, minval=c.radius_range[0], maxval=c.radius_range[1])
    g = diameter * jax.random.uniform(k_g, (n, kk), F32, minval=c.gap_range[0], maxval=c.gap_range[1])
    y0 = jax.random.uniform(k_y, (n,), F32) * r[:, 0]
    # Bottom of disk i: y0 - r0 + sum_{j < i} (2 r_j + g_j).
    pitch = 2 * r + g
    bottom = (y0 - r[:, 0])[:, None] + jnp.concatenate(
        [jnp.zeros((n, 1), F32), jnp.cumsum(pitch[:, :-1], axis=1)], axis=1
    )
    mask = bottom < h
    last = jnp.sum(mask, axis=1) - 1
    is_last = jnp.arange(kk)[None, :] == last[:, None]
    r = jnp.where(is_last, jnp.maximum(r, (h - bottom) / 2), r)
    y = bottom + r
    centers = jnp.stack([jnp.broadcast_to(x_row[:, None], (n, kk)), y], axis=-1)
    centers = jnp.where(mask[..., None], centers, PAD_CENTER)
    radii = jnp.where(mask, r, PAD_RADIUS)
    lo = max(c.margin, c.robot_radius, c.target_radius)
    start, target, ok = _endpoints(
        k_e,
        c,
        centers,
        radii,
        mask,
        start_x=(jnp.full((n,), lo, F32), x_row),
        target_x=(x_row, jnp.full((n,), w - lo, F32)),
    )
    flip = jax.random.bernoulli(k_f, F32(0.5), (n,))

    def mirror(p):
        return jnp.where(flip.reshape((-1,) + (1,) * (p.ndim - 1)), p.at[..., 0].set(w - p[..., 0]), p)

    centers = jnp.where(mask[..., None], mirror(centers), PAD_CENTER)
    ok = ok & ~mask[:, -1]  # the row closed within the slots (always, by `slots`)
    return (mirror(start), mirror(target), centers, radii, mask), ok


# ----------------------------------------------------------------------------- suites


@dataclasses.dataclass(frozen=True)
class Suite:
    """A named world distribution and the simulation settings it fixes.

    Attributes:
        name: the suite's name, a key of `SUITES`.
        version: bumped whenever the worlds a key draws change.
        description: one line on what the worlds are and why they are hard.
        world: the distribution: a `WorkspaceConfig`, `ClusterConfig` or `GapRowConfig`.
        target_radius: `rT` of the simulation, length (the world's own `target_radius`).
        robot_radius: `rt` of the simulation, length (the world's own `robot_radius`).
        v0: initial speed `|v0|`, length / second.
    """

    name: str
    version: int
    description: str
    world: WorkspaceConfig | ClusterConfig | GapRowConfig
    target_radius: float = SimConfig.target_radius
    robot_radius: float = SimConfig.robot_radius
    v0: float = SimConfig.v0

    def __post_init__(self):
        for f in ("target_radius", "robot_radius"):
            if float(getattr(self.world, f)) != float(getattr(self, f)):
                raise JaxnavError(
                    f"suite {self.name!r}: {f} {getattr(self, f):g} differs from the world's {getattr(self.world, f):g}"
                )

    def sim_config(self, base: SimConfig | None = None) -> SimConfig:
        """`base` (default `SimConfig()`) with this suite's `target_radius`, `robot_radius` and `v0`.

        Everything else (`dt`, `d_max`, `steps`, `walls`, ...) is `base`'s.
        """
        base = SimConfig() if base is None else base
        return base.replace(target_radius=self.target_radius, robot_radius=self.robot_radius, v0=self.v0)

    def horizon(self, ws: Workspace, base: SimConfig | None = None, factor: float = 2.0) -> int:
        """RK4 steps for `ws`: `horizon_steps(ws, self.sim_config(base), factor)`."""
        return horizon_steps(ws, self.sim_config(base), factor)

    def params(self) -> dict:
        """JSON-ready description: name, version, sampler type and fields, simulation settings."""
        return dict(
            name=self.name,
            version=self.version,
            description=self.description,
            sampler=type(self.world).__name__,
            world=dataclasses.asdict(self.world),
            target_radius=self.target_radius,
            robot_radius=self.robot_radius,
            v0=self.v0,
        )


_D_MAX = SimConfig.d_max

SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite(
            "default-8",
            1,
            "jaxnav's default sampler: 8 non-overlapping disks of radius 1-2.5, gap 0.5; the paper-like setting",
            WorkspaceConfig(),
        ),
        Suite(
            "dense-16",
            1,
            "16 non-overlapping disks of radius 1-2.5 (gap 0.5): twice the default density",
            WorkspaceConfig(n_obstacles=(16, 16)),
        ),
        Suite(
            "dense-24",
            1,
            "24 non-overlapping disks of radius 1-2.5 (gap 0.5): a third of the workspace covered",
            WorkspaceConfig(n_obstacles=(24, 24)),
        ),
        Suite(
            "near-target",
            1,
            f"8 disks; every target centre lies within d_max = {_D_MAX:g} of an inflated disk (and its disk "
            "0.5 clear of it): an obstacle beyond the target keeps the paper's rules turning",
            WorkspaceConfig(target_radius=0.5, target_max_clearance=_D_MAX - 0.5),
            target_radius=0.5,
        ),
        Suite(
            "overlapping",
            1,
            "8 disks of radius 0.5-2.5 that may overlap, small target (0.5), robot radius 0.2, v0 4",
            WorkspaceConfig(
                non_overlapping=False, radius_range=(0.5, 2.5), robot_radius=0.2, target_radius=0.5, clearance=0.5
            ),
            target_radius=0.5,
            robot_radius=0.2,
            v0=4.0,
        ),
        Suite(
            "clusters",
            1,
            "4 clusters of 4 overlapping disks (radius 0.5-1.5 within 2 of the cluster centre): concave pockets",
            ClusterConfig(),
        ),
        Suite(
            "narrow-gaps",
            1,
            "a row of disks across the workspace with gaps of 1.2-2 robot diameters; start and target on "
            "opposite sides, so the robot must thread a gap",
            GapRowConfig(),
        ),
    )
}
"""The suites by name."""


def get_suite(name: str | Suite) -> Suite:
    """The suite called `name` (a `Suite` is returned as is).

    Raises:
        JaxnavError: for an unknown name, listing the known ones.
    """
    if isinstance(name, Suite):
        return name
    if name not in SUITES:
        raise JaxnavError(f"unknown suite {name!r} (choose from {', '.join(SUITES)})")
    return SUITES[name]


def split_key(suite: str | Suite, key, split: str = "test") -> jax.Array:
    """The key `sample_suite` draws `split` of `suite` from.

    `key` folded with the suite's name (CRC-32) and the split's constant in `SPLITS`.

    Raises:
        JaxnavError: for an unknown suite or split.
    """
    s = get_suite(suite)
    if split not in SPLITS:
        raise JaxnavError(f"split: need one of {', '.join(SPLITS)}, got {split!r}")
    key = as_key(key)
    key = jax.random.fold_in(key, zlib.crc32(s.name.encode()) & 0x7FFFFFFF)
    return jax.random.fold_in(key, SPLITS[split])


def sample_suite(name: str | Suite, key, n: int, *, split: str = "test") -> Workspace:
    """Draws `n` worlds of a suite, deterministically for `key`.

    The same `(name, key, n, split)` gives the same bits; the three splits are
    independent streams (see the module docstring: report on `"test"`, train and
    select on `"train"` and `"val"` only). The first `n` worlds of a larger draw
    are the same.

    Args:
        name: a key of `SUITES` (or a `Suite`).
        key: a `jax.random.key` (or an int seed).
        n: number of worlds, >= 1.
        split: `"train"`, `"val"` or `"test"`.

    Returns:
        A `Workspace` with `B = n`; simulate it under `SUITES[name].sim_config()`.

    Raises:
        JaxnavError: for an unknown suite or split, or `n < 1`.
    """
    s = get_suite(name)
    k = split_key(s, key, split)
    n = check_count(n, "n")
    if isinstance(s.world, WorkspaceConfig):
        return sample_workspaces(k, n, s.world)
    return s.world.sample(k, n)


def encode_statuses(status) -> str:
    """`[n]` `Status` codes (0-9) as a string of `n` digits, the form `suite.json` keeps them in."""
    codes = np.asarray(status).astype(np.int64)
    if codes.size and (codes.min() < 0 or codes.max() > 9):
        raise JaxnavError(f"status: codes must be 0-9, got {sorted(set(codes.tolist()))}")
    return "".join(map(str, codes.tolist()))


def decode_statuses(text: str) -> np.ndarray:
    """The `[n]` int8 `Status` codes of an `encode_statuses` string."""
    return np.frombuffer(text.encode("ascii"), np.uint8).astype(np.int8) - ord("0")


CONTROLLER_NAMES = ("paper", "improved", "apf", "apf+walls")
"""The built-in controller entries of `named_entries` (and of `jaxnav suite --controllers`)."""


def named_entries(names: Sequence[str]) -> dict:
    """`{name: (controller, walls)}` for built-in names, ready for `evaluate_suite`.

    `paper`: `TeacherController()`, walls off (the paper's rules). `improved`:
    `TeacherController(target_aware=True)` with walls. `apf`: `APFController()`,
    walls off; `apf+walls`: the same with walls.

    Raises:
        JaxnavError: for an unknown name.
    """
    from jaxnav.sim._controllers import APFController, TeacherController

    out = {}
    for name in names:
        if name == "paper":
            out[name] = (TeacherController(), False)
        elif name == "improved":
            try:
                out[name] = (TeacherController(target_aware=True), True)
            except TypeError:
                raise JaxnavError("improved: this jaxnav's TeacherController has no target_aware option") from None
        elif name in ("apf", "apf+walls"):
            out[name] = (APFController(), name == "apf+walls")
        else:
            raise JaxnavError(f"unknown controller {name!r} (choose from {', '.join(CONTROLLER_NAMES)})")
    return out


# ----------------------------------------------------------------------------- sign test


class SignTest(NamedTuple):
    """Paired comparison of two controllers' successes on the same worlds.

    Attributes:
        a_only: worlds that A reached and B did not.
        b_only: worlds that B reached and A did not.
        p_value: exact two-sided binomial test of `a_only` against `Binomial(a_only + b_only, 1/2)`.
    """

    a_only: int
    b_only: int
    p_value: float


def sign_test_p(a_only: int, b_only: int) -> float:
    """Exact two-sided sign-test p-value for `a_only` against `b_only` discordant pairs.

    `p = min(1, 2 * P[X <= min(a, b)])` for `X ~ Binomial(a + b, 1/2)`, in exact
    integer arithmetic; 1.0 without discordant pairs.
    """
    if a_only < 0 or b_only < 0:
        raise JaxnavError(f"sign test: counts must be >= 0, got {a_only}, {b_only}")
    m = a_only + b_only
    if m == 0:
        return 1.0
    tail = sum(math.comb(m, i) for i in range(min(a_only, b_only) + 1))
    return min(1.0, (2 * tail) / (1 << m))


def paired_sign_test(status_a, status_b) -> SignTest:
    """Exact two-sided sign test on discordant success pairs of two controllers.

    Args:
        status_a: `[B]` statuses of controller A (`jaxnav.Status` codes).
        status_b: `[B]` statuses of controller B on the same worlds, in the same order.

    Returns:
        A `SignTest`.

    Raises:
        JaxnavError: if the arrays differ in shape or are empty.
    """
    a = np.asarray(status_a).reshape(-1) == Status.REACHED
    b = np.asarray(status_b).reshape(-1) == Status.REACHED
    if np.shape(status_a) != np.shape(status_b) or a.size == 0:
        raise JaxnavError(
            f"paired_sign_test: need two non-empty status arrays of one shape, got "
            f"{list(np.shape(status_a))} and {list(np.shape(status_b))}"
        )
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    return SignTest(a_only, b_only, sign_test_p(a_only, b_only))


# ----------------------------------------------------------------------------- evaluation


def check_entries(entries: Mapping) -> dict:
    """`entries` as `{label: (controller, walls)}`, checked.

    Raises:
        JaxnavError: for an empty dict, a label that is not a non-empty string, a
            `walls` that is not a bool, or walls where `SimConfig` has no such option.
    """
    if not isinstance(entries, Mapping) or not entries:
        raise JaxnavError("entries: need a non-empty dict label -> (controller, walls)")
    out = {}
    for label, entry in entries.items():
        if not isinstance(label, str) or not label:
            raise JaxnavError(f"entries: labels must be non-empty strings, got {label!r}")
        ctl, walls = entry if isinstance(entry, tuple) else (entry, False)
        if not isinstance(walls, (bool, np.bool_)):
            raise JaxnavError(f"entries[{label!r}]: walls must be True or False, got {walls!r}")
        out[label] = (ctl, bool(walls))
    return out


def _row(suite: Suite, label: str, walls: bool, split: str, status: np.ndarray, steps: int, cfg, summary) -> dict:
    n = int(status.size)
    row = dict(suite=suite.name, version=suite.version, controller=label, walls=walls, split=split, n=n)
    row.update(steps=steps, horizon_s=steps * float(cfg.dt))
    for name, code in _RATES:
        k = int(np.sum(status == code))
        lo, hi = wilson_interval(k, n)
        row.update({f"{name}_rate": k / n, f"{name}_lo": lo, f"{name}_hi": hi})
    row.update(
        time_ratio_median=summary.time_ratio_median,
        path_length_ratio_median=summary.path_length_ratio_median,
        min_clearance_min=summary.min_clearance_min,
    )
    return row


@dataclasses.dataclass
class SuiteResult:
    """What `evaluate_suite` returns.

    Attributes:
        rows: one dict per (suite, controller), in suite then entry order:
            `suite, version, controller, walls, split, n, steps, horizon_s`, then
            `<status>_rate, <status>_lo, <status>_hi` (shares and Wilson 95 %
            bounds) for success and every failure in `FAILURES`, the medians
            `time_ratio_median`, `path_length_ratio_median`, the smallest clearance
            `min_clearance_min` and `seconds` (wall time of that evaluation).
        statuses: `{suite: {controller: [n] int8 statuses}}`, worlds in the same
            order for every controller of a suite.
        suites: the suites' `params()` by name, with the `steps` used.
        split: the split evaluated.
        horizon_factor: the horizon, in multiples of the slowest obstacle-free `t*`.
    """

    rows: list
    statuses: dict
    suites: dict
    split: str
    horizon_factor: float

    @property
    def labels(self) -> list[str]:
        """Controller labels in entry order."""
        return list(dict.fromkeys(r["controller"] for r in self.rows))

    def sign_test(self, suite: str, a: str, b: str) -> SignTest:
        """`paired_sign_test` of controllers `a` and `b` on `suite`'s worlds."""
        try:
            sa, sb = self.statuses[suite][a], self.statuses[suite][b]
        except KeyError as e:
            raise JaxnavError(f"sign_test: no statuses for {e.args[0]!r}") from None
        return paired_sign_test(sa, sb)

    def sign_tests(self) -> list[dict]:
        """Every pair of controllers on every suite: `suite, a, b, a_only, b_only, p_value`."""
        out = []
        for suite, by_label in self.statuses.items():
            for a, b in itertools.combinations(by_label, 2):
                t = self.sign_test(suite, a, b)
                out.append(dict(suite=suite, a=a, b=b, **t._asdict()))
        return out

    def markdown(self) -> str:
        """The rows (and the sign tests, with two controllers or more) as markdown."""
        text = suite_table(self.rows)
        tests = self.sign_tests()
        if tests:
            text += "\n\n" + sign_test_table(tests)
        return text

    def to_dict(self) -> dict:
        """JSON-ready: split, horizon factor, suites, rows, sign tests and statuses.

        The statuses of a controller on a suite are one string, a `Status` code per
        world (`encode_statuses`): 10,000 worlds take 10 kB, not 10,000 JSON lines.
        """
        return dict(
            split=self.split,
            horizon_factor=self.horizon_factor,
            suites=self.suites,
            rows=self.rows,
            sign_tests=self.sign_tests(),
            statuses={s: {k: encode_statuses(v) for k, v in d.items()} for s, d in self.statuses.items()},
        )

    def figure(self, title: str = ""):
        """`jaxnav.viz.suite_figure` of the rows, failures in the order of `FAILURES`."""
        from jaxnav.viz._suites import suite_figure  # matplotlib loads on first use only

        return suite_figure(self.rows, failures=FAILURES, title=title)

    def write(self, out_dir, stem: str = "suite", extra: Mapping | None = None) -> list:
        """Writes `stem.md`, `stem.csv`, `stem.json` and `stem.png` into `out_dir` (atomically).

        Args:
            out_dir: an existing directory.
            stem: the files' name without suffix.
            extra: more JSON-ready facts for `stem.json` (the command, versions, ...).

        Returns:
            The paths written.
        """
        from pathlib import Path

        from jaxnav.runs import _io as io

        d = Path(out_dir)
        paths = [d / f"{stem}.{ext}" for ext in ("md", "csv", "json", "png")]
        io.atomic_write(paths[0], lambda f: f.write((self.markdown() + "\n").encode("utf-8")))
        io.write_csv(paths[1], self.rows)
        io.write_json(paths[2], {**(extra or {}), **self.to_dict()})
        io.save_figure(self.figure(), paths[3])
        return paths


def evaluate_suite(
    entries: Mapping,
    *,
    suites: Sequence[str] | None = None,
    n: int = 1024,
    key=0,
    split: str = "test",
    horizon_factor: float = 2.0,
    base: SimConfig | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
    stream=None,
    options=None,
) -> SuiteResult:
    """Evaluates labelled controllers on the same held-out worlds of every chosen suite.

    For each suite, `n` worlds are drawn once (`sample_suite(name, key, n,
    split=split)`) and every entry runs on them with `jaxnav.evaluate` under
    `suite.sim_config(base)` (with the entry's `walls`) and a horizon of
    `horizon_steps(ws, cfg, horizon_factor)` steps, shared by all entries.

    Args:
        entries: `{label: (controller, walls)}`; a bare controller means walls off.
            E.g. `{"paper": (TeacherController(), False),
            "improved": (TeacherController(target_aware=True), True)}`.
        suites: names from `SUITES` (default all, in `SUITES` order).
        n: worlds per suite, >= 1.
        key: a `jax.random.key` or an int seed.
        split: `"test"` for reported results; `"train"`/`"val"` for development.
        horizon_factor: horizon in multiples of the slowest obstacle-free `t*` (> 0).
        base: the `SimConfig` whose `dt`, `d_max` (and anything but the suite's
            radii, `v0`, `steps` and `walls`) are used; default `SimConfig()`.
        chunk_size: episodes per compiled call (None: `jaxnav.runs.CHUNK_SIZE`).
        progress: print a line per suite, entry and chunk to `stream` (default stderr).
        stream: where progress goes.
        options: `jaxnav.KernelOptions` of the evaluation kernel (default `KernelOptions()`).

    Returns:
        A `SuiteResult`.

    Raises:
        JaxnavError: for unknown suites or a bad split, `n < 1`, a bad horizon
            factor, malformed entries.
    """
    from jaxnav.runs._evaluate import Progress, evaluate

    entries = check_entries(entries)
    names = list(SUITES) if suites is None else list(suites)
    if not names:
        raise JaxnavError("suites: need at least one suite")
    chosen = [get_suite(s) for s in names]
    if len(set(names)) != len(names):
        raise JaxnavError(f"suites: a suite is named twice in {names}")
    if split not in SPLITS:
        raise JaxnavError(f"split: need one of {', '.join(SPLITS)}, got {split!r}")
    if not (isinstance(horizon_factor, (int, float)) and math.isfinite(horizon_factor) and horizon_factor > 0):
        raise JaxnavError(f"horizon_factor: need a positive number, got {horizon_factor!r}")
    stream = stream or sys.stderr

    def say(msg):
        if progress:
            print(f"suite: {msg}", file=stream, flush=True)

    rows, statuses, params = [], {}, {}
    for s in chosen:
        t0 = time.perf_counter()
        ws = sample_suite(s, key, n, split=split)
        cfg0 = s.sim_config(base)
        steps = s.horizon(ws, base, horizon_factor)
        params[s.name] = dict(s.params(), steps=steps, horizon_s=steps * float(cfg0.dt))
        say(
            f"{s.name} v{s.version}: {n:,} {split} worlds ({ws.max_obstacles} obstacle slots) drawn in "
            f"{time.perf_counter() - t0:.1f} s; horizon {steps:,} steps ({steps * float(cfg0.dt):g} s)"
        )
        statuses[s.name] = {}
        for label, (ctl, walls) in entries.items():
            cfg = cfg0.replace(steps=steps, save_every=0, walls=walls)
            t1 = time.perf_counter()
            prog = Progress(f"suite: {s.name} / {label}", stream) if progress else None
            summary = evaluate(ws, ctl, cfg, chunk_size=chunk_size, progress=prog, options=options)
            status = np.asarray(summary.episodes.status).astype(np.int8)
            row = _row(s, label, walls, split, status, steps, cfg, summary)
            row["seconds"] = time.perf_counter() - t1
            rows.append(row)
            statuses[s.name][label] = status
            lo, hi = row["success_lo"], row["success_hi"]
            say(
                f"{s.name} / {label}: success {100 * row['success_rate']:.1f} % "
                f"[{100 * lo:.1f}, {100 * hi:.1f}] in {row['seconds']:.1f} s"
            )
    return SuiteResult(rows, statuses, params, split, float(horizon_factor))


# ----------------------------------------------------------------------------- writers


def _pct(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f}"


def suite_table(rows: Sequence[Mapping]) -> str:
    """A markdown table: one line per (suite, controller), success with its 95 % interval, failure rates (%)."""
    head = ["suite", "controller", "walls", "n", "success % [95 % CI]"]
    head += [f"{f.replace('_', ' ')} %" for f in FAILURES] + ["time ratio"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" if i < 3 else "--:" for i in range(len(head))) + "|"]
    for r in rows:
        tr = r.get("time_ratio_median")
        cells = [f"{r['suite']} v{r['version']}", r["controller"], "yes" if r["walls"] else "no", f"{r['n']:,}"]
        cells.append(f"{_pct(r['success_rate'])} [{_pct(r['success_lo'])}, {_pct(r['success_hi'])}]")
        cells += [_pct(r[f"{f}_rate"]) for f in FAILURES]
        cells.append("-" if tr is None or not math.isfinite(tr) else f"{tr:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sign_test_table(tests: Sequence[Mapping]) -> str:
    """A markdown table of paired sign tests (`SuiteResult.sign_tests()`)."""
    lines = ["| suite | A | B | A only | B only | p (two-sided sign test) |", "|---|---|---|--:|--:|--:|"]
    for t in tests:
        lines.append(f"| {t['suite']} | {t['a']} | {t['b']} | {t['a_only']} | {t['b_only']} | {t['p_value']:.3g} |")
    return "\n".join(lines)
