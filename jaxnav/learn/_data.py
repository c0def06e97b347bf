"""Teacher demonstrations: the labelled samples that ANN1 and ANN2 learn from.

The paper drives the robot by hand in ten random workspaces and records, at every
step, the inputs `(R, phi, theta)` and the turn it applied ("Training the
Network", Fig. 6). Here the rule-based `TeacherController` plays the person: for
every step of a teacher rollout a sample keeps

- the paper's inputs `R, phi, theta`, the relative encoding `sin delta, cos delta`
  (`delta = theta - phi`; `R` is shared) and the target distance `d`,
- ANN1's label `direction` in {-1, 0, +1} (`TeacherController.direction`),
- ANN2's label `magnitude = |eps| / eps_max` in [0, 1] (`TeacherController.magnitude`),
- the workspace index `episode` and the step index `step`.

Recording is pure JAX: `jaxnav.rollout` (vmap over workspaces, scan over steps)
with the position kept at every `stride`-th step, the features of every kept
position in one vmapped `observe`, then a reshape to samples; steps at or after
the episode's end (target reached, collision, leaving the workspace) are dropped.
Long batches are processed in chunks of fixed size (one compilation).

Class balance: with the velocity law of eq. (2) the robot crawls towards the
target (convergence is hyperbolic), and most steps are spent far from any
obstacle: typically over 90 % of raw samples need no turn. Left alone, a network
can score high accuracy by never turning. `balance` keeps every turning sample
and a fixed share (`no_turn_share`, default 0.5) of no-turn samples, drawn
uniformly from the recorded no-turn samples so that the no-turn inputs keep
their natural distribution. Subsampling rather than weighting keeps the file
small and the loss an ordinary mean, and it drops mostly redundant near-target
crawling steps; the decision boundary sits where a person would put it because
the no-turn samples next to the obstacles (moving away, or just outside `d_max`)
are kept in proportion.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav.learn._mlp import FEATURE_NAMES, check_encoding
from jaxnav.learn._netfile import load_npz, save_npz
from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._controllers import TeacherController
from jaxnav.sim._integrate import rollout
from jaxnav.sim._observe import observe
from jaxnav.sim._workspace import Workspace, WorkspaceConfig, sample_workspaces

DATASET_KIND = "jaxnav-dataset"
DATASET_FORMAT = 1
PAPER_N_WORKSPACES = 10  # "Ten sets of data are obtained" (paper, "Training the Network")


class Dataset(NamedTuple):
    """Labelled samples, every field a NumPy array of shape `[N]`.

    Attributes:
        R: clearance to the nearest inflated obstacle.
        phi: direction to the nearest obstacle centre, `(-pi, pi]`.
        theta: direction to the target, `(-pi, pi]`.
        sin_delta, cos_delta: `sin` and `cos` of `theta - phi`.
        d: distance to the target centre (NaN when a dataset file does not hold it).
        direction: ANN1's label in {-1, 0, +1} (float32).
        magnitude: ANN2's label `|eps| / eps_max` in [0, 1].
        episode: index of the workspace (int32); splits by episode avoid leaks.
        step: step index within the episode (int32).
    """

    R: np.ndarray
    phi: np.ndarray
    theta: np.ndarray
    sin_delta: np.ndarray
    cos_delta: np.ndarray
    d: np.ndarray
    direction: np.ndarray
    magnitude: np.ndarray
    episode: np.ndarray
    step: np.ndarray

    @property
    def n(self) -> int:
        return int(self.R.shape[0])

    def inputs(self, encoding: str = "paper") -> np.ndarray:
        """`[N, F]` float32 network inputs in the given encoding (`F` its feature count)."""
        names = FEATURE_NAMES[check_encoding(encoding)]
        if "d" in names and not np.all(np.isfinite(self.d)):
            raise JaxnavError(f"encoding {encoding!r} needs the target distance d, which this dataset lacks")
        return np.stack([np.asarray(getattr(self, k), np.float32) for k in names], axis=-1)

    def take(self, index) -> Dataset:
        """The samples at `index` (an integer array or a boolean mask)."""
        return Dataset(*(np.asarray(a)[index] for a in self))

    def class_counts(self) -> dict:
        """Samples per direction label."""
        d = np.asarray(self.direction)
        return {"right": int(np.sum(d < 0)), "none": int(np.sum(d == 0)), "left": int(np.sum(d > 0))}


# The float columns: features and labels (what `features_at` returns).
LABELLED_FIELDS = Dataset._fields[:8]


def empty_dataset() -> Dataset:
    f, i = np.zeros(0, np.float32), np.zeros(0, np.int32)
    return Dataset(f, f, f, f, f, f, f, f, i, i)


def concat(datasets) -> Dataset:
    """Concatenates datasets sample-wise."""
    datasets = list(datasets)
    if not datasets:
        return empty_dataset()
    return Dataset(*(np.concatenate(parts) for parts in zip(*datasets)))


def features_at(pos, ws1, cfg: SimConfig, teacher: TeacherController):
    """Features and teacher labels of one position in one workspace (no batch axis)."""
    start, target, centers, radii, mask, size = ws1
    obs = observe(pos, target, centers, radii, mask, cfg.robot_radius, cfg.d_max, size=size if cfg.walls else None)
    return dict(
        R=obs.R,
        phi=obs.phi,
        theta=obs.theta,
        sin_delta=obs.sin_delta,
        cos_delta=obs.cos_delta,
        d=obs.d,
        direction=teacher.direction(obs),
        magnitude=teacher.magnitude(obs),
    )


@jax.jit
def _label_positions(positions, ws: tuple, cfg: SimConfig, teacher: TeacherController):
    """positions: [B, S, 2] -> dict of [B, S] features and labels."""

    def one(pos_s, ws1):
        return jax.vmap(lambda p: features_at(p, ws1, cfg, teacher))(pos_s)

    return jax.vmap(one)(positions, ws)


def record_rollouts(
    ws: Workspace,
    cfg: SimConfig,
    *,
    teacher: TeacherController | None = None,
    behaviour=None,
    stride: int = 1,
    episode_offset: int = 0,
) -> Dataset:
    """All samples of one batch of rollouts, before any balancing.

    Args:
        ws: the workspaces.
        cfg: simulation settings; `steps` sets the horizon, `save_every` is replaced by `stride`.
        teacher: gives the labels (default `TeacherController()`).
        behaviour: the controller that drives the robot (default the teacher).
            Passing a learned controller gives DAgger-style data: the states it
            visits, labelled by the teacher.
        stride: keep every `stride`-th step (must divide `cfg.steps`).
        episode_offset: added to the workspace index stored in `episode`.

    Returns:
        A `Dataset` of the steps before each episode ended, in episode order.
    """
    teacher = teacher or TeacherController()
    behaviour = teacher if behaviour is None else behaviour
    if cfg.steps % stride:
        raise JaxnavError(f"stride: {stride} does not divide steps={cfg.steps}")
    out = rollout(ws, behaviour, cfg.replace(save_every=int(stride)))
    feats = _label_positions(out.positions, tuple(ws), cfg, teacher)
    times = np.asarray(out.times)
    t_end = np.asarray(out.time)
    keep = times[None, :] < t_end[:, None] - 1e-6 * float(cfg.dt)  # [B, S]: before the end
    b, s = keep.shape
    episode = np.broadcast_to(np.arange(b, dtype=np.int32)[:, None] + episode_offset, (b, s))
    step = np.broadcast_to(np.arange(s, dtype=np.int32)[None, :] * int(stride), (b, s))
    cols = {k: np.asarray(v, np.float32)[keep] for k, v in feats.items()}
    return Dataset(**cols, episode=episode[keep].astype(np.int32), step=step[keep].astype(np.int32))


def balance(ds: Dataset, no_turn_share: float | None = 0.5, key: jax.Array | None = None) -> Dataset:
    """Keeps every turning sample and at most a `no_turn_share` of no-turn samples.

    Args:
        ds: the raw samples.
        no_turn_share: wanted share of no-turn samples in the result, in [0, 1);
            None keeps everything. If too few no-turn samples exist they are all kept.
        key: `jax.random.key` for the uniform choice (default key 0).

    Returns:
        The subset, in the original order.
    """
    if no_turn_share is None:
        return ds
    if not 0 <= no_turn_share < 1:
        raise JaxnavError(f"no_turn_share: need a share in [0, 1), got {no_turn_share}")
    turn = np.asarray(ds.direction) != 0
    n_turn = int(turn.sum())
    idx_none = np.flatnonzero(~turn)
    want = int(round(no_turn_share / (1 - no_turn_share) * n_turn))
    if want < idx_none.size:
        key = jax.random.key(0) if key is None else key
        seed = int(jax.random.randint(key, (), 0, 2**31 - 1))
        idx_none = np.random.default_rng(seed).choice(idx_none, size=want, replace=False)
    keep = np.zeros(ds.n, bool)
    keep[turn] = True
    keep[idx_none] = True
    return ds.take(keep)


def teacher_demonstrations(
    key: jax.Array,
    n_workspaces: int = PAPER_N_WORKSPACES,
    *,
    ws_config: WorkspaceConfig | None = None,
    cfg: SimConfig | None = None,
    horizon_factor: float | None = 1.5,
    stride: int = 1,
    no_turn_share: float | None = 0.5,
    teacher: TeacherController | None = None,
    behaviour=None,
    chunk: int | None = None,
    workspaces: Workspace | None = None,
) -> Dataset:
    """Demonstrations from teacher rollouts in random workspaces.

    The default, ten workspaces, mirrors the paper's ten recorded data sets; any
    larger number works (chunked, one compilation). A million raw samples take a
    few seconds on two CPU cores.

    Args:
        key: `jax.random.key` for the workspaces and the balancing.
        n_workspaces: how many random workspaces (episodes).
        ws_config: how to draw them (default `WorkspaceConfig()`).
        cfg: simulation settings (default `SimConfig()`); its `steps` is replaced by
            `horizon_steps(ws, cfg, horizon_factor, multiple=stride)`.
        horizon_factor: horizon as a multiple of the slowest obstacle-free `t*`;
            None keeps `cfg.steps` (a fixed shape: no recompilation between calls).
        stride: record every `stride`-th step.
        no_turn_share: share of no-turn samples kept by `balance` (None: all).
        teacher: the labelling controller (default `TeacherController()`).
        behaviour: the controller that drives the robot (default the teacher).
        chunk: workspaces per compiled rollout call, the last call padded to it
            (default `min(512, n_workspaces)`).
        workspaces: use these workspaces instead of drawing `n_workspaces`.

    Returns:
        A `Dataset`.
    """
    k_ws, k_bal = jax.random.split(key)
    if workspaces is None:
        if int(n_workspaces) < 1:
            raise JaxnavError(f"n_workspaces: need at least 1, got {n_workspaces}")
        workspaces = sample_workspaces(k_ws, int(n_workspaces), ws_config or WorkspaceConfig())
    cfg = cfg or SimConfig()
    stride = int(stride)
    if stride < 1:
        raise JaxnavError(f"stride: need >= 1, got {stride}")
    if horizon_factor is not None:
        cfg = cfg.replace(steps=horizon_steps(workspaces, cfg, horizon_factor, multiple=stride))
    cfg = cfg.replace(save_every=stride)
    b = workspaces.batch_size
    size = min(512, b) if chunk is None else int(chunk)
    if size < 1:
        raise JaxnavError(f"chunk: need >= 1, got {chunk}")
    parts = []
    for lo in range(0, b, size):
        hi = min(b, lo + size)
        idx = np.arange(lo, lo + size)
        idx = np.where(idx < hi, idx, lo)  # pad the last chunk with copies of its first episode
        part = record_rollouts(
            workspaces[idx], cfg, teacher=teacher, behaviour=behaviour, stride=stride, episode_offset=lo
        )
        parts.append(part.take(part.episode < hi))
    return balance(concat(parts), no_turn_share, k_bal)


paper_demonstrations = partial(teacher_demonstrations, n_workspaces=PAPER_N_WORKSPACES)
paper_demonstrations.__doc__ = (
    "The paper's preset: ten random workspaces (`teacher_demonstrations` with n_workspaces=10)."
)


def split(ds: Dataset, val_fraction: float = 0.2, key: jax.Array | None = None) -> tuple[Dataset, Dataset]:
    """Train / validation split by episode (whole workspaces go to one side).

    With a single episode the samples themselves are split at random.
    """
    if not 0 < val_fraction < 1:
        raise JaxnavError(f"val_fraction: need a share in (0, 1), got {val_fraction}")
    key = jax.random.key(1) if key is None else key
    rng = np.random.default_rng(int(jax.random.randint(key, (), 0, 2**31 - 1)))
    episodes = np.unique(ds.episode)
    if episodes.size >= 2:
        n_val = min(episodes.size - 1, max(1, int(round(val_fraction * episodes.size))))
        val_eps = rng.choice(episodes, size=n_val, replace=False)
        is_val = np.isin(ds.episode, val_eps)
    else:
        is_val = rng.random(ds.n) < val_fraction
    return ds.take(~is_val), ds.take(is_val)


def save_dataset(path, ds: Dataset, meta: dict | None = None) -> None:
    """Saves a dataset as `.npz` (atomically) with JSON metadata."""
    arrays = {k: np.asarray(v) for k, v in ds._asdict().items()}
    n = {a.shape for a in arrays.values()}
    if len(n) != 1 or len(next(iter(n))) != 1:
        raise JaxnavError(f"dataset: every field must be a 1-D array of the same length, got shapes {n}")
    info = dict(meta or {})
    save_npz(
        path,
        arrays,
        {"kind": DATASET_KIND, "format": DATASET_FORMAT, "n": ds.n, "classes": ds.class_counts(), "info": info},
    )


def load_dataset(path, *, with_meta: bool = False):
    """Loads a dataset saved by `save_dataset` (optionally with its metadata dict)."""
    arrays, meta = load_npz(path, kind=DATASET_KIND)
    if "d" not in arrays and "R" in arrays:  # a file without the target distance
        arrays = dict(arrays, d=np.full(np.shape(arrays["R"]), np.nan, np.float32))
    missing = [k for k in Dataset._fields if k not in arrays]
    if missing:
        raise JaxnavError(f"{path}: dataset lacks the fields {missing}")
    shapes = {tuple(arrays[k].shape) for k in Dataset._fields}
    if len(shapes) != 1 or len(next(iter(shapes))) != 1:
        raise JaxnavError(f"{path}: dataset fields have inconsistent shapes {sorted(shapes)}")
    ds = Dataset(**{k: arrays[k] for k in Dataset._fields})
    if not all(np.all(np.isfinite(getattr(ds, k))) for k in LABELLED_FIELDS if k != "d"):
        raise JaxnavError(f"{path}: dataset holds non-finite values")
    return (ds, meta) if with_meta else ds


def label_stats(ds: Dataset) -> dict:
    """Counts and shares of the direction classes, for reports."""
    c = ds.class_counts()
    n = max(ds.n, 1)
    return dict(n=ds.n, **c, turn_share=(c["left"] + c["right"]) / n)


def jnp_inputs(ds: Dataset, encoding: str = "paper") -> jax.Array:
    """`[N, 3]` inputs as a JAX array."""
    return jnp.asarray(ds.inputs(encoding))
