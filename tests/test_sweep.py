"""Sweeps: one compilation per controller type, CSV/plots, resuming skips finished configurations."""

import csv

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.runs._sweep import expand_grid, sweep
from jaxnav.viz import plot_heatmap, plot_success_vs

CONTROLLERS = {"teacher": jaxnav.TeacherController(), "apf": jaxnav.APFController()}


def test_expand_grid_order_and_errors():
    pts = expand_grid({"a": [1, 2], "b": [3, 4, 5]})
    assert len(pts) == 6 and pts[0] == {"a": 1, "b": 3} and pts[1] == {"a": 1, "b": 4}
    with pytest.raises(jaxnav.JaxnavError, match="grid"):
        expand_grid({"a": []})


def test_sweep_compiles_once_per_controller_and_resumes(tmp_path):
    grid = {"n_obstacles": [2, 5], "d_max": [1.0, 2.0], "eps_max": [1.0, 1.5]}
    kw = dict(n=24, key=jax.random.key(0), steps=1024, chunk_size=24, progress=False)
    r = sweep(grid, CONTROLLERS, out_dir=tmp_path, **kw)
    assert len(r.rows) == 16
    assert r.compilations <= 2  # one per controller type, however many configurations
    with open(tmp_path / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 16 and {
        "success_rate",
        "success_ci95_lo",
        "success_ci95_hi",
        "collision_rate",
        "time_ratio_median",
        "d_max",
        "eps_max",
        "controller",
    } <= set(rows[0])
    # Values really change the results: d_max and eps_max matter for the teacher somewhere.
    teacher = [x for x in r.rows if x["controller"] == "teacher"]
    assert len({(x["min_clearance_median"]) for x in teacher}) > 1
    # A rerun with the same arguments skips everything and gives the same rows.
    r2 = sweep(grid, CONTROLLERS, out_dir=tmp_path, **kw)
    assert r2.rows == r.rows and r2.compilations == 0
    fig = plot_success_vs(r.rows, "n_obstacles", path=tmp_path / "s.png")
    assert fig is not None and (tmp_path / "s.png").stat().st_size > 5000
    plot_heatmap(r.rows, "d_max", "eps_max", "teacher", path=tmp_path / "h.png")
    assert (tmp_path / "h.png").stat().st_size > 5000


def test_sweep_equals_single_evaluations():
    grid = {"v0": [2.0, 3.0], "controller": ["teacher"]}
    r = sweep(grid, CONTROLLERS, n=16, key=jax.random.key(4), steps=1024, progress=False)
    ws = jaxnav.sample_workspaces(jax.random.key(4), 16)
    for row in r.rows:
        s = jaxnav.evaluate(ws, jaxnav.TeacherController(), jaxnav.SimConfig(v0=row["v0"], steps=1024))
        assert s.to_dict() == {k: row[k] for k in s.to_dict()}


def test_sweep_bad_grid():
    with pytest.raises(jaxnav.JaxnavError, match="no parameter"):
        sweep(
            {"eta": [1.0]},
            {"teacher": jaxnav.TeacherController()},
            n=4,
            key=jax.random.key(0),
            steps=64,
            progress=False,
        )
    with pytest.raises(jaxnav.JaxnavError, match="controller"):
        sweep({"controller": ["nope"]}, CONTROLLERS, n=4, key=jax.random.key(0), steps=64, progress=False)
    assert np.isfinite(1.0)
