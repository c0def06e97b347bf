"""Training ANN1 and ANN2: minibatch optax (Adam by default), the paper's rule, vmapped sweeps.

Every training here is a sweep: `N` networks with one hidden layer, trained at
once in one compiled program. Each network has its own seed (initial weights),
learning rate and hidden width. Parameters are stacked along a leading network
axis and padded to the largest width; padded units start at zero and are
masked out (they neither contribute nor learn), which makes the whole sweep one
compilation. A single training is the sweep with `N = 1`. All networks of a
sweep see the same minibatch order (drawn from `TrainConfig.seed`), so a sweep
entry and the single training with the same settings take the same steps (up
to float rounding).

How the sweep is computed: the networks are independent, so the gradient of the
sum of their losses is every network's own gradient, and Adam's update is
elementwise, so one optax update of the stacked parameters is every network's
own update; the per-network learning rate scales it. The minibatch is shared,
so the forward pass is two `einsum`s with the network axis leading (written out
rather than `jax.vmap`-ed: about twice as fast on a CPU), and networks of equal
width are computed on their own units only (no work on padding). The paper's
per-sample rule is `vmap`-ed over the networks.

The optimisers are

- `"adam"` (default) and `"sgd"`: minibatch gradient descent on the mean squared
  error between the network output and the label, through optax
  (`scale_by_adam`, then the learning-rate schedule, then the per-network rate),
- `"paper"`: the per-sample backpropagation update printed in the paper's
  "Training the Network" section, see `paper_rule_update`.

Epoch results (mean training loss, validation loss, validation metric) form the
loss curves; `save_history` writes them as JSON and CSV, `jaxnav.viz.plot_training_history`
as a PNG.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import sys
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxnav._checks import check_count
from jaxnav._errors import JaxnavError
from jaxnav._files import atomic_write_text
from jaxnav.learn._data import Dataset, split
from jaxnav.learn._mlp import MLPController, check_encoding
from jaxnav.learn._nn import (
    activation,
    activation_derivative,
    fit_scaling,
    make_net,
    mlp_apply,
    net_apply,
    unpad_hidden,
)

OPTIMIZERS = ("adam", "sgd", "paper")
SCHEDULES = ("constant", "cosine", "exponential")
METRICS = ("accuracy", "mae")
ANN1_ACTIVATIONS = ("tanh", "tanh")
ANN2_ACTIVATIONS = ("sigmoid", "sigmoid")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How to train.

    Attributes:
        epochs: passes over the training set.
        batch_size: samples per minibatch (ignored by the paper's rule, which
            updates after every sample).
        lr: learning rate (the paper's `eta` for `optimizer="paper"`).
        optimizer: "adam", "sgd" or "paper".
        schedule: learning-rate multiplier over the run: "constant", "cosine"
            (to 1 % at the end) or "exponential" (to 1 % at the end).
        val_fraction: share of episodes held out for validation.
        scaling: input scaling, "standard" (mean/std of the training inputs),
            "range" (fixed ranges, see `FIXED_RANGES`) or "none".
        seed: seed of the initial weights and of the minibatch order.
        keep_best: return the parameters of the epoch with the lowest validation
            loss rather than those of the last epoch.
        ann2_samples: which samples ANN2 learns from: "all" (the paper: the label
            is 0 where no turn is needed) or "turning" (only where the teacher
            turns; `y1` then does the gating alone).
        literal_delta: for the paper's rule, evaluate the output derivative at the
            printed double sum (see `paper_rule_update`).
        use_bias: for the paper's rule, also update the biases (the paper has none).
        val_chunk: at most this many validation samples per compiled call (fewer
            for wide sweeps, so that the activations stay cache-sized).
    """

    epochs: int = 30
    batch_size: int = 256
    lr: float = 3e-3
    optimizer: str = "adam"
    schedule: str = "cosine"
    val_fraction: float = 0.2
    scaling: str = "standard"
    seed: int = 0
    keep_best: bool = True
    ann2_samples: str = "all"
    literal_delta: bool = False
    use_bias: bool = True
    val_chunk: int = 16384

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def check(self) -> None:
        for name in ("epochs", "batch_size", "val_chunk"):
            check_count(getattr(self, name), name)
        if not (math.isfinite(float(self.lr)) and float(self.lr) > 0):
            raise JaxnavError(f"lr: need a positive learning rate, got {self.lr}")
        if self.optimizer not in OPTIMIZERS:
            raise JaxnavError(f"optimizer: unknown {self.optimizer!r}, expected one of {list(OPTIMIZERS)}")
        if self.schedule not in SCHEDULES:
            raise JaxnavError(f"schedule: unknown {self.schedule!r}, expected one of {list(SCHEDULES)}")
        if not 0 < float(self.val_fraction) < 1:
            raise JaxnavError(f"val_fraction: need a share in (0, 1), got {self.val_fraction}")
        if self.ann2_samples not in ("all", "turning"):
            raise JaxnavError(f"ann2_samples: expected 'all' or 'turning', got {self.ann2_samples!r}")


# Fixed input ranges for scaling="range" (R in [0, 30] covers a 30 x 25 workspace).
FIXED_RANGES = {
    "paper": ((0.0, 30.0), (-math.pi, math.pi), (-math.pi, math.pi)),
    "relative": ((0.0, 30.0), (-1.0, 1.0), (-1.0, 1.0)),
    "aware": ((0.0, 30.0), (-1.0, 1.0), (-1.0, 1.0), (0.0, 40.0)),
}


# --- the paper's rule ----------------------------------------------------------------


def paper_rule_update(
    params,
    x,
    d,
    eta,
    activations=ANN1_ACTIVATIONS,
    *,
    literal_delta: bool = False,
    use_bias: bool = True,
    hidden_mask=None,
):
    """One update of the paper's backpropagation rule for one sample.

    As printed ("Training the Network"), with `X_j = sum_i w1_ij x_i` the hidden
    pre-activation and `Phi` the activation:

        w2_jk <- w2_jk + eta * delta2_k * Phi(X_j)
        w1_ij <- w1_ij + eta * delta1_j * x_i
        delta2_k = (d_k - y_k) * Phi'(Y_k)
        delta1_j = Phi'(X_j) * sum_k w2_jk delta2_k

    with both deltas computed from the weights before the update.

    Where the paper is ambiguous or incomplete, and what is done here:

    - The argument of `Phi'` in `delta2` is printed as the double sum
      `sum_j sum_i w1_ij w2_jk x_i`, i.e. the output computed from the hidden
      *pre-activations* `X_j` (and `Y_k` is defined the same way). That is not
      the output layer's input when the hidden layer applies `Phi`, which the
      `w2` update itself uses (`Phi(X_j)`). By default `Y_k = sum_j w2_jk
      Phi(X_j) + b_k`, the true pre-activation, which makes the rule exactly
      stochastic gradient descent with rate `eta` on `E = 1/2 sum_k (d_k - y_k)^2`
      (Rumelhart and McClelland's rule, which the paper cites).
      `literal_delta=True` uses the printed double sum `sum_j w2_jk X_j + b_k`.
    - The paper has no biases. Here the biases are weights of a constant input 1
      and get the same updates (`b2_k += eta delta2_k`, `b1_j += eta delta1_j`);
      `use_bias=False` leaves them untouched (at 0 they are the paper's network).
    - The paper writes one `Phi` per network; `activations` gives the hidden and
      output activation separately (tanh, tanh for ANN1; sigmoid, sigmoid for ANN2).

    Args:
        params: `[(w1 [n, m], b1 [m]), (w2 [m, q], b2 [q])]`.
        x: `[n]` one (scaled) input.
        d: `[q]` its label.
        eta: learning rate.
        activations: (hidden, output) activation names.
        literal_delta: see above.
        use_bias: see above.
        hidden_mask: optional `[m]` 0/1 mask of padded hidden units.

    Returns:
        The updated parameters.
    """
    hid, out = activations
    (w1, b1), (w2, b2) = params
    X = x @ w1 + b1
    h = activation(hid)(X)
    if hidden_mask is not None:
        h = h * hidden_mask
    Y = h @ w2 + b2
    y = activation(out)(Y)
    arg = (X @ w2 + b2) if literal_delta else Y
    delta2 = (d - y) * activation_derivative(out, activation(out)(arg))
    delta1 = activation_derivative(hid, activation(hid)(X)) * (w2 @ delta2)
    if hidden_mask is not None:
        delta1 = delta1 * hidden_mask
    w2n = w2 + eta * jnp.outer(h, delta2)
    w1n = w1 + eta * jnp.outer(x, delta1)
    if use_bias:
        b2n, b1n = b2 + eta * delta2, b1 + eta * delta1
    else:
        b2n, b1n = b2, b1
    return [(w1n, b1n), (w2n, b2n)]


# --- sweeps ----------------------------------------------------------------------------


class NetworkSweep(NamedTuple):
    """The outcome of `train_networks`: N networks trained side by side (not the evaluation
    sweep's `jaxnav.runs.SweepResult`).

    Attributes:
        params: stacked padded parameters, `[(w1 [N, n, M], b1 [N, M]), (w2 [N, M, q], b2 [N, q])]`.
        widths, lrs, seeds: `[N]` the settings of each network.
        history: dict of `[epochs, N]` arrays: `train_loss`, `val_loss`, `val_metric`,
            and `[epochs]` arrays `epoch`, `lr_multiplier`, `seconds`.
        best_epoch: `[N]` epoch whose parameters were kept (1-based).
        metric: "accuracy" or "mae" (what `val_metric` is).
        activations: (hidden, output).
        compile_seconds: time of the first epoch minus that of the second (an
            estimate of compilation), seconds.
        seconds: total wall time.
    """

    params: list
    widths: np.ndarray
    lrs: np.ndarray
    seeds: np.ndarray
    history: dict
    best_epoch: np.ndarray
    metric: str
    activations: tuple
    compile_seconds: float
    seconds: float

    @property
    def n(self) -> int:
        return int(self.widths.shape[0])

    def network(self, i: int) -> list:
        """The `i`-th network, unpadded to its own width, as a list of `(w, b)`."""
        layers = [(w[i], b[i]) for w, b in self.params]
        return unpad_hidden(layers, int(self.widths[i]))


def broadcast_settings(widths, lrs, seeds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Broadcasts scalars or equal-length sequences of widths, rates and seeds to `[N]`."""
    w = np.atleast_1d(np.asarray(widths, dtype=np.int64))
    lr = np.atleast_1d(np.asarray(lrs, dtype=np.float64))
    s = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    n = max(w.size, lr.size, s.size)
    out = []
    for name, a in (("widths", w), ("lrs", lr), ("seeds", s)):
        if a.size not in (1, n):
            raise JaxnavError(f"{name}: {a.size} values, need 1 or {n} to match the other settings")
        out.append(np.broadcast_to(a, (n,)).copy())
    w, lr, s = out
    if np.any(w < 1):
        raise JaxnavError(f"widths: every hidden width must be >= 1, got {w.tolist()}")
    if not np.all(np.isfinite(lr) & (lr > 0)):
        raise JaxnavError(f"lrs: every learning rate must be positive, got {lr.tolist()}")
    return w, lr, s


def grid(widths, lrs, seeds) -> tuple[list, list, list]:
    """The Cartesian product of widths x lrs x seeds as three equal-length lists."""
    ws, ls, ss = [], [], []
    for w in np.atleast_1d(widths):
        for lr in np.atleast_1d(lrs):
            for s in np.atleast_1d(seeds):
                ws.append(int(w))
                ls.append(float(lr))
                ss.append(int(s))
    return ws, ls, ss


def _init_one(key, width, n_in: int, max_width: int, n_out: int):
    k1, k2 = jax.random.split(key)
    units = jnp.arange(max_width)
    # One key per hidden unit, so a unit's initial weights do not depend on the padding.
    w1 = jax.vmap(lambda j: jax.random.normal(jax.random.fold_in(k1, j), (n_in,)))(units).T / np.sqrt(n_in)
    w2 = jax.vmap(lambda j: jax.random.normal(jax.random.fold_in(k2, j), (n_out,)))(units)
    keep = (units < width).astype(w1.dtype)
    w1 = w1 * keep[None, :]
    w2 = w2 * keep[:, None] / jnp.sqrt(width.astype(w1.dtype))
    return [(w1, jnp.zeros((max_width,), w1.dtype)), (w2, jnp.zeros((n_out,), w1.dtype))]


@partial(jax.jit, static_argnames=("n_in", "max_width", "n_out"))
def _init_stack(seeds, widths, n_in: int, max_width: int, n_out: int):
    keys = jax.vmap(jax.random.key)(seeds)
    return jax.vmap(lambda k, w: _init_one(k, w, n_in, max_width, n_out))(keys, widths)


def init_padded(seed: int, n_in: int, width: int, max_width: int, n_out: int = 1):
    """Initial parameters of a width-`width` network padded to `max_width` units.

    The first `width` units are LeCun-normal (`N(0, 1/fan_in)`, each unit drawn
    from its own key), the rest zero, so the padded network computes exactly
    what the unpadded one would, and starts from the same weights.
    """
    p = _init_stack(jnp.asarray([seed], jnp.uint32), jnp.asarray([width], jnp.int32), n_in, max_width, n_out)
    return jax.tree.map(lambda a: a[0], p)


def schedule_multiplier(name: str, step, total_steps):
    """Learning-rate multiplier at `step` of `total_steps` (both may be traced).

    "constant": 1; "cosine": from 1 down to 0.01 along half a cosine;
    "exponential": `0.01 ** (step / total_steps)`.
    """
    frac = jnp.clip(jnp.asarray(step, jnp.float32) / jnp.maximum(jnp.asarray(total_steps, jnp.float32), 1.0), 0, 1)
    if name == "constant":
        return jnp.ones_like(frac)
    if name == "cosine":
        return 0.01 + 0.99 * 0.5 * (1.0 + jnp.cos(jnp.pi * frac))
    if name == "exponential":
        return 0.01**frac
    raise JaxnavError(f"schedule: unknown {name!r}, expected one of {list(SCHEDULES)}")


def _base_transform(name: str):
    if name == "adam":
        return optax.scale_by_adam()
    if name in ("sgd", "paper"):
        return optax.identity()
    raise JaxnavError(f"optimizer: unknown {name!r}")


def _stacked_forward(params, x, acts, groups):
    """Outputs `[N, B, q]` of `N` stacked one-hidden-layer networks on one shared batch `x: [B, n]`.

    Params are `[(w1 [N, n, M], b1 [N, M]), (w2 [N, M, q], b2 [N, q])]`, padded to the
    largest width `M`. `groups` is a static tuple of `(lo, hi, width)`: networks
    `lo:hi` have hidden width `width` and are computed on their first `width`
    units only, so padded units cost nothing (they get zero gradient and stay zero).
    Written without `vmap`, with the network axis leading every intermediate
    (`[N, B, M]`): on a 2-core CPU this ran about twice as fast as the vmapped
    per-network loss and eight times as fast as a `[B, N, M]` layout.
    """
    (w1, b1), (w2, b2) = params
    outs = []
    for lo, hi, m in groups:
        z = jnp.einsum("bi,nim->nbm", x, w1[lo:hi, :, :m]) + b1[lo:hi, None, :m]
        h = activation(acts[0])(z)
        outs.append(activation(acts[1])(jnp.einsum("nbm,nmq->nbq", h, w2[lo:hi, :m]) + b2[lo:hi, None, :]))
    return outs[0] if len(outs) == 1 else jnp.concatenate(outs, axis=0)


def _stacked_losses(params, x, y, acts, groups):
    """`(sum over networks, [N] per-network mean squared errors)` on one batch."""
    per = jnp.mean((_stacked_forward(params, x, acts, groups) - y[None]) ** 2, axis=(1, 2))
    return jnp.sum(per), per


def width_groups(widths) -> tuple:
    """`(lo, hi, width)` runs of equal widths (networks sorted by width)."""
    widths = [int(w) for w in widths]
    groups, lo = [], 0
    for i in range(1, len(widths) + 1):
        if i == len(widths) or widths[i] != widths[lo]:
            groups.append((lo, i, widths[lo]))
            lo = i
    return tuple(groups)


def _mse(params, mask, x, y, acts):
    pred = mlp_apply(params, x, acts[0], acts[1], hidden_mask=mask)
    return jnp.mean((pred - y) ** 2)


def _metric_of(pred, y, metric: str):
    """Per-sample metric: correct direction (accuracy) or absolute error (mae)."""
    if metric == "accuracy":
        return (jnp.clip(jnp.round(pred), -1, 1) == y).all(-1).astype(pred.dtype)
    return jnp.abs(pred - y).mean(-1)


@partial(jax.jit, static_argnames=("acts", "metric", "groups"))
def _val_chunk(params, x, y, w, acts, metric, groups):
    """Sums of squared error and metric over one validation chunk, per network."""
    pred = _stacked_forward(params, x, acts, groups)  # [N, B, q]
    se = jnp.sum(((pred - y[None]) ** 2).mean(-1) * w[None], axis=1)
    mt = jnp.sum(jax.vmap(lambda p: _metric_of(p, y, metric))(pred) * w[None], axis=1)
    return se, mt


def _validate(params, groups, x_val, y_val, acts, metric, chunk):
    n = x_val.shape[0]
    n_nets = groups[-1][1]
    if n == 0:
        return np.full(n_nets, np.nan), np.full(n_nets, np.nan)
    # Keep the [networks, chunk, width] activations near 1M elements (a few MB, cache-sized):
    # one big chunk for all 32 networks of a sweep is several times slower than small ones.
    units = sum((hi - lo) * m for lo, hi, m in groups)
    chunk = int(min(chunk, n, max(256, 2**20 // max(1, units))))
    se = mt = 0.0
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        if lo == 0 and hi == n:
            xs, ys, w = x_val, y_val, jnp.asarray(np.ones(n, np.float32))  # a transfer, not a program per n
        else:
            idx = np.arange(lo, lo + chunk)
            w = jnp.asarray((idx < hi).astype(np.float32))
            idx = np.minimum(idx, n - 1)
            xs, ys = x_val[idx], y_val[idx]
        a, b = _val_chunk(params, xs, ys, w, acts, metric, groups)
        se, mt = se + a, mt + b
    return np.asarray(se) / n, np.asarray(mt) / n


@jax.jit
def _keep_better(better, new, old):
    return jax.tree.map(lambda a, b: jnp.where(better.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


@partial(jax.jit, static_argnames=("acts", "optimizer", "schedule", "batch_size", "literal", "bias", "groups"))
def _epoch(
    params,
    opt_state,
    step,
    total_steps,
    masks,
    lrs,
    x,
    y,
    order_key,
    *,
    acts,
    optimizer,
    schedule,
    batch_size,
    literal,
    bias,
    groups,
):
    """One epoch for every network of the sweep: new params, state, step, mean losses, lr multiplier."""
    n = x.shape[0]

    def sched(k):
        return schedule_multiplier(schedule, k, total_steps)

    if optimizer == "paper":
        order = jax.random.permutation(order_key, n)

        def sample_step(carry, i):
            p, k = carry
            eta = lrs * sched(k)
            xi, yi = x[i], y[i]
            loss = jax.vmap(lambda q, m: _mse(q, m, xi[None], yi[None], acts))(p, masks)
            p = jax.vmap(
                lambda q, m, e: paper_rule_update(
                    q, xi, yi, e, acts, literal_delta=literal, use_bias=bias, hidden_mask=m
                )
            )(p, masks, eta)
            return (p, k + 1), loss

        (params, step), losses = jax.lax.scan(sample_step, (params, step), order)
        return params, opt_state, step, losses.mean(0), sched(step)

    tx = _base_transform(optimizer)
    n_batches = n // batch_size
    order = jax.random.permutation(order_key, n)[: n_batches * batch_size].reshape(n_batches, batch_size)

    def batch_step(carry, idx):
        p, s, k = carry
        xb, yb = x[idx], y[idx]
        mult = sched(k)
        # The networks are independent, so the gradient of the sum of their losses is
        # each network's own gradient; Adam is elementwise, so one update of the stacked
        # parameters is every network's own update.
        (_, losses), g = jax.value_and_grad(_stacked_losses, has_aux=True)(p, xb, yb, acts, groups)
        u, s = tx.update(g, s, p)
        p = jax.tree.map(lambda a, b: a - (lrs * mult).reshape((-1,) + (1,) * (a.ndim - 1)) * b, p, u)
        return (p, s, k + 1), losses

    (params, opt_state, step), losses = jax.lax.scan(batch_step, (params, opt_state, step), order)
    return params, opt_state, step, losses.mean(0), sched(step)


def train_networks(
    x_train,
    y_train,
    x_val=None,
    y_val=None,
    *,
    widths=16,
    lrs=None,
    seeds=None,
    activations=ANN1_ACTIVATIONS,
    metric: str = "accuracy",
    config: TrainConfig | None = None,
    progress=None,
) -> NetworkSweep:
    """Trains `N` one-hidden-layer networks at once (one compilation).

    Args:
        x_train: `[n, n_in]` scaled inputs.
        y_train: `[n]` or `[n, q]` labels.
        x_val: `[m, n_in]` scaled validation inputs (optional; without a validation set
            `keep_best` uses the training loss).
        y_val: `[m]` or `[m, q]` validation labels (optional, with `x_val`).
        widths: per-network hidden width; a scalar or a sequence (see `grid` for products).
        lrs: per-network learning rate; a scalar or a sequence as long as `widths`
            (default `config.lr`).
        seeds: per-network seed; a scalar or a sequence as long as `widths`
            (default `config.seed`).
        activations: (hidden, output), e.g. `ANN1_ACTIVATIONS` or `ANN2_ACTIVATIONS`.
        metric: "accuracy" (labels in {-1, 0, 1}) or "mae" for the per-epoch validation metric.
        config: a `TrainConfig`.
        progress: None, True (a line per epoch on stderr) or `callable(epoch, history_row, metric)`.

    Returns:
        A `NetworkSweep`.
    """
    config = config or TrainConfig()
    config.check()
    if metric not in METRICS:
        raise JaxnavError(f"metric: unknown {metric!r}, expected one of {list(METRICS)}")
    acts = tuple(activations)
    for a in acts:
        activation(a)
    widths, lrs, seeds = broadcast_settings(
        widths, config.lr if lrs is None else lrs, config.seed if seeds is None else seeds
    )
    x = np.asarray(x_train, np.float32)
    y = np.asarray(y_train, np.float32)
    if y.ndim == 1:
        y = y[:, None]
    if x.ndim != 2 or y.ndim != 2 or y.shape[0] != x.shape[0]:
        raise JaxnavError(f"x_train, y_train: need [n, n_in] and [n] or [n, q], got {x.shape} and {y.shape}")
    if x.shape[0] == 0:
        raise JaxnavError("x_train: the training set is empty")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise JaxnavError("x_train, y_train: non-finite values")
    bs = int(min(config.batch_size, x.shape[0]))
    if x_val is None:
        xv, yv = x[:0], y[:0]
    else:
        xv = np.asarray(x_val, np.float32)
        yv = np.asarray(y_val, np.float32)
        yv = yv[:, None] if yv.ndim == 1 else yv
        if xv.ndim != 2 or xv.shape[1] != x.shape[1] or yv.shape != (xv.shape[0], y.shape[1]):
            raise JaxnavError(f"x_val, y_val: shapes {xv.shape}, {yv.shape} do not match the training set")
    x, y, xv, yv = (jnp.asarray(a) for a in (x, y, xv, yv))
    n_in, n_out = x.shape[1], y.shape[1]
    max_w = int(widths.max())
    # Internally the networks are sorted by width, so that each run of equal widths is
    # computed on its own units only; the results are put back in the caller's order.
    perm = np.argsort(widths, kind="stable")
    inv = np.argsort(perm)
    groups = width_groups(widths[perm])
    params = _init_stack(jnp.asarray(seeds[perm], jnp.uint32), jnp.asarray(widths[perm], jnp.int32), n_in, max_w, n_out)
    masks = jnp.asarray(np.arange(max_w)[None, :] < widths[perm][:, None], jnp.float32)
    lr_arr = jnp.asarray(lrs[perm], jnp.float32)
    tx = _base_transform(config.optimizer)
    opt_state = tx.init(params)  # elementwise state of the stacked parameters
    per_epoch = x.shape[0] if config.optimizer == "paper" else x.shape[0] // bs
    total = jnp.asarray(per_epoch * int(config.epochs), jnp.int32)
    step = jnp.zeros((), jnp.int32)
    order_root = jax.random.key(int(config.seed) + 7919)
    if progress is True:
        progress = _print_progress
    hist = {k: [] for k in ("train_loss", "val_loss", "val_metric", "epoch", "lr_multiplier", "seconds")}
    best_params, best_loss = params, np.full(len(widths), np.inf)
    best_epoch = np.zeros(len(widths), np.int64)
    t0 = time.perf_counter()
    epoch_times = []
    for e in range(int(config.epochs)):
        te = time.perf_counter()
        params, opt_state, step, tl, mult = _epoch(
            params,
            opt_state,
            step,
            total,
            masks,
            lr_arr,
            x,
            y,
            jax.random.fold_in(order_root, e),
            acts=acts,
            optimizer=config.optimizer,
            schedule=config.schedule,
            batch_size=bs,
            literal=bool(config.literal_delta),
            bias=bool(config.use_bias),
            groups=groups,
        )
        tl = np.asarray(tl)[inv]
        vl, vm = _validate(params, groups, xv, yv, acts, metric, config.val_chunk)
        vl, vm = vl[inv], vm[inv]
        epoch_times.append(time.perf_counter() - te)
        sel = vl if xv.shape[0] else tl
        sel = np.where(np.isfinite(sel), sel, np.inf)
        better = sel < best_loss if config.keep_best else np.ones(len(widths), bool)
        if better.all():
            best_params = params
        elif better.any():
            best_params = _keep_better(jnp.asarray(better[perm]), params, best_params)
        best_loss = np.where(better, sel, best_loss)
        best_epoch = np.where(better, e + 1, best_epoch)
        row = dict(
            epoch=e + 1,
            train_loss=tl,
            val_loss=vl,
            val_metric=vm,
            lr_multiplier=float(mult),
            seconds=time.perf_counter() - t0,
        )
        for k, v in row.items():
            hist[k].append(v)
        if progress:
            progress(e + 1, row, metric)
    history = {k: np.asarray(v) for k, v in hist.items()}
    compile_s = max(0.0, epoch_times[0] - epoch_times[1]) if len(epoch_times) > 1 else float("nan")
    if not np.array_equal(perm, np.arange(perm.size)):
        idx = jnp.asarray(inv)
        best_params = jax.tree.map(lambda a: a[idx], best_params)
    return NetworkSweep(
        params=best_params,
        widths=widths,
        lrs=lrs,
        seeds=seeds,
        history=history,
        best_epoch=best_epoch,
        metric=metric,
        activations=acts,
        compile_seconds=float(compile_s),
        seconds=time.perf_counter() - t0,
    )


def _print_progress(epoch, row, metric, stream=None):
    stream = stream or sys.stderr
    tl, vl, vm = (np.atleast_1d(row[k]) for k in ("train_loss", "val_loss", "val_metric"))
    best = int(np.nanargmin(vl)) if np.isfinite(vl).any() else 0
    print(
        f"epoch {epoch}: train loss {tl[best]:.5f}, val loss {vl[best]:.5f}, val {metric} {vm[best]:.4f}"
        f"{f' (best of {tl.size})' if tl.size > 1 else ''}, {row['seconds']:.1f} s",
        file=stream,
        flush=True,
    )


# --- the two networks of the controller -------------------------------------------------


def direction_accuracy(y1, label) -> float:
    """Share of samples whose `y1`, rounded to {-1, 0, +1}, equals the label."""
    return float(np.mean(np.clip(np.round(np.asarray(y1)), -1, 1) == np.asarray(label)))


def evaluate_networks(ctl: MLPController, ds: Dataset, chunk: int = 65536) -> dict:
    """Held-out figures of a controller's two networks on a dataset.

    Returns:
        A dict: `direction_accuracy` (rounded `y1` equals the label), per-class
        accuracies, `balanced_accuracy`, `angle_mae_deg` (`|y2 - label| * eps_max`
        over all samples) and `angle_mae_turning_deg` (over samples with a turn),
        `eps_mae_deg` (`|y1 y2 - direction * magnitude| * eps_max`) and `n`.
    """
    x = ds.inputs(ctl.encoding)
    y1s, y2s = [], []
    for lo in range(0, x.shape[0], chunk):
        a, b = _apply_both(ctl, jnp.asarray(x[lo : lo + chunk]))
        y1s.append(np.asarray(a))
        y2s.append(np.asarray(b))
    y1 = np.concatenate(y1s) if y1s else np.zeros(0)
    y2 = np.concatenate(y2s) if y2s else np.zeros(0)
    d, m = np.asarray(ds.direction), np.asarray(ds.magnitude)
    eps_max = float(np.asarray(ctl.eps_max))
    pred = np.clip(np.round(y1), -1, 1)
    per = {}
    for name, c in (("right", -1), ("none", 0), ("left", 1)):
        sel = d == c
        per[f"accuracy_{name}"] = float(np.mean(pred[sel] == c)) if sel.any() else float("nan")
    turning = d != 0
    y1e = pred if ctl.round_direction else y1
    return dict(
        n=int(d.size),
        direction_accuracy=float(np.mean(pred == d)) if d.size else float("nan"),
        balanced_accuracy=float(np.nanmean(list(per.values()))),
        **per,
        angle_mae_deg=float(np.degrees(np.mean(np.abs(y2 - m)) * eps_max)) if d.size else float("nan"),
        angle_mae_turning_deg=float(np.degrees(np.mean(np.abs(y2[turning] - m[turning])) * eps_max))
        if turning.any()
        else float("nan"),
        eps_mae_deg=float(np.degrees(np.mean(np.abs(y1e * y2 - d * m)) * eps_max)) if d.size else float("nan"),
    )


@jax.jit
def _apply_both(ctl: MLPController, x):
    y1 = net_apply(ctl.ann1, x, *ctl.act1)[:, 0]
    y2 = net_apply(ctl.ann2, x, *ctl.act2)[:, 0]
    return y1, y2


class TrainReport(NamedTuple):
    """What `train_controller` returns beside the controller."""

    controller: MLPController
    ann1: NetworkSweep
    ann2: NetworkSweep
    val_metrics: dict
    train_stats: dict


def train_controller(
    ds: Dataset,
    *,
    width: int = 16,
    width2: int | None = None,
    encoding: str = "paper",
    eps_max: float = math.pi / 2,
    config: TrainConfig | None = None,
    val: Dataset | None = None,
    progress=None,
) -> TrainReport:
    """Trains ANN1 (tanh, direction labels) and ANN2 (sigmoid, `|eps|/eps_max`) and builds the controller.

    Args:
        ds: the demonstrations; split by episode into training and validation
            parts (`config.val_fraction`) unless `val` is given.
        width: hidden width of ANN1 (and of ANN2 unless `width2`).
        width2: hidden width of ANN2.
        encoding: one of `jaxnav.learn.ENCODINGS` ("paper", "relative", "aware").
        eps_max: the controller's largest turn (the `eps_max` the labels were made with).
        config: a `TrainConfig`.
        val: an explicit validation set.
        progress: as for `train_networks`.

    Returns:
        A `TrainReport` whose `controller` is an `MLPController`.
    """
    config = config or TrainConfig()
    config.check()
    check_encoding(encoding)
    width = check_count(width, "width")
    width2 = width if width2 is None else check_count(width2, "width2")
    if val is None:
        train, val = split(ds, config.val_fraction, jax.random.key(int(config.seed) + 1))
    else:
        train = ds
    if train.n == 0:
        raise JaxnavError("dataset: no training samples")
    x_raw = train.inputs(encoding)
    ranges = FIXED_RANGES[encoding] if config.scaling == "range" else None
    offset, scale = fit_scaling(x_raw, config.scaling, ranges)
    xt = (x_raw - offset) / scale
    xv = (val.inputs(encoding) - offset) / scale
    if progress is True:
        progress = _print_progress
    if progress:
        print("ANN1 (direction):", file=sys.stderr, flush=True)
    r1 = train_networks(
        xt,
        train.direction,
        xv,
        val.direction,
        widths=width,
        activations=ANN1_ACTIVATIONS,
        metric="accuracy",
        config=config,
        progress=progress,
    )
    sel2 = np.ones(train.n, bool) if config.ann2_samples == "all" else train.direction != 0
    sel2v = np.ones(val.n, bool) if config.ann2_samples == "all" else val.direction != 0
    if not sel2.any():
        raise JaxnavError("dataset: no turning samples to train ANN2 on")
    if progress:
        print("ANN2 (angle):", file=sys.stderr, flush=True)
    r2 = train_networks(
        xt[sel2],
        train.magnitude[sel2],
        xv[sel2v],
        val.magnitude[sel2v],
        widths=width if width2 is None else width2,
        activations=ANN2_ACTIVATIONS,
        metric="mae",
        config=config,
        progress=progress,
    )
    ctl = MLPController(
        ann1=make_net(r1.network(0), offset, scale),
        ann2=make_net(r2.network(0), offset, scale),
        eps_max=float(eps_max),
        encoding=encoding,
    )
    metrics = evaluate_networks(ctl, val) if val.n else {}
    stats = dict(n_train=train.n, n_val=val.n, episodes_train=int(np.unique(train.episode).size))
    return TrainReport(controller=ctl, ann1=r1, ann2=r2, val_metrics=metrics, train_stats=stats)


# --- loss curves ---------------------------------------------------------------------------


def history_rows(result: NetworkSweep, index: int = 0, name: str = "") -> list[dict]:
    """Per-epoch rows of one network of a sweep."""
    h = result.history
    rows = []
    for e in range(len(h["epoch"])):
        rows.append(
            dict(
                network=name,
                epoch=int(h["epoch"][e]),
                train_loss=float(h["train_loss"][e][index]),
                val_loss=float(h["val_loss"][e][index]),
                val_metric=float(h["val_metric"][e][index]),
                metric=result.metric,
                lr_multiplier=float(h["lr_multiplier"][e]),
                seconds=float(h["seconds"][e]),
            )
        )
    return rows


def save_history(rows: list[dict], json_path=None, csv_path=None) -> None:
    """Writes loss-curve rows as JSON and/or CSV (atomically)."""

    def clean(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    if json_path is not None:
        atomic_write_text(json_path, json.dumps([{k: clean(v) for k, v in r.items()} for r in rows], indent=1))
    if csv_path is not None and rows:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(csv_path, buf.getvalue())
