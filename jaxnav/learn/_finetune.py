"""Fine-tuning a controller by gradient descent through differentiable RK4 rollouts.

The training rollout is the simulator's own vector field and RK4 step, with the
hard statuses replaced by smooth terms so that gradients carry information:

- progress: the final distance to the target, `d(T) / d0`;
- time: the mean of `d(t) / d0` over the episode (reaching sooner lowers it);
- clearance: a softplus barrier `s * softplus((margin - c) / s)` on the clearance
  `c` to the nearest obstacle and to the walls, averaged over the episode
  (`barrier="mean"`) or taken once at the episode's smallest clearance
  (`barrier="min"`: only the closest approach counts, so a long benign pass
  along an obstacle weighs no more than a brief near-collision);
- anchor (optional): the squared difference between the tuned controller's turn
  angle and a reference controller's at the same state, averaged over the
  episode. With the starting controller as the reference it keeps the behaviour
  that already works; with the teacher it is on-policy imitation inside the
  differentiable rollout (the states are the tuned controller's own, as in
  DAgger), which corrects the imitation errors that compound along a trajectory.

An episode stops moving once it enters the target disk or its clearance goes
negative (what the evaluator calls REACHED and COLLIDED / OUT_OF_BOUNDS). A reached
episode then stops contributing; a failed one (with `hold_failures`, the default)
keeps paying the time and barrier cost of its last step for the rest of the
horizon, as a robot that stays where it hit would. Without that, ending an
episode early by a collision or an exit would save the time cost of the steps
left, a reward for failing.
Backpropagation is truncated to windows of `window` steps (the state is cut from
the graph at window starts) and each step is rematerialised in the backward
pass (`jax.checkpoint`), so memory does not grow with the horizon beyond the
scan's carries. Gradients are clipped by global norm before the optax update.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxnav._checks import check_count
from jaxnav._errors import JaxnavError
from jaxnav.runs._evaluate import evaluate, evaluate_arrays
from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._controllers import strong_leaves
from jaxnav.sim._integrate import episode_dynamics
from jaxnav.sim._metrics import Episodes, Summary, summarize
from jaxnav.sim._options import KernelOptions
from jaxnav.sim._robots import check_robot
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import SAMPLE_BLOCK, Workspace, WorkspaceConfig, sample_workspaces


@dataclasses.dataclass(frozen=True)
class FinetuneConfig:
    """Settings of `finetune`.

    Attributes:
        iterations: optimiser steps.
        batch: random workspaces per step (fresh ones every step).
        steps: RK4 steps of each training episode (the horizon is `steps * cfg.dt`).
        window: truncated-backpropagation window, in steps.
        lr: Adam learning rate.
        clip_norm: global gradient-norm clip.
        w_progress, w_time, w_clearance: weights of the progress, time and barrier terms.
        w_anchor: weight of the anchor term (`(eps - eps_ref)^2`, radians^2); 0 turns it off.
        margin: clearance below which the barrier acts, length.
        softness: the barrier's softplus width, length.
        barrier: "mean" (the barrier averaged over the steps) or "min" (the barrier of
            the smallest clearance of the episode, up to its end or failure).
        remat: rematerialise each step in the backward pass.
        hold_failures: a collided or departed episode keeps its last step's cost until
            the horizon (see the module docstring); False: it stops contributing.
    """

    iterations: int = 150
    batch: int = 128
    steps: int = 800
    window: int = 100
    lr: float = 3e-4
    clip_norm: float = 1.0
    w_progress: float = 1.0
    w_time: float = 0.5
    w_clearance: float = 4.0
    w_anchor: float = 0.0
    margin: float = 0.5
    softness: float = 0.1
    barrier: str = "mean"
    remat: bool = True
    hold_failures: bool = True

    def check(self) -> None:
        for name in ("iterations", "batch", "steps", "window"):
            check_count(getattr(self, name), name)
        for name in ("lr", "clip_norm", "softness"):
            if not float(getattr(self, name)) > 0:
                raise JaxnavError(f"{name}: must be positive, got {getattr(self, name)}")
        for name in ("w_progress", "w_time", "w_clearance", "w_anchor"):
            if not float(getattr(self, name)) >= 0:
                raise JaxnavError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.barrier not in ("mean", "min"):
            raise JaxnavError(f"barrier: 'mean' or 'min', got {self.barrier!r}")


# The loss is differentiated, so its rollout runs without the scalariser: under `grad`,
# `scalarized` computes the values from the split form and the derivative from the unsplit
# function, evaluating the controller twice; the split form pays only in forward kernels.
GRADIENT_OPTIONS = KernelOptions(scalarize=False)


def _barrier(c, margin, softness):
    return softness * jax.nn.softplus((margin - c) / softness)


def episode_loss(ws1, controller, cfg: SimConfig, fc: FinetuneConfig, robot=None, reference=None) -> jax.Array:
    """The smooth loss of one training episode (no batch axis).

    Args:
        ws1: one workspace's six arrays (start, target, centers, radii, mask, size).
        controller: the controller being tuned (a pytree).
        cfg: `SimConfig` (`dt`, `v0`, `d_max`, radii).
        fc: `FinetuneConfig` (its static ints set the horizon and window).
        robot: a `Robot`: None (point mass) or `RPArm`.
        reference: the controller of the anchor term (needed when `fc.w_anchor > 0`;
            not differentiated).

    Returns:
        A scalar: `w_progress * d(T)/d0 + w_time * mean d/d0 + w_clearance * mean barrier
        (+ w_anchor * mean (eps - eps_ref)^2)`; with `fc.barrier == "min"` the barrier
        term is `w_clearance * barrier(min_t c)` instead of the mean.
    """
    robot = check_robot(robot)
    dyn = episode_dynamics(ws1, controller, cfg, robot, GRADIENT_OPTIONS)
    anchored = fc.w_anchor > 0
    if anchored and reference is None:
        raise JaxnavError("episode_loss: w_anchor > 0 needs a reference controller")
    ref_field = None
    if anchored:
        ref_field = episode_dynamics(ws1, jax.lax.stop_gradient(reference), cfg, robot, GRADIENT_OPTIONS).field
    scene = dyn.scene
    dtype = scene.d0.dtype
    rT = jnp.asarray(cfg.target_radius, dtype)
    rt = scene.robot_radius
    (w, h) = scene.size[0], scene.size[1]

    by_min = fc.barrier == "min"

    def step(carry, i):
        z, k1, alive, d_last, held, cmin = carry
        # Truncated backpropagation: each window starts from a constant state. The
        # carried k1 = f(z; params) is recomputed there from the cut state, keeping
        # its dependence on the parameters. `i` is not batched, so under vmap this
        # stays a real conditional and costs one evaluation per window.
        cut = i % fc.window == 0
        z = jax.tree.map(lambda a: jnp.where(cut, jax.lax.stop_gradient(a), a), z)
        k1 = jax.lax.cond(cut, lambda: dyn.field(z)[0], lambda: k1)
        z1 = dyn.step(z, k1)
        k1n, aux = dyn.field(z1)
        px, py = aux.pos[0], aux.pos[1]
        wall = jnp.minimum(jnp.minimum(px - rt, py - rt), jnp.minimum(w - px - rt, h - py - rt))
        clear = jnp.minimum(aux.R, wall)
        ratio = aux.d * scene.inv_d0
        z = jax.tree.map(lambda a, b: jnp.where(alive, a, b), z1, z)
        k1 = jax.tree.map(lambda a, b: jnp.where(alive, a, b), k1n, k1)
        d_last = jnp.where(alive, ratio, d_last)
        if by_min:  # the barrier is paid once, on the smallest clearance (after the scan)
            cmin = jnp.where(alive, jnp.minimum(cmin, clear), cmin)
            cost = fc.w_time * ratio
        else:
            cost = fc.w_time * ratio + fc.w_clearance * _barrier(clear, fc.margin, fc.softness)
        term = cost
        if anchored:
            term = term + fc.w_anchor * (aux.eps - ref_field(z1)[1].eps) ** 2
        term = jnp.where(alive, term, held)
        short, safe = aux.d > rT, clear > 0
        if fc.hold_failures:
            held = jnp.where(alive & short & ~safe, cost, held)  # it failed at this step
        alive = alive & short & safe
        return (z, k1, alive, d_last, held, cmin), term

    body = jax.checkpoint(step) if fc.remat else step
    k10, _ = dyn.field(dyn.z0)  # recomputed at i = 0; gives the carry its type
    init = (dyn.z0, k10, jnp.ones((), bool), jnp.ones((), dtype), jnp.zeros((), dtype), jnp.asarray(jnp.inf, dtype))
    (_, _, _, d_last, _, cmin), terms = jax.lax.scan(body, init, jnp.arange(fc.steps))
    loss = fc.w_progress * d_last + jnp.sum(terms) / fc.steps
    if by_min:
        loss = loss + fc.w_clearance * _barrier(cmin, fc.margin, fc.softness)
    return loss


def batch_loss(controller, ws: tuple, cfg: SimConfig, fc: FinetuneConfig, robot=None, reference=None) -> jax.Array:
    """Mean `episode_loss` over a batch of workspaces (tuple of `[B, ...]` arrays)."""
    return jnp.mean(jax.vmap(lambda w: episode_loss(w, controller, cfg, fc, robot, reference))(ws))


def _optimizer(fc: FinetuneConfig, labels):
    return optax.chain(
        optax.clip_by_global_norm(fc.clip_norm),
        # A callable, since optax would call a controller (which is callable) given as labels.
        optax.multi_transform({"train": optax.adam(fc.lr), "freeze": optax.set_to_zero()}, lambda _: labels),
    )


def _update_step(ctl, state, ws, reference, *, cfg, fc, robot, labels):
    """One optimiser step; `labels` is the label tree flattened, `(treedef, leaves)`."""
    opt = _optimizer(fc, jax.tree.unflatten(*labels))
    loss, grads = jax.value_and_grad(batch_loss)(ctl, ws, cfg, fc, robot, reference)
    gnorm = optax.tree.norm(grads)
    updates, state = opt.update(grads, state, ctl)
    return optax.apply_updates(ctl, updates), state, loss, gnorm


# Settings that shape the step are static, so a second `finetune` call with the same
# ones (a notebook cell run again, a sweep over seeds) reuses the compiled step.
_update_jit = jax.jit(_update_step, static_argnames=("cfg", "fc", "robot", "labels"))


def _update_fn(cfg: SimConfig, fc: FinetuneConfig, robot, labels):
    """The jitted optimiser step for these settings (`fc.iterations` does not enter it)."""
    leaves, treedef = jax.tree.flatten(labels)
    static = dict(cfg=cfg, fc=dataclasses.replace(fc, iterations=1), robot=robot, labels=(treedef, tuple(leaves)))
    try:
        hash(tuple(static.values()))
    except TypeError:  # array-valued settings: a compilation for this call only, as a closure
        return jax.jit(partial(_update_step, **static))
    return partial(_update_jit, **static)


def finetune(
    controller,
    key: jax.Array,
    *,
    cfg: SimConfig | None = None,
    ws_config: WorkspaceConfig | None = None,
    fc: FinetuneConfig | None = None,
    robot=None,
    trainable=None,
    val=None,
    val_every: int = 10,
    pool=None,
    pool_fraction: float = 0.5,
    reference=None,
    select: str = "collisions",
    progress: bool = True,
):
    """Optimises a controller's parameters through differentiable rollouts.

    The smooth loss is only a proxy for the statuses; with `val` given, the
    controller is evaluated (true statuses, `jaxnav.evaluate`) on those validation
    workspaces before training and every `val_every` iterations. With `select =
    "collisions"` returned is the iterate with the fewest collisions (summed over
    the validation sets) among those whose success rate is on no set below the
    starting controller's; the starting controller itself if none qualifies. With
    `select = "failures"`, the iterate with the most successes summed over the sets
    (every failure counts: collisions, exits, timeouts). Keep the validation
    workspaces apart from any set the result is reported on.

    Args:
        controller: the starting controller, e.g. an imitation-trained `MLPController`.
        key: randomness for the training workspaces (fresh ones every iteration; iteration
            `i` uses rows `(i % g) * batch ...` of the draw `fold_in(key, i // g)`, `g =
            max(1, SAMPLE_BLOCK // batch)`).
        cfg: `SimConfig` of the training episodes.
        ws_config: how training workspaces are drawn.
        fc: `FinetuneConfig`.
        robot: None (point mass) or `RPArm`.
        trainable: `controller -> pytree of bools` marking the leaves to tune; by
            default the network weights and biases of an `MLPController` (input
            scalings and `eps_max` stay fixed), else every float leaf. `tune_mask`
            builds the usual ones by name. Build a mask with `jax.tree.map` over the
            controller: constructing the controller class with bools would fail its checks.
        val: optional list of `(Workspace, SimConfig)` pairs for model selection (see above).
        val_every: iterations between validation evaluations.
        pool: optional `Workspace` of chosen training cases (for example those where the
            starting controller collides or nearly does, see `hard_workspaces`); each batch
            then takes `round(pool_fraction * batch)` of them (going through the pool in a
            random order, reshuffled every pass) and the rest fresh random ones. Its
            obstacle slots must match `ws_config`'s draws.
        pool_fraction: share of each batch taken from `pool`, in `[0, 1]`.
        reference: the anchor term's controller (`fc.w_anchor > 0`): by default the
            starting controller; `TeacherController()` for on-policy imitation.
        select: the model-selection rule with `val`, "collisions" or "failures" (above).
        progress: print a line every few iterations to stderr.

    The optimiser step is compiled once per setting (`cfg`, `fc` but for `iterations`,
    `robot`, the trainable mask and the controller's structure) and reused by later
    calls with the same one, whatever the weights, seeds, pool or validation sets.

    Returns:
        `(tuned_controller, history)`, history a dict of lists `loss`, `grad_norm`,
        `seconds` (and `eps_max` after each iteration, for controllers that have one);
        with `val` also `val_iteration`, `val_success` and `val_collision`
        (per validation, a list over the sets), and `best_iteration` (0: the start).
    """
    cfg = cfg or SimConfig()
    ws_config = ws_config or WorkspaceConfig()
    fc = fc or FinetuneConfig()
    fc.check()
    cfg.validate()
    if select not in SELECT_CHOICES:
        raise JaxnavError(f"select: one of {', '.join(SELECT_CHOICES)}, got {select!r}")
    labels = jax.tree.map(lambda m: "train" if m else "freeze", (trainable or default_trainable)(controller))
    opt = _optimizer(fc, labels)
    # Strongly typed array leaves, so the first update does not change the signature and recompile.
    controller = strong_leaves(controller)
    reference = controller if reference is None else strong_leaves(reference)
    state = opt.init(controller)
    update = _update_fn(cfg, fc, robot, labels)

    history = {"loss": [], "grad_norm": [], "seconds": []}
    scaled = hasattr(controller, "eps_max")
    if scaled:
        history["eps_max"] = []
    best = None
    if val is not None:
        if int(val_every) < 1:
            raise JaxnavError(f"val_every: need an integer >= 1, got {val_every}")
        val = list(val)
        history.update(val_iteration=[], val_success=[], val_collision=[], best_iteration=0)
        start = _validate(controller, val, robot, history, 0, progress)
        best = (start, controller)
    batches = _training_batches(key, fc.batch, fc.iterations, ws_config, robot, pool, pool_fraction)
    t0 = time.perf_counter()
    for it, ws in enumerate(batches):
        controller, state, loss, gnorm = update(controller, state, ws, reference)
        loss, gnorm = float(loss), float(gnorm)
        if not np.isfinite(loss):
            raise JaxnavError(f"finetune: the loss became non-finite at iteration {it}; lower lr")
        history["loss"].append(loss)
        history["grad_norm"].append(gnorm)
        history["seconds"].append(time.perf_counter() - t0)
        if scaled:
            history["eps_max"].append(float(controller.eps_max))
        if progress and (it % max(1, fc.iterations // 20) == 0 or it == fc.iterations - 1):
            print(
                f"finetune: iteration {it + 1}/{fc.iterations}, loss {loss:.4f}, |grad| {gnorm:.3g}, "
                f"{time.perf_counter() - t0:.1f} s",
                file=sys.stderr,
                flush=True,
            )
        if best is not None and ((it + 1) % val_every == 0 or it == fc.iterations - 1):
            res = _validate(controller, val, robot, history, it + 1, progress)
            if _better(res, best[0], start, select):
                best = (res, controller)
                history["best_iteration"] = it + 1
    if best is not None:
        controller = best[1]
    return controller, history


def _training_batches(
    key, batch: int, iterations: int, ws_config: WorkspaceConfig, robot=None, pool=None, pool_fraction=0.5
):
    """The workspaces of each fine-tuning iteration, as `finetune` draws them (host arrays).

    Each batch is `batch - n_pool` fresh workspaces followed by `n_pool =
    round(pool_fraction * batch)` rows of `pool` (none without a pool). The fresh ones
    come from whole sampler draws: the sampler draws blocks of `SAMPLE_BLOCK`
    workspaces, so one draw `fold_in(key, i // g)` of `g * n_fresh` serves `g = max(1,
    SAMPLE_BLOCK // n_fresh)` iterations (a draw per iteration would pay for a whole
    block each time). The pool goes round in passes, each in its own random order from
    a key that no fold of the sampler's reaches.

    Args:
        key: the training key of `finetune`.
        batch: workspaces per iteration.
        iterations: the number of batches.
        ws_config: how fresh workspaces are drawn.
        robot: None (point mass) or `RPArm`, for the sampler.
        pool: optional `Workspace` (or its six arrays) of chosen training cases.
        pool_fraction: share of each batch taken from `pool`, in `[0, 1]`.

    Returns:
        An iterator over `iterations` tuples of the six workspace arrays, `[batch, ...]` each.

    Raises:
        JaxnavError: for a `pool_fraction` outside `[0, 1]` or an empty pool, before
            any draw.
    """
    pool = None if pool is None else tuple(np.asarray(a) for a in pool)  # (a Workspace indexes its batch)
    n_pool = _pool_share(pool, pool_fraction, batch)
    return _batches(key, batch - n_pool, n_pool, iterations, ws_config, robot, pool)


def _batches(key, n_fresh: int, n_pool: int, iterations: int, ws_config, robot, pool):
    pool_key = jax.random.fold_in(key, 2**31 - 1)
    group = max(1, SAMPLE_BLOCK // max(1, n_fresh))
    for it in range(iterations):
        if n_fresh and it % group == 0:  # kept on the host: slicing there compiles nothing
            drawn = sample_workspaces(jax.random.fold_in(key, it // group), group * n_fresh, ws_config, robot=robot)
            drawn = [np.asarray(a) for a in drawn]
        parts = []
        if n_fresh:
            lo = (it % group) * n_fresh
            parts.append(tuple(a[lo : lo + n_fresh] for a in drawn))
        if n_pool:
            parts.append(_pool_batch(pool, pool_key, it, n_pool))
        yield tuple(np.concatenate(cols) for cols in zip(*parts))


def _pool_share(pool, fraction: float, batch: int) -> int:
    if pool is None:
        return 0
    if not 0.0 <= float(fraction) <= 1.0:
        raise JaxnavError(f"pool_fraction: need a number in [0, 1], got {fraction}")
    n = int(round(float(fraction) * batch))
    if n and int(np.shape(pool[0])[0]) < 1:
        raise JaxnavError("pool: an empty Workspace")
    return n


def _pool_batch(pool, key, it: int, n: int) -> tuple:
    """Rows `it * n ...` of the pool in passes, each pass in its own random order (host arrays)."""
    size = int(np.shape(pool[0])[0])
    rows = np.arange(it * n, (it + 1) * n)
    order = {}
    for p in np.unique(rows // size):
        order[p] = np.asarray(jax.random.permutation(jax.random.fold_in(key, int(p)), size))
    idx = np.array([order[r // size][r % size] for r in rows])
    return tuple(np.asarray(a)[idx] for a in pool)


def hard_workspaces(controller, ws, cfg: SimConfig, robot=None, *, clearance: float = 0.1):
    """The workspaces of `ws` where `controller` collides or passes within `clearance`.

    For `finetune(..., pool=...)`: training then sees the rare cases the smooth loss
    should fix, not only random ones. Runs `jaxnav.evaluate`'s kernel once.

    Returns:
        `(hard, summary)`: a `Workspace` of the selected rows, and the evaluation `Summary`.
    """
    arrays = evaluate_arrays(ws, controller, cfg, robot)
    status, clear = np.asarray(arrays["status"]), np.asarray(arrays["min_clearance"])
    keep = (status == Status.COLLIDED) | ((status != Status.NUMERICAL) & (clear < clearance))
    hard = type(ws)(*(np.asarray(a)[keep] for a in ws))
    return hard, summarize(Episodes.from_arrays(arrays, float(cfg.target_radius)))


@dataclasses.dataclass(frozen=True)
class FinetuneSetup:
    """The keys, workspaces and horizons of one fine-tuning run, from `prepare_finetune`.

    Attributes:
        train_key: the key of `finetune`'s training workspaces.
        held_out: the held-out workspaces of the evaluations before and after, [N] episodes.
        eval_cfg: the `SimConfig` of those evaluations (its horizon fixed or sized from t*).
        val: `finetune(val=...)`: one `(Workspace, SimConfig)` pair, or None.
        pool: `finetune(pool=...)`: the mined workspaces kept, or None when none was kept.
        pool_kept: how many mined workspaces were kept (0 without mining).
        pool_summary: the starting controller's `Summary` on the mined workspaces, or None.
    """

    train_key: jax.Array
    held_out: Workspace
    eval_cfg: SimConfig
    val: list | None = None
    pool: Workspace | None = None
    pool_kept: int = 0
    pool_summary: Summary | None = None


def prepare_finetune(
    controller,
    *,
    seed: int,
    cfg: SimConfig,
    ws_config: WorkspaceConfig,
    robot=None,
    eval_n: int,
    eval_steps: int | None = None,
    horizon_factor: float = 3.0,
    val_n: int = 0,
    pool_n: int = 0,
    pool_clearance: float = 0.1,
) -> FinetuneSetup:
    """Draws the workspaces of a fine-tuning run, each set from its own key.

    `split(key(seed))` gives the training key and the held-out key; the validation set
    comes from `fold_in(held_out_key, 1)` and the mined pool from `fold_in(held_out_key, 2)`,
    so no set overlaps another. The mined workspaces are those where `controller`
    collides or passes within `pool_clearance` in `cfg.steps` steps (`hard_workspaces`).

    Args:
        controller: the starting controller (strongly typed leaves, see `strong_leaves`).
        seed: the run's seed, `jax.random.key(seed)`.
        cfg: `SimConfig` of the training episodes; the evaluations take its fields
            but the step count.
        ws_config: how every set is drawn.
        robot: `PointMass` (or None) or `RPArm`; with the arm, every start and target
            lies in its reach.
        eval_n: held-out workspaces.
        eval_steps: the evaluations' step count; None sizes it (and each validation
            set's) as `horizon_factor` times the slowest obstacle-free `t*`.
        horizon_factor: see `eval_steps`.
        val_n: validation workspaces (0: none).
        pool_n: workspaces to mine for the pool (0: none).
        pool_clearance: the near-miss clearance of the mining, length.

    Returns:
        A `FinetuneSetup`.
    """

    def horizon(ws) -> SimConfig:
        steps = eval_steps if eval_steps is not None else horizon_steps(ws, cfg, factor=horizon_factor)
        return cfg.replace(steps=steps)

    train_key, eval_key = jax.random.split(jax.random.key(seed))
    val = None
    if val_n:
        vws = sample_workspaces(jax.random.fold_in(eval_key, 1), val_n, ws_config, robot=robot)
        val = [(vws, horizon(vws))]
    held_out = sample_workspaces(eval_key, eval_n, ws_config, robot=robot)
    setup = FinetuneSetup(train_key=train_key, held_out=held_out, eval_cfg=horizon(held_out), val=val)
    if not pool_n:
        return setup
    mined = sample_workspaces(jax.random.fold_in(eval_key, 2), pool_n, ws_config, robot=robot)
    pool, summary = hard_workspaces(controller, mined, cfg, robot, clearance=pool_clearance)
    kept = pool.batch_size
    return dataclasses.replace(setup, pool=pool if kept else None, pool_kept=kept, pool_summary=summary)


def _validate(controller, val, robot, history, iteration, progress) -> tuple:
    """Evaluates on every validation set, records it; returns `(successes, collisions)` per set."""
    runs = [evaluate(ws, controller, cfg, robot) for ws, cfg in val]
    succ = tuple(float(r.success_rate) for r in runs)
    coll = tuple(float(r.collision_rate) for r in runs)
    history["val_iteration"].append(iteration)
    history["val_success"].append(list(succ))
    history["val_collision"].append(list(coll))
    if progress:
        per = ", ".join(f"{100 * s_:.2f} % / {100 * c_:.2f} %" for s_, c_ in zip(succ, coll))
        print(
            f"finetune: validation at iteration {iteration} (success / collision): {per}", file=sys.stderr, flush=True
        )
    return succ, coll


SELECT_CHOICES = ("collisions", "failures")


def _better(res, best, start, select: str = "collisions") -> bool:
    """Selection rule. "collisions": success on no validation set below the starting
    controller's, then fewer collisions in total, then more successes in total.
    "failures": more successes in total, then fewer collisions in total."""
    succ, coll = res
    if select == "failures":
        return (-sum(succ), sum(coll)) < (-sum(best[0]), sum(best[1]))
    if any(s_ < s0 for s_, s0 in zip(succ, start[0])):
        return False
    return (sum(coll), -sum(succ)) < (sum(best[1]), -sum(best[0]))


TUNE_CHOICES = ("weights", "eps_max", "weights+eps_max", "outputs")


def tune_mask(which: str = "weights"):
    """A `trainable` for `finetune`, by name, for an `MLPController`.

    Args:
        which: "weights" (both networks' weights and biases, `default_trainable`),
            "eps_max" (the turn scale alone), "weights+eps_max", or "outputs" (the
            output layer `(w, b)` of both networks).

    Returns:
        `controller -> pytree of bools`.

    Why `eps_max`: `y1 = tanh(.)` and `y2 = sigmoid(.)` stay below 1, so the
    imitation MLP turns less than the teacher, whose turn is `pi/2` with an
    obstacle straight ahead (the study MLP's largest turn of an episode is
    typically 0.89 * pi/2, at most 0.96 * pi/2 over 100,000 held-out episodes),
    and scaling every turn up lowers its collisions (docs/research.md). Saturated units
    pass little gradient, while `eps_max` scales every turn at once. A tuned
    `eps_max` may exceed `pi/2`; `MLPController` clips the turn to `pi/2`
    (Theorem 1's condition), and `Episodes.max_abs_eps` shows whether it acted.
    """
    if which not in TUNE_CHOICES:
        raise JaxnavError(f"tune: one of {', '.join(TUNE_CHOICES)}, got {which!r}")

    def mask(controller):
        full = default_trainable(controller)
        if not hasattr(controller, "ann1") and which != "weights":
            raise JaxnavError(f"tune={which!r} needs an MLPController")
        if which == "weights":
            return full
        if which == "weights+eps_max":
            return _mask_with(full, eps_max=True)
        if which == "eps_max":
            return _mask_with(jax.tree.map(lambda _: False, full), eps_max=True)

        def last_only(net):
            n = len(net.layers)
            return type(net)(layers=[(i == n - 1, i == n - 1) for i in range(n)], offset=False, scale=False)

        return _mask_with(full, ann1=last_only(full.ann1), ann2=last_only(full.ann2))

    return mask


def _mask_with(tree, **fields):
    """A copy of `tree` with `fields` set, made without `__init__` (unlike `dataclasses.replace`).

    A mask holds bools where a controller holds values, which the controller's
    construction checks would refuse.
    """
    out = copy.copy(tree)
    for name, value in fields.items():
        object.__setattr__(out, name, value)
    return out


def default_trainable(controller):
    """Network weights and biases for an `MLPController`; every inexact leaf otherwise."""
    if hasattr(controller, "ann1") and hasattr(controller, "ann2"):

        def net_mask(net):
            return type(net)(layers=[(True, True) for _ in net.layers], offset=False, scale=False)

        fields = {
            f.name: False
            for f in dataclasses.fields(controller)
            if f.name not in ("ann1", "ann2") and not f.metadata.get("static")
        }
        return _mask_with(controller, ann1=net_mask(controller.ann1), ann2=net_mask(controller.ann2), **fields)
    return jax.tree.map(lambda x: jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact), controller)
