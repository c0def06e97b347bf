"""Drawing a figure leaves a notebook user's matplotlib backend and pyplot alone.

A fresh interpreter picks the `svg` backend (as a user would in a notebook), then calls
every figure entry point of the library, including the ones that save a file. After
that the backend must still be `svg` and `matplotlib.pyplot` must never have been
imported: the figures are `matplotlib.figure.Figure` objects, not pyplot state.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path

    import matplotlib
    matplotlib.use("svg")
    before = matplotlib.get_backend()

    import numpy as np
    import jaxnav
    from jaxnav import paper, viz
    from jaxnav.bench import plot_results
    from jaxnav.runs._suites import SuiteResult

    out = Path(sys.argv[1])
    cfg = jaxnav.SimConfig(save_every=10, steps=200)
    ws = paper.fig7_workspaces(cfg)
    runs = {"teacher": jaxnav.rollout(ws, jaxnav.TeacherController(), cfg)}
    arm = paper.fig9_arm()
    ws9 = paper.fig9_workspaces(cfg)
    arm_runs = {"teacher": jaxnav.rollout(ws9, jaxnav.TeacherController(), cfg, robot=arm)}
    figures = [
        viz.scenario_figure(ws, runs, cfg),
        viz.grid_figure(ws, runs, cfg),
        viz.plot_trajectories(ws, runs, cfg).figure,
        viz.plot_speed_lyapunov(ws, runs, cfg)[0].figure,
        viz.arm_figure(ws9, arm_runs, arm, cfg),
        viz.arm_grid_figure(ws9, arm_runs, arm, cfg),
        viz.plot_arm(ws9, arm_runs, arm, cfg).figure,
        viz.plot_joints(arm_runs, 0, arm=arm)[0].figure,
        viz.stall_figure(ws, runs, cfg),
    ]
    rows = [
        dict(controller=c, n_obstacles=k, d_max=d, success_rate=0.5, success_ci95=[0.4, 0.6])
        for c in ("a", "b") for k in (2, 4) for d in (1.0, 2.0)
    ]
    figures.append(viz.plot_success_vs(rows, "n_obstacles", path=out / "sv.png"))
    figures.append(viz.plot_heatmap(rows, "n_obstacles", "d_max", "a", path=out / "hm.png"))
    suite_rows = [
        dict(suite="s", controller=c, success_rate=0.6, success_lo=0.5, success_hi=0.7, collision_rate=0.2,
             out_of_bounds_rate=0.1, timeout_rate=0.05, numerical_rate=0.05)
        for c in ("a", "b")
    ]
    figures.append(viz.suite_figure(suite_rows))
    figures.append(SuiteResult.figure(type("R", (), {"rows": suite_rows})()))
    history = {"loss": list(np.linspace(1.0, 0.1, 20)), "grad_norm": list(np.linspace(2.0, 1.0, 20))}
    figures.append(viz.plot_finetune_history(history, out / "ft.png"))
    epochs = [dict(network="n", epoch=e, train_loss=1.0 / e, val_loss=1.5 / e) for e in (1, 2, 3)]
    figures.append(viz.plot_training_history(epochs, out / "train.png"))
    t = np.linspace(0.0, 1.0, 5)
    figures.append(viz.claims_figure(
        closed_form=(t, 1 - t / 2, 1 - t / 2), target_radius=0.5, closed_error=0.0,
        tiny_target=(t, 1 - t / 2, (1 - t / 2) ** 2), speed_ratio=1e-4, lyapunov=[(t, 1 - t / 2)],
        monotone_rate=1.0, rate_ratio=(t, np.cos(t), np.cos(t)), rate_error=0.0,
    ))
    stat = {"median": 2e6, "min": 1e6, "max": 3e6}
    scaling = [dict(batch=b, obstacles=b, steps=b, jax={"steps_per_s": stat}) for b in (1, 2)]
    res = dict(
        main={"jaxnav": {"steps_per_s": stat}},
        scaling={"batch": scaling, "obstacles": scaling, "steps": scaling},
        meta={"settings": {"batch": 2, "obstacles": 3}},
    )
    plot_results(res, out / "bench.png")
    figures.append(viz.benchmark_figure(res))
    for i, fig in enumerate(figures):
        viz.save_figure(fig, out / f"f{i}.png", dpi=30)
    print(json.dumps(dict(
        before=before,
        after=matplotlib.get_backend(),
        pyplot="matplotlib.pyplot" in sys.modules,
        figures=len(figures),
        types=sorted({type(f).__name__ for f in figures}),
    )))
    """
)


@pytest.mark.slow  # draws every figure once
def test_figures_leave_the_backend_and_pyplot_alone(tmp_path):
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path)],
        capture_output=True,
        text=True,
        env={**{k: v for k, v in os.environ.items() if k != "MPLBACKEND"}, "JAX_PLATFORMS": "cpu"},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    facts = json.loads(run.stdout.strip().splitlines()[-1])
    assert facts["before"] == facts["after"] == "svg"
    assert facts["pyplot"] is False, "a figure entry point imported matplotlib.pyplot"
    assert facts["types"] == ["Figure"]
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(pngs) == facts["figures"] + 5  # every figure, plus the five written by the entry points
    assert all((tmp_path / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)
