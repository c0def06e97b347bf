"""Workspaces: the rectangle, the disk obstacles, the start and the target.

A `Workspace` is a pytree of arrays with a leading batch axis `B`. Obstacles are
padded to a fixed `K` per batch with a boolean mask, so batches with different
obstacle counts share one compilation. Masked slots hold a finite far-away disk
so that no NaN can leak into gradients through the masked branch.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._checks import as_key, check_count, check_dtype, robot_keyword
from jaxnav._errors import JaxnavError

# Where masked obstacle slots live: far outside any workspace, radius 1.
PAD_CENTER = -1.0e4
PAD_RADIUS = 1.0


class Workspace(NamedTuple):
    """A batch of workspaces.

    Attributes:
        start: `[B, 2]` start position of the robot (the gripper for the arm).
        target: `[B, 2]` centre of the target disk.
        centers: `[B, K, 2]` obstacle centres.
        radii: `[B, K]` obstacle radii, positive.
        mask: `[B, K]` bool, True where the slot holds a real obstacle.
        size: `[B, 2]` workspace width and height; WS = [0, W] x [0, H].
    """

    start: jax.Array  # [B, 2]
    target: jax.Array  # [B, 2]
    centers: jax.Array  # [B, K, 2]
    radii: jax.Array  # [B, K]
    mask: jax.Array  # [B, K] bool
    size: jax.Array  # [B, 2]

    @property
    def batch_size(self) -> int:
        return self.start.shape[0]

    @property
    def max_obstacles(self) -> int:
        return self.radii.shape[1]

    def __getitem__(self, index) -> Workspace:
        """Index or slice the batch axis (keeps the batch axis for ints)."""
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1 if index != -1 else None)
        return Workspace(*(leaf[index] for leaf in self))


def _np(x, name: str, dtype=float) -> np.ndarray:
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise JaxnavError(f"{name}: cannot convert to an array of {dtype.__name__}: {e}") from None


def _first_bad(bad: np.ndarray) -> int:
    bad = np.asarray(bad).reshape(bad.shape[0], -1).any(axis=1)
    return int(np.argmax(bad))


def _check(bad: np.ndarray, message: str) -> None:
    """Raise naming the first batch index where `bad` holds."""
    bad = np.asarray(bad)
    if bad.any():
        i = _first_bad(bad)
        raise JaxnavError(
            f"{message} (first at batch index {i}, {int(bad.reshape(bad.shape[0], -1).any(1).sum())} in all)"
        )


def make_workspaces(
    start,
    target,
    centers,
    radii,
    mask=None,
    size=(30.0, 25.0),
    *,
    robot_radius: float = 0.0,
    target_radius: float = 0.0,
    dtype=None,
) -> Workspace:
    """Builds a validated batch of workspaces from arrays.

    Args:
        start: `[B, 2]` (or `[2]`) start positions.
        target: `[B, 2]` (or `[2]`) target centres.
        centers: `[B, K, 2]` (or `[K, 2]`) obstacle centres; `K` may be 0.
        radii: `[B, K]` (or `[K]`) obstacle radii.
        mask: `[B, K]` bool, True for real obstacles; default all True.
        size: `(W, H)` or `[B, 2]` workspace sizes.
        robot_radius: protective radius `rt` used to inflate obstacles in the checks.
        target_radius: target radius `rT`; the start must lie outside the target disk.
        dtype: float32 or float64 (`jaxnav._checks.SUPPORTED_DTYPES`); default the JAX
            default float (float32, or float64 under x64).

    Returns:
        A `Workspace` whose masked slots are padded with a harmless far-away disk.

    Raises:
        JaxnavError: naming the field and the first offending batch index, for
            non-finite numbers, non-positive radii or sizes, shape mismatches, a
            start or target outside WS, inside an inflated obstacle, a start
            already inside the target, or an unsupported dtype.
    """
    start = _np(start, "start")
    target = _np(target, "target")
    centers = _np(centers, "centers")
    radii = _np(radii, "radii")
    if start.ndim == 1:  # one workspace given without the batch axis
        start, target = start[None], target[None]
        centers, radii = centers[None], radii[None]
        mask = None if mask is None else np.asarray(mask)[None]
    if start.ndim != 2 or start.shape[1] != 2:
        raise JaxnavError(f"start: expected shape [B, 2], got {list(start.shape)}")
    b = start.shape[0]
    if b == 0:
        raise JaxnavError("start: the batch is empty (B = 0)")
    if target.shape != (b, 2):
        raise JaxnavError(f"target: expected shape [{b}, 2] like start, got {list(target.shape)}")
    if centers.ndim == 2 and centers.shape == (b, 0):
        centers = centers.reshape(b, 0, 2)
    if centers.ndim != 3 or centers.shape[0] != b or centers.shape[2] != 2:
        raise JaxnavError(f"centers: expected shape [{b}, K, 2], got {list(centers.shape)}")
    k = centers.shape[1]
    if radii.shape != (b, k):
        raise JaxnavError(f"radii: expected shape [{b}, {k}] to match centers, got {list(radii.shape)}")
    if mask is None:
        mask = np.ones((b, k), bool)
    else:
        mask = np.asarray(mask)
        if mask.shape != (b, k):
            raise JaxnavError(f"mask: expected shape [{b}, {k}] to match radii, got {list(mask.shape)}")
        if mask.dtype != bool:
            if not np.isin(mask, (0, 1)).all():
                raise JaxnavError("mask: must be boolean (or 0/1)")
            mask = mask.astype(bool)
    size = _np(size, "size")
    if size.shape == (2,):
        size = np.broadcast_to(size, (b, 2))
    if size.shape != (b, 2):
        raise JaxnavError(f"size: expected (W, H) or shape [{b}, 2], got {list(size.shape)}")

    for name, arr in (("start", start), ("target", target), ("size", size)):
        _check(~np.isfinite(arr), f"{name}: non-finite value")
    _check(~np.isfinite(centers) & mask[..., None], "centers: non-finite value")
    _check(~np.isfinite(radii) & mask, "radii: non-finite value")
    _check(size <= 0, "size: width and height must be positive")
    _check((radii <= 0) & mask, "radii: obstacle radii must be positive")
    if not (np.isfinite(robot_radius) and robot_radius >= 0):
        raise JaxnavError(f"robot_radius: must be finite and >= 0, got {robot_radius}")
    if not (np.isfinite(target_radius) and target_radius >= 0):
        raise JaxnavError(f"target_radius: must be finite and >= 0, got {target_radius}")

    # Pad before the geometric checks so masked slots never count.
    centers = np.where(mask[..., None], centers, PAD_CENTER)
    radii = np.where(mask, radii, PAD_RADIUS)
    ws_np = (start, target, centers, radii, mask, size)
    validate_geometry(ws_np, robot_radius=robot_radius, target_radius=target_radius)

    # K = 0 would make every argmin empty; one masked slot keeps shapes non-degenerate.
    if k == 0:
        centers = np.full((b, 1, 2), PAD_CENTER)
        radii = np.full((b, 1), PAD_RADIUS)
        mask = np.zeros((b, 1), bool)

    dtype = check_dtype(dtype or jnp.zeros(()).dtype)
    return Workspace(
        start=jnp.asarray(start, dtype),
        target=jnp.asarray(target, dtype),
        centers=jnp.asarray(centers, dtype),
        radii=jnp.asarray(radii, dtype),
        mask=jnp.asarray(mask, bool),
        size=jnp.asarray(size, dtype),
    )


def validate_geometry(ws, *, robot_radius: float, target_radius: float) -> None:
    """Host-side geometric checks of a (padded) workspace batch.

    Args:
        ws: a `Workspace` or the tuple of its six arrays, concrete (not traced).
        robot_radius: `rt`; obstacles are inflated by it and the robot disk must fit in WS.
        target_radius: `rT`; the start must lie outside the target disk.

    Raises:
        JaxnavError: on the first violated condition, naming the batch index.
    """
    start, target, centers, radii, mask, size = (np.asarray(a) for a in ws)
    mask = mask.astype(bool)
    rt = float(robot_radius)
    # Inside an inflated disk: squared distance below the squared reach (no square roots,
    # so the check costs a small part of a rollout); a reach <= 0 contains no point.
    reach = radii + np.asarray(rt, radii.dtype)
    reach2 = np.where(reach > 0, reach * reach, -1)
    cx, cy = centers[..., 0], centers[..., 1]
    for name, p in (("start", start), ("target", target)):
        outside = (p < 0) | (p > size)
        _check(outside, f"{name}: outside the workspace [0, W] x [0, H]")
        dx, dy = cx - p[:, 0:1], cy - p[:, 1:2]
        _check((dx * dx + dy * dy < reach2) & mask, f"{name}: inside an obstacle inflated by the robot radius {rt:g}")
    _check(
        (start - rt < 0) | (start + rt > size),
        f"start: the robot disk of radius {rt:g} does not fit inside the workspace",
    )
    d0 = np.linalg.norm(target - start, axis=-1)
    _check(d0 <= target_radius, f"start: already inside the target disk of radius {target_radius:g}")


@dataclasses.dataclass(frozen=True)
class WorkspaceConfig:
    """How `sample_workspaces` draws random workspaces.

    The sizes, radii, gaps, clearances and distances are traced values of the compiled
    draw: configs that differ only in them share one compilation. `n_obstacles`,
    `candidates`, `non_overlapping` and whether `target_max_clearance` is set shape the
    program, and each new combination compiles a draw of its own.

    Attributes:
        n_obstacles: `(min, max)` obstacle count, drawn uniformly per workspace.
        radius_range: `(min, max)` obstacle radius, drawn uniformly.
        size: `(W, H)` of the workspace.
        non_overlapping: if True, obstacle disks keep `obstacle_gap` between them.
        obstacle_gap: minimum surface-to-surface gap between obstacles when non-overlapping.
        robot_radius: `rt`, used for the clearance of start and target.
        target_radius: `rT`; the whole target disk keeps `clearance` from inflated obstacles.
        clearance: minimum clearance of start and target from every inflated obstacle.
        margin: minimum distance of start and target from the workspace boundary
            (at least `robot_radius` is always kept for the start).
        min_start_target: minimum start-target distance.
        candidates: candidate draws per placement; more makes dense requests succeed.
        max_rounds: how often failed workspaces are redrawn before giving up.
        target_max_clearance: if set, the target disk keeps at most this clearance
            from the nearest inflated obstacle (the same quantity that `clearance`
            bounds from below), so every target lies near an obstacle; needs at
            least one obstacle per workspace. None (default) sets no upper bound.
    """

    n_obstacles: tuple[int, int] = (8, 8)
    radius_range: tuple[float, float] = (1.0, 2.5)
    size: tuple[float, float] = (30.0, 25.0)
    non_overlapping: bool = True
    obstacle_gap: float = 0.5
    robot_radius: float = 0.25
    target_radius: float = 1.0
    clearance: float = 0.5
    margin: float = 1.0
    min_start_target: float = 10.0
    candidates: int = 32
    max_rounds: int = 8
    target_max_clearance: float | None = None

    def check(self) -> None:
        """Rejects requests that are malformed or cannot be satisfied."""
        if isinstance(self.n_obstacles, (str, bytes)) or len(tuple(self.n_obstacles)) != 2:
            raise JaxnavError(f"n_obstacles: need a (min, max) pair of integers, got {self.n_obstacles!r}")
        kmin, kmax = (check_count(k, "n_obstacles", 0) for k in self.n_obstacles)
        rmin, rmax = self.radius_range
        w, h = self.size
        nums = (rmin, rmax, w, h, self.obstacle_gap, self.robot_radius, self.target_radius)
        nums += (self.clearance, self.margin, self.min_start_target)
        if not all(math.isfinite(float(v)) for v in nums):
            raise JaxnavError("WorkspaceConfig: every number must be finite")
        if int(kmin) != kmin or int(kmax) != kmax or not 0 <= kmin <= kmax:
            raise JaxnavError(f"n_obstacles: need integers 0 <= min <= max, got {self.n_obstacles}")
        if not 0 < rmin <= rmax:
            raise JaxnavError(f"radius_range: need 0 < min <= max, got {self.radius_range}")
        if w <= 0 or h <= 0:
            raise JaxnavError(f"size: width and height must be positive, got {self.size}")
        for name in ("obstacle_gap", "robot_radius", "target_radius", "clearance", "margin", "min_start_target"):
            if getattr(self, name) < 0:
                raise JaxnavError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("candidates", "max_rounds"):
            check_count(getattr(self, name), name)
        if self.target_max_clearance is not None:
            tmc = float(self.target_max_clearance)
            if not math.isfinite(tmc) or tmc < self.clearance:
                raise JaxnavError(
                    f"target_max_clearance: need a finite number >= clearance {self.clearance:g}, "
                    f"got {self.target_max_clearance}"
                )
            if kmin < 1:
                raise JaxnavError(
                    "target_max_clearance: needs at least one obstacle per workspace (n_obstacles min >= 1)"
                )
        lo = max(self.margin, self.robot_radius, self.target_radius)
        if 2 * lo >= min(w, h):
            which = max(("margin", "robot_radius", "target_radius"), key=lambda k: getattr(self, k))
            raise JaxnavError(f"{which} {lo:g}: leaves no room for start or target in a {w:g} x {h:g} workspace")
        span = math.hypot(w - 2 * lo, h - 2 * lo)
        if self.min_start_target >= span:
            raise JaxnavError(
                f"min_start_target {self.min_start_target:g}: no two points of the usable "
                f"region are that far apart (longest distance {span:.3g})"
            )
        # Non-overlapping disks cannot cover more than ~ pi/(2 sqrt 3) of the plane.
        if self.non_overlapping and kmax > 0:
            eff = rmin + self.obstacle_gap / 2
            area = (w + 2 * eff) * (h + 2 * eff)
            if kmin * math.pi * eff**2 > 0.9069 * area:
                raise JaxnavError(
                    f"n_obstacles: {kmin} non-overlapping disks of radius >= {rmin:g} "
                    f"do not fit in a {w:g} x {h:g} workspace"
                )


def _first_true(ok: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Index of the first True along the last axis, and whether there is one."""
    # The barrier keeps XLA from spending seconds constant-folding a search over an all-True mask.
    ok = jax.lax.optimization_barrier(ok)
    return jnp.argmax(ok, axis=-1), ok.any(axis=-1)


def _pick(x: jax.Array, idx: jax.Array) -> jax.Array:
    """x: [n, C, ...], idx: [n] -> [n, ...]."""
    return jnp.take_along_axis(x, idx.reshape((-1,) + (1,) * (x.ndim - 1)), axis=1)[:, 0]


class _RoundShape(NamedTuple):
    """The static part of a draw: what changes the program, not only its numbers."""

    n_obstacles: tuple[int, int]
    candidates: int
    non_overlapping: bool
    target_near: bool  # `target_max_clearance` is set
    arm: bool


def _round_args(c: WorkspaceConfig, arm: tuple | None) -> tuple[_RoundShape, dict]:
    """`(shape, values)` of `_sample_round` for config `c` and `arm = (r1, r_max, base_x, base_y)` or None.

    The values are float32 scalars, traced, so configs that differ only in sizes, radii,
    gaps and clearances share one compilation. Sums of settings are formed here in
    Python floats and rounded to float32 once, so each value is the nearest float32 to
    the exact one.
    """
    lo = max(c.margin, c.robot_radius, c.target_radius)
    v = dict(
        size=(c.size[0], c.size[1]),
        r_lo=c.radius_range[0],
        r_hi=c.radius_range[1],
        gap=c.obstacle_gap,
        lo=lo,
        robot_radius=c.robot_radius,
        target_radius=c.target_radius,
        clearance=c.clearance,
        far=max(c.min_start_target, c.target_radius * 1.0001),
        target_max_clearance=0.0 if c.target_max_clearance is None else c.target_max_clearance,
    )
    if arm is not None:
        r1, r_max, bx, by = arm
        v.update(r1=r1, rim=r1 + r_max - c.margin, base=(bx, by))
    values = {k: np.asarray(x, np.float32) for k, x in v.items()}
    shape = _RoundShape(
        tuple(c.n_obstacles), c.candidates, bool(c.non_overlapping), c.target_max_clearance is not None, arm is not None
    )
    return shape, values


def _sample_round(key: jax.Array, n: int, shape: _RoundShape, v: dict):
    """One vectorised draw of `n` workspaces; returns arrays and a per-workspace ok flag.

    `shape` and `v` are `_round_args(config, arm)`; with `shape.arm`, start and target
    keep to the arm's reach and obstacles keep off its singularity disk.
    """
    kmin, kmax = shape.n_obstacles
    kk = max(kmax, 1)
    # Drawn and tested in float32 and int32 whatever the default types, so the same key gives the
    # same workspaces with and without x64.
    f32 = jnp.float32
    wh = jnp.asarray(v["size"], f32)
    cand = shape.candidates
    k_num, k_obs, k_start, k_target = jax.random.split(key, 4)
    num = jax.random.randint(k_num, (n,), kmin, kmax + 1, dtype=jnp.int32)
    mask = jnp.arange(kk)[None, :] < num[:, None]  # [n, K]

    def place(carry, inp):
        centers, radii = carry  # [n, K, 2], [n, K]
        slot, key = inp
        kc, kr = jax.random.split(key)
        cc = jax.random.uniform(kc, (n, cand, 2), f32) * wh  # [n, C, 2]
        rc = jax.random.uniform(kr, (n, cand), f32, minval=v["r_lo"], maxval=v["r_hi"])
        if shape.non_overlapping:
            gap = jnp.linalg.norm(cc[:, :, None] - centers[:, None], axis=-1) - rc[:, :, None] - radii[:, None]
            placed = (jnp.arange(kk) < slot)[None, None, :] & mask[:, None, :]
            ok = jnp.all((gap >= v["gap"]) | ~placed, axis=-1)  # [n, C]
        else:
            ok = jnp.ones((n, cand), bool)
        if shape.arm:
            off_base = jnp.linalg.norm(cc - v["base"], axis=-1) - rc - v["r1"] >= v["gap"]
            ok = ok & off_base
        idx, found = _first_true(ok)
        centers = centers.at[:, slot].set(_pick(cc, idx))
        radii = radii.at[:, slot].set(_pick(rc, idx))
        return (centers, radii), found | ~mask[:, slot]

    init = (jnp.full((n, kk, 2), PAD_CENTER, f32), jnp.full((n, kk), PAD_RADIUS, f32))
    if kmax == 0:  # nothing to place (and XLA would spend seconds constant-folding the empty search)
        (centers, radii), slot_ok = init, jnp.ones((kk, n), bool)
    else:
        (centers, radii), slot_ok = jax.lax.scan(place, init, (jnp.arange(kk), jax.random.split(k_obs, kk)))
    centers = jnp.where(mask[..., None], centers, PAD_CENTER)
    radii = jnp.where(mask, radii, PAD_RADIUS)

    lo = v["lo"]
    span = wh - 2 * lo

    def clear_of_obstacles(p, extra):  # p: [n, C, 2]
        dist = jnp.linalg.norm(p[:, :, None] - centers[:, None], axis=-1)
        clear = dist - radii[:, None] - v["robot_radius"]
        if extra is not None:
            clear = clear - extra
        return jnp.all((clear >= v["clearance"]) | ~mask[:, None], axis=-1)

    def reachable(p, extra):  # inside the arm's annulus, clear of its singularity disk
        if not shape.arm:
            return jnp.ones(p.shape[:2], bool)
        rho = jnp.linalg.norm(p - v["base"], axis=-1)
        inner = rho - v["r1"] - v["robot_radius"]
        if extra is not None:
            inner = inner - extra
        return (inner >= v["clearance"]) & (rho <= v["rim"])

    ps = lo + jax.random.uniform(k_start, (n, cand, 2), f32) * span
    i_s, ok_s = _first_true(clear_of_obstacles(ps, None) & reachable(ps, None))
    start = _pick(ps, i_s)
    pt = lo + jax.random.uniform(k_target, (n, cand, 2), f32) * span
    far = jnp.linalg.norm(pt - start[:, None], axis=-1) >= v["far"]
    tr = v["target_radius"]
    ok_pt = clear_of_obstacles(pt, tr) & far & reachable(pt, tr)
    if shape.target_near:
        dist = jnp.linalg.norm(pt[:, :, None] - centers[:, None], axis=-1)
        clear = dist - radii[:, None] - v["robot_radius"] - tr
        ok_pt = ok_pt & jnp.any((clear <= v["target_max_clearance"]) & mask[:, None], axis=-1)
    i_t, ok_t = _first_true(ok_pt)
    target = _pick(pt, i_t)
    ok = slot_ok.all(axis=0) & ok_s & ok_t
    return (start, target, centers, radii, mask), ok


_sample_round_jit = jax.jit(_sample_round, static_argnums=(1, 2))

# Workspaces are drawn in blocks of this many, block `j` from `fold_in(key, j)`: one
# compilation serves every `n`, and `sample_workspaces(key, n)` is a prefix of any larger draw.
SAMPLE_BLOCK = 4096


@jax.jit
def _merge_round(arrays: tuple, ok, redo: tuple, ok_r):
    """The rows that failed so far and fit in this round, taken from it; returns `(arrays, ok)`."""
    take = ~ok & ok_r
    arrays = tuple(jnp.where(take.reshape((-1,) + (1,) * (a.ndim - 1)), b, a) for a, b in zip(arrays, redo))
    return arrays, ok | ok_r


@partial(jax.jit, static_argnames=("take", "size", "dtype"))
def _finish_block(arrays: tuple, *, take: int, size: tuple, dtype) -> Workspace:
    """The first `take` rows of a drawn block, as a `Workspace` in `dtype`, in one program."""
    start, target, centers, radii, mask = (a[:take] for a in arrays)
    cast = (x.astype(dtype) for x in (start, target, centers, radii))
    return Workspace(*cast, mask, jnp.broadcast_to(jnp.asarray(size, dtype), (take, 2)))


def _sample_block(key: jax.Array, shape: _RoundShape, values: dict, max_rounds: int) -> tuple:
    arrays, ok = _sample_round_jit(jax.random.fold_in(key, 0), SAMPLE_BLOCK, shape, values)
    for r in range(1, max_rounds):
        if bool(np.all(np.asarray(ok))):
            break
        redo, ok_r = _sample_round_jit(jax.random.fold_in(key, r), SAMPLE_BLOCK, shape, values)
        arrays, ok = _merge_round(arrays, ok, redo, ok_r)
    return arrays, np.asarray(ok)


def sample_workspaces(
    key: jax.Array, n: int, config: WorkspaceConfig | None = None, *, robot=None, arm=None
) -> Workspace:
    """Draws `n` random workspaces, vectorised in JAX.

    Obstacles are placed slot by slot, each from `config.candidates` uniform draws
    (the first that keeps the gap wins); start and target likewise. Workspaces for
    which no candidate fitted are redrawn with fresh keys, at most
    `config.max_rounds` times. The draw is made in blocks of `SAMPLE_BLOCK`
    workspaces, so the result depends only on `key` and `config`, and the first
    `n` workspaces of a larger draw with the same key are the same.

    Args:
        key: a `jax.random.key` (or an int seed).
        n: number of workspaces, >= 1.
        config: a `WorkspaceConfig`; default 8 obstacles in 30 x 25.
        robot: a `jaxnav.Robot` (None: the point mass). Where its `reach()` is an
            annulus (the `RPArm`'s `r1 < |x - base| < r1 + r_max`), start and target
            are drawn inside it (keeping `clearance` from the singularity disk
            inflated by the robot radius and `margin` from the outer rim), and
            obstacles keep `obstacle_gap` from the singularity disk.
        arm: deprecated name of `robot` (a `DeprecationWarning`).

    Returns:
        A `Workspace` with `B = n` and `K = max(config.n_obstacles[1], 1)`, in the
        default float. The draw itself is made in float32, so a key gives the same
        workspaces with and without x64 (under x64, their float64 copies).

    Raises:
        JaxnavError: if the request is malformed or some workspaces still could not
            be drawn after `max_rounds` rounds (too dense a request).
    """
    c = WorkspaceConfig() if config is None else config
    if not isinstance(c, WorkspaceConfig):
        raise JaxnavError(f"sample_workspaces: config must be a WorkspaceConfig, got {type(c).__name__}")
    key = as_key(key)
    n = check_count(n, "n")
    c.check()
    robot = robot_keyword(robot, arm, "sample_workspaces")
    blocks = list(_workspace_blocks(key, n, c, robot))
    if len(blocks) == 1:
        return blocks[0]
    return Workspace(*(jnp.concatenate(leaves) for leaves in zip(*blocks)))


def _workspace_blocks(key: jax.Array, n: int, c: WorkspaceConfig, robot):
    """The blocks of `sample_workspaces(key, n, c, robot=robot)`, one `Workspace` of at most
    `SAMPLE_BLOCK` rows at a time; raises on the first block with an undrawable workspace."""
    reach = None if robot is None else robot.reach()
    arm_t = None if reach is None else (reach.r1, reach.r_max, reach.base[0], reach.base[1])
    dtype = jnp.zeros(()).dtype
    shape, values = _round_args(c, arm_t)
    for j in range(-(-n // SAMPLE_BLOCK)):
        arrays, ok = _sample_block(jax.random.fold_in(key, j), shape, values, c.max_rounds)
        take = min(SAMPLE_BLOCK, n - j * SAMPLE_BLOCK)
        n_bad = int((~ok[:take]).sum())
        if n_bad:
            raise JaxnavError(
                f"sample_workspaces: {n_bad} workspaces could not be drawn after "
                f"{c.max_rounds} rounds of {c.candidates} candidates; the request is too dense "
                f"(fewer or smaller obstacles, a smaller gap or clearance, or a shorter min_start_target"
                + (", or targets and starts that fit the arm's reach" if reach is not None else "")
                + ")"
            )
        yield _finish_block(arrays, take=take, size=c.size, dtype=dtype)


def iter_workspaces(key: jax.Array, n: int, config: WorkspaceConfig | None = None, *, shares: int = 1, robot=None):
    """The workspaces of `sample_shares(key, n, config, shares=shares, robot=robot)`, block by block.

    Each block is drawn only when the iteration reaches it, so a caller that keeps
    what it needs of each block (a file on disk, a running maximum) draws any `n`
    in the memory of one block. Concatenated, the blocks are bit for bit the
    batch `sample_shares` returns (with `shares=1`, `sample_workspaces`).

    Args:
        key: a `jax.random.key` (or an int seed).
        n: number of workspaces, >= 1.
        config: a `WorkspaceConfig`, as for `sample_workspaces`.
        shares: draw the `n` workspaces as `shares` equal parts, part `p` from
            `fold_in(key, p)` (`shares` must divide `n`).
        robot: a `jaxnav.Robot`, as for `sample_workspaces`.

    Yields:
        `Workspace` blocks of at most `SAMPLE_BLOCK` rows, in order.

    Raises:
        JaxnavError: for a malformed request (before the first block), or when a
            block holds a workspace that could not be drawn (as `sample_workspaces`).
    """
    c = WorkspaceConfig() if config is None else config
    if not isinstance(c, WorkspaceConfig):
        raise JaxnavError(f"iter_workspaces: config must be a WorkspaceConfig, got {type(c).__name__}")
    key = as_key(key)
    n = check_count(n, "n")
    c.check()
    shares = check_count(shares, "shares")
    if n % shares:
        raise JaxnavError(f"shares: {shares} must be >= 1 and divide n = {n}")

    def blocks():
        if shares == 1:
            yield from _workspace_blocks(key, n, c, robot)
            return
        for p in range(shares):
            yield from _workspace_blocks(jax.random.fold_in(key, p), n // shares, c, robot)

    return blocks()


def validate_arm_params(r1, r_max, base) -> None:
    """Rejects a non-positive or non-finite `r1` or `r_max`, or a malformed base."""
    for name, value in (("r1", r1), ("r_max", r_max)):
        try:
            v = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise JaxnavError(f"{name}: the arm's {name} must be a number, got {value!r}") from None
        if v.shape != () or not np.isfinite(v) or v <= 0:
            raise JaxnavError(f"{name}: the arm's {name} must be finite and positive, got {value!r}")
    try:
        b = np.asarray(base, dtype=float)
    except (TypeError, ValueError):
        b = np.zeros(0)
    if b.shape != (2,) or not np.all(np.isfinite(b)):
        raise JaxnavError(f"base: need a finite (x, y), got {base!r}")


def validate_arm(ws, *, r1, r_max, base, robot_radius: float) -> None:
    """Host-side checks of an RP arm against a workspace batch.

    The gripper reaches the annulus `r1 <= |x - base| <= r1 + r_max`. The start must
    keep the robot radius clear of the singularity disk of radius `r1`.

    Raises:
        JaxnavError: for a non-positive or non-finite `r1` or `r_max`, a start inside
            the (inflated) singularity disk or out of reach, or a target out of reach.
    """
    validate_arm_params(r1, r_max, base)
    b = np.asarray(base, dtype=float)
    r1, r_max = float(r1), float(r_max)
    rho_s = np.linalg.norm(np.asarray(ws.start) - b, axis=-1)
    rho_t = np.linalg.norm(np.asarray(ws.target) - b, axis=-1)
    _check(
        (rho_s - r1 - robot_radius < 0)[:, None],
        f"start: inside the arm's singularity disk (radius r1 = {r1:g}, inflated by {robot_radius:g})",
    )
    _check((rho_s > r1 + r_max)[:, None], f"start: out of the arm's reach (r1 + r_max = {r1 + r_max:g})")
    _check(
        ((rho_t < r1) | (rho_t > r1 + r_max))[:, None],
        f"target: out of the arm's reach, the annulus {r1:g} <= |target - base| <= {r1 + r_max:g}",
    )


def pad_obstacles(ws: Workspace, k: int) -> Workspace:
    """The same workspaces with `k >= K` obstacle slots (new slots masked off).

    Batches padded to a common `K` share one compilation, so sweeps over the
    obstacle count compile once.
    """
    b, k0 = ws.radii.shape
    if k < k0:
        raise JaxnavError(f"pad_obstacles: cannot pad {k0} obstacle slots down to {k}")
    if k == k0:
        return ws
    extra = k - k0
    dtype = ws.radii.dtype
    return ws._replace(
        centers=jnp.concatenate([ws.centers, jnp.full((b, extra, 2), PAD_CENTER, dtype)], axis=1),
        radii=jnp.concatenate([ws.radii, jnp.full((b, extra), PAD_RADIUS, dtype)], axis=1),
        mask=jnp.concatenate([ws.mask, jnp.zeros((b, extra), bool)], axis=1),
    )


def sample_shares(
    key: jax.Array, n: int, config: WorkspaceConfig | None = None, *, shares: int = 1, robot=None, arm=None
):
    """`n` workspaces drawn as `shares` equal parts, part `p` from `fold_in(key, p)`.

    This is how each process of a multi-host run draws its own part
    (`sample_workspaces(fold_in(key, process_index), n // shares)`); drawing all
    parts in one process gives the same episodes. `shares=1` is plain
    `sample_workspaces(key, n)`. `robot` as for `sample_workspaces` (`arm`: its
    deprecated name).
    """
    robot = robot_keyword(robot, arm, "sample_shares")
    if shares == 1:
        return sample_workspaces(key, n, config, robot=robot)
    if shares < 1 or n % shares:
        raise JaxnavError(f"shares: {shares} must be >= 1 and divide n = {n}")
    parts = [sample_workspaces(jax.random.fold_in(key, p), n // shares, config, robot=robot) for p in range(shares)]
    return Workspace(*(jnp.concatenate(leaves) for leaves in zip(*parts)))
