"""The figure of a test-suite evaluation: success per suite and controller, failures stacked."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

FAILURE_COLOURS = {"collision": "#d62728", "out_of_bounds": "#9467bd", "timeout": "#ff7f0e", "numerical": "#7f7f7f"}
"""The colour of each failure kind's share in `suite_figure`."""


def suite_figure(rows: Sequence[Mapping], *, failures: Sequence[str] | None = None, title: str = "") -> Figure:
    """Success (bars with Wilson 95 % intervals) and stacked failure shares per suite and controller.

    Args:
        rows: `SuiteResult.rows`.
        failures: the failure kinds to stack, each a key of `FAILURE_COLOURS` with a
            `<kind>_rate` in every row (default: those of `FAILURE_COLOURS` the rows have,
            in its order).
        title: the figure's title.

    Returns:
        A `matplotlib.figure.Figure` (no pyplot involved): top, success % per suite
        with one bar per controller; bottom, the failure shares of each bar stacked.
    """
    if failures is None:
        failures = [f for f in FAILURE_COLOURS if rows and f"{f}_rate" in rows[0]]
    suites = list(dict.fromkeys(r["suite"] for r in rows))
    labels = list(dict.fromkeys(r["controller"] for r in rows))
    by = {(r["suite"], r["controller"]): r for r in rows}
    nl = max(len(labels), 1)
    width = 0.8 / nl
    fig = Figure(figsize=(max(7.0, 2.8 + 0.45 * len(suites) * nl), 7.5), layout="constrained")
    top, bottom = fig.subplots(2, 1)
    x = np.arange(len(suites), dtype=float)
    ticks, tick_labels, tallest = [], [], 0.0
    for j, label in enumerate(labels):
        xs, ys, err = [], [], [[], []]
        for i, s in enumerate(suites):
            r = by.get((s, label))
            if r is None:
                continue
            p = r["success_rate"]
            xs.append(x[i] + (j - (nl - 1) / 2) * width)
            ys.append(100 * p)
            err[0].append(100 * max(0.0, p - r["success_lo"]))
            err[1].append(100 * max(0.0, r["success_hi"] - p))
        top.bar(xs, ys, width, yerr=err, capsize=2, label=label)
        base = np.zeros(len(xs))
        for f in failures:
            h = np.array([100 * by[(s, label)][f"{f}_rate"] for s in suites if (s, label) in by])
            bottom.bar(
                xs,
                h,
                width * 0.95,
                bottom=base,
                color=FAILURE_COLOURS[f],
                label=f.replace("_", " ") if j == 0 else None,
            )
            base = base + h
        tallest = max(tallest, float(base.max(initial=0.0)))
        ticks += xs
        tick_labels += [label] * len(xs)
    top.set_xticks(x, suites)
    top.set_ylabel("success %")
    top.set_ylim(0, 105)
    top.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), title="controller")
    top.grid(axis="y", alpha=0.3)
    bottom.set_xticks(ticks, tick_labels, rotation=90, fontsize="small")
    bottom.set_xlim(top.get_xlim())
    bottom.set_ylim(0, max(1.0, 1.1 * tallest))
    bottom.set_ylabel("failures, % of episodes")
    bottom.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), title="failure")
    bottom.grid(axis="y", alpha=0.3)
    for i in range(1, len(suites)):
        bottom.axvline(i - 0.5, color="0.8", lw=0.8)
    fig.suptitle(title or "success and failures per suite (Wilson 95 % intervals)")
    return fig
