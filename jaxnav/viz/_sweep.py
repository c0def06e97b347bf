"""Figures of a parameter sweep: success rate against one swept value, and a heatmap over two.

Both take the rows of `jaxnav.runs.sweep` (one dict per configuration: its swept values
and every `Summary` field) and draw on a new `matplotlib.figure.Figure`; values not on
the figure's axes are held at their first grid value, stated in the title.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from jaxnav._files import save_figure
from jaxnav.sim._metrics import Summary

# The keys of a sweep row that are results, not swept values.
_SUMMARY_KEYS = frozenset(f.name for f in dataclasses.fields(Summary)) - {"episodes"}


def _slice(rows: list, fixed: dict) -> list:
    """The rows whose values agree with every key of `fixed`."""
    return [r for r in rows if all(r.get(k) == v for k, v in fixed.items())]


def _base_values(rows: list, vary: Sequence[str]) -> dict:
    """The first value of every swept key not in `vary` (the slice a plot shows)."""
    keys = [k for k in rows[0] if k not in _SUMMARY_KEYS and k not in vary and k not in ("controller", "steps")]
    return {k: rows[0][k] for k in keys}


def plot_success_vs(rows: list, x: str = "n_obstacles", path=None) -> Figure:
    """Success rate with its 95 % Wilson interval against `x`, one line per controller.

    Other swept values are held at their first grid value (stated in the title).

    Args:
        rows: the sweep's rows (`SweepResult.rows`).
        x: the swept key on the horizontal axis.
        path: if given, the figure is also saved there (atomically, 150 dpi).

    Returns:
        The `Figure`.
    """
    fixed = _base_values(rows, [x])
    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    markers, styles = "osD^v<>", ("-", "--", "-.", ":")
    for j, name in enumerate(dict.fromkeys(r["controller"] for r in rows)):
        sel = sorted(_slice(rows, {**fixed, "controller": name}), key=lambda r: r[x])
        if not sel:
            continue
        xs = [r[x] for r in sel]
        ys = np.array([r["success_rate"] for r in sel]) * 100
        lo = ys - np.array([r["success_ci95"][0] for r in sel]) * 100
        hi = np.array([r["success_ci95"][1] for r in sel]) * 100 - ys
        ax.errorbar(xs, ys, yerr=[lo, hi], marker=markers[j % 7], ls=styles[j % 4], capsize=3, label=name, alpha=0.85)
    ax.set_xlabel(x.replace("_", " "))
    if all(float(r[x]).is_integer() for r in rows if isinstance(r[x], (int, float))):
        ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel("success rate (%), 95 % Wilson interval")
    ax.set_title(", ".join(f"{k}={v}" for k, v in fixed.items()) or "success rate", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_heatmap(rows: list, x: str, y: str, controller: str, field: str = "success_rate", path=None) -> Figure:
    """A heatmap of `field` over two swept keys for one controller (others at their first value).

    Args:
        rows: the sweep's rows (`SweepResult.rows`).
        x: the swept key on the horizontal axis.
        y: the swept key on the vertical axis.
        controller: whose rows to draw.
        field: the row field in the cells; a `*_rate` field is drawn in percent.
        path: if given, the figure is also saved there (atomically, 150 dpi).

    Returns:
        The `Figure`.
    """
    fixed = {**_base_values(rows, [x, y]), "controller": controller}
    sel = _slice(rows, fixed)
    xs = sorted({r[x] for r in sel})
    ys = sorted({r[y] for r in sel})
    grid = np.full((len(ys), len(xs)), np.nan)
    for r in sel:
        v = r[field]
        grid[ys.index(r[y]), xs.index(r[x])] = np.nan if v is None else v
    fig = Figure(figsize=(5.6, 4.4))
    ax = fig.subplots()
    im = ax.imshow(grid * 100 if field.endswith("_rate") else grid, origin="lower", cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set_xlabel(x.replace("_", " "))
    ax.set_ylabel(y.replace("_", " "))
    for (j, i), v in np.ndenumerate(grid):
        if np.isfinite(v):
            ax.text(
                i,
                j,
                f"{100 * v:.1f}" if field.endswith("_rate") else f"{v:.3g}",
                ha="center",
                va="center",
                color="w",
                fontsize=8,
            )
    fig.colorbar(im, ax=ax, label=field.replace("_", " ") + (" (%)" if field.endswith("_rate") else ""))
    ax.set_title(f"{controller}: " + ", ".join(f"{k}={v}" for k, v in fixed.items() if k != "controller"), fontsize=9)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig
