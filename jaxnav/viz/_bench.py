"""The benchmark's summary figure, drawn on a `matplotlib.figure.Figure` (no pyplot)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def benchmark_figure(res: dict) -> Figure:
    """The benchmark's summary: throughput per kernel, then throughput against B, K and steps.

    Args:
        res: the benchmark's result record (`jaxnav.bench.run_benchmark`'s JSON): `main`
            (per kernel `steps_per_s` with `median`, `min`, `max`, and optionally
            `ratio_vs_numpy_teacher`), `scaling` (`batch`, `obstacles`, `steps` rows) and
            `meta.settings`.

    Returns:
        The `Figure`: four panels side by side, robot-steps per second in millions.
    """
    fig = Figure(figsize=(19, 4.6))
    axes = fig.subplots(1, 4)
    main = {n: e for n, e in res["main"].items() if isinstance(e, dict) and "steps_per_s" in e}
    names = list(main)
    rates = [main[n]["steps_per_s"]["median"] / 1e6 for n in names]
    lo = [main[n]["steps_per_s"]["min"] / 1e6 for n in names]
    hi = [main[n]["steps_per_s"]["max"] / 1e6 for n in names]
    ax = axes[0]
    ax.barh(range(len(names)), rates, xerr=[np.subtract(rates, lo), np.subtract(hi, rates)], color="tab:blue")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("M robot-steps/s (median, min-max)")
    for i, n in enumerate(names):
        r = main[n].get("ratio_vs_numpy_teacher")
        if r:
            ax.text(rates[i], i, f" x{r['median']:.1f}", va="center", fontsize=7)
    ax.set_title(f"throughput, B={res['meta']['settings']['batch']}, K={res['meta']['settings']['obstacles']}")
    for ax, kind, key, label in (
        (axes[1], "batch", "batch", "batch size B"),
        (axes[2], "obstacles", "obstacles", "obstacle count K"),
        (axes[3], "steps", "steps", "RK4 steps"),
    ):
        rows = res["scaling"][kind]
        xs = [r[key] for r in rows]
        ax.plot(xs, [r["jax"]["steps_per_s"]["median"] / 1e6 for r in rows], "o-", label="jaxnav teacher")
        if "numpy" in rows[0]:
            ax.plot(xs, [r["numpy"]["steps_per_s"]["median"] / 1e6 for r in rows], "s--", label="NumPy teacher")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(label)
        ax.set_ylabel("M robot-steps/s")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
