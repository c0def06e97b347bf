"""Curves: the per-epoch losses of supervised training, the per-iteration loss and gradient
norm of fine-tuning, and the checks of the paper's claims along simulated episodes. Each
draws on a new `matplotlib.figure.Figure` (no pyplot)."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from jaxnav._files import atomic_write_bytes, save_figure


def plot_training_history(rows: Sequence[Mapping], path=None, title: str = "") -> Figure:
    """Training and validation loss per epoch (log scale), two lines per network.

    Args:
        rows: per-epoch rows with `network`, `epoch`, `train_loss` and `val_loss`
            (`jaxnav.learn.history_rows`), for one or more networks.
        path: if given, the figure is also saved there as a PNG (atomically, 110 dpi).
        title: the axes' title (default "training loss").

    Returns:
        The `Figure`.
    """
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot(1, 1, 1)
    names = list(dict.fromkeys(r["network"] for r in rows))
    for name in names:
        rs = [r for r in rows if r["network"] == name]
        ep = [r["epoch"] for r in rs]
        (line,) = ax.plot(ep, [r["train_loss"] for r in rs], label=f"{name} train")
        ax.plot(ep, [r["val_loss"] for r in rs], "--", color=line.get_color(), label=f"{name} validation")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean squared error")
    ax.set_title(title or "training loss")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    if path is not None:  # PNG whatever the suffix
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        atomic_write_bytes(path, buf.getvalue())
    return fig


def plot_finetune_history(history: Mapping, path=None, title: str = "fine-tuning") -> Figure:
    """Fine-tuning loss (with its running mean from 10 iterations on) and gradient norm per iteration.

    Args:
        history: `loss` and `grad_norm`, one value per iteration (`jaxnav.finetune`'s history).
        path: if given, the figure is also saved there (atomically, 150 dpi).
        title: the loss panel's title.

    Returns:
        The `Figure`.
    """
    fig = Figure(figsize=(9, 3.4))
    a, b = fig.subplots(1, 2)
    it = np.arange(1, len(history["loss"]) + 1)
    a.plot(it, history["loss"], lw=1)
    if len(it) >= 10:
        k = max(3, len(it) // 20)
        a.plot(it[k - 1 :], np.convolve(history["loss"], np.ones(k) / k, mode="valid"), lw=2, label=f"mean of {k}")
        a.legend()
    a.set_xlabel("iteration")
    a.set_ylabel("loss")
    a.set_title(title)
    b.semilogy(it, history["grad_norm"], lw=1)
    b.set_xlabel("iteration")
    b.set_ylabel("gradient norm (before clipping)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def claims_figure(
    *,
    closed_form: tuple,
    target_radius: float,
    closed_error: float,
    tiny_target: tuple,
    speed_ratio: float,
    lyapunov: Sequence[tuple],
    monotone_rate: float,
    rate_ratio: tuple,
    rate_error: float,
) -> Figure:
    """The four panels of the paper's claims checked on simulated episodes.

    Args:
        closed_form: `(t [S], d [S], closed [S])`: the distance to the target along an
            obstacle-free episode, simulated and by the closed form `d0 / (1 + |v0| t / d0)`.
        target_radius: `rT`, drawn on the distance panel (length units).
        closed_error: the largest relative error of the closed form, for the title.
        tiny_target: `(t [S], d [S], v [S])` of an episode towards a tiny target (Claim 3).
        speed_ratio: `v(T) / |v0|` at its end, for the title.
        lyapunov: `(t [S_j], L [S_j])` of a few cluttered episodes, `L = v^2/2` (Theorem 1).
        monotone_rate: the share of episodes whose `L` never rises, for the title.
        rate_ratio: `(t [S], ratio [S], cos_eps [S])`: the exact `dL/dt` over the paper's
            `dL/dt` along one episode, and `cos(eps)` at the same instants.
        rate_error: the largest relative error of `dL/dt` with `cos(eps)`, for the title.

    Returns:
        The `Figure`, 2 x 2 panels: Claim 1 and the closed form, Claim 3, Theorem 1, `L'`.
    """
    fig = Figure(figsize=(10, 7))
    axes = fig.subplots(2, 2)
    t, d, closed = closed_form
    ax = axes[0, 0]
    ax.plot(t, d, lw=2, label="simulated d(t) (RK4)")
    ax.plot(t, closed, "k--", lw=1, label=r"closed form $d_0/(1+|v_0|t/d_0)$")
    ax.axhline(target_radius, color="tab:green", lw=1, ls=":", label="target radius")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance to target")
    ax.set_title(f"Claim 1 + closed form (max rel. error {closed_error:.1e})")
    ax.legend(fontsize=8)
    t_long, d_long, v_long = tiny_target
    ax = axes[0, 1]
    ax.semilogy(t_long, d_long, label="d(t)")
    ax.semilogy(t_long, v_long, label="v(t)")
    ax.set_xlabel("t (s)")
    ax.set_title(f"Claim 3: v(T)/|v0| = {speed_ratio:.1e} (tiny target)")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    for t_j, l_j in lyapunov:
        ax.semilogy(t_j, l_j, lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$L = v^2/2$")
    ax.set_title(f"Theorem 1: L non-increasing in {100 * monotone_rate:.1f} % of episodes")
    ax = axes[1, 1]
    t_j, ratio, cos_eps = rate_ratio
    ax.plot(t_j, ratio, lw=2.5, label=r"$\dot L_{\mathrm{exact}}$ / paper's $\dot L$ (jvp along f)")
    ax.plot(t_j, cos_eps, "k--", lw=1, label=r"$\cos\varepsilon$")
    ax.axhline(1.0, color="tab:red", ls=":", lw=1.5, label="paper's Theorem 1 (ratio 1)")
    ax.set_xlabel("t (s)")
    ax.set_ylim(-0.05, 1.1)
    ax.set_title(f"L' needs cos ε (max error with it {rate_error:.1e})")
    ax.legend(fontsize=8)
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig
