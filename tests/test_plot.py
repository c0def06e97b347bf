"""Figures and the Fig. 7 scenarios.

One teacher rollout over both scenarios at once (a `B = 2` batch) is shared by
the tests, so the module compiles a rollout only once.
"""

from __future__ import annotations

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest

import jaxnav
from jaxnav import paper, viz as plot
from jaxnav.runs import _io as io
from jaxnav.sim._status import Status
from jaxnav.viz import _style as viz_style

CFG = jaxnav.SimConfig(dt=0.1, v0=3.0, d_max=2.0, robot_radius=0.25, target_radius=1.0, save_every=5)

# What jaxnav/paper/_scenarios.py's docstring documents; the scenario data must stay where documented.
DOCUMENTED = {
    "fig7a": (
        (4, 19),
        (28.5, 17),
        [(10, 18.3, 2.0), (17, 17.2, 1.6), (22.5, 19.2, 1.8), (13, 11, 2.5), (24, 8, 2.0), (7, 5, 1.5)],
    ),
    "fig7b": (
        (25, 22),
        (7, 10.5),
        [(20, 18.2, 2.0), (14.8, 16.2, 1.8), (11.5, 12.6, 1.2), (6, 19, 2.2), (25, 10, 2.5), (16, 5, 1.8)],
    ),
}


@pytest.fixture(scope="module")
def fig7():
    """Both scenarios as one batch, the horizon sized from t*, and the teacher's rollout."""
    ws = paper.fig7_workspaces(CFG)
    cfg = CFG.replace(steps=jaxnav.horizon_steps(ws, CFG, factor=2.0))
    return ws, cfg, jaxnav.rollout(ws, jaxnav.TeacherController(), cfg)


def _check_png(path, min_bytes: int = 20_000, min_shape=(300, 400)):
    assert path.exists()
    assert path.stat().st_size > min_bytes
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= min_shape[0] and img.shape[1] >= min_shape[1]
    assert img[..., :3].std() > 0.05  # not a blank canvas
    return img


def _segment_clearance(start, target, center, radius, rt):
    """Smallest clearance `|x - o| - r - rt` along the straight segment start -> target."""
    a, b, o = (np.asarray(v, float) for v in (start, target, center))
    s = np.clip(np.dot(o - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(a + s * (b - a) - o) - radius - rt)


# ----------------------------------------------------------------------------- scenarios


def test_scenarios_are_where_documented():
    scenarios = paper.fig7_scenarios(CFG)
    assert list(scenarios) == ["fig7a", "fig7b"] == list(paper.FIG7)
    for name, (start, target, obstacles) in DOCUMENTED.items():
        s = scenarios[name]
        assert s.workspace.batch_size == 1
        np.testing.assert_allclose(np.asarray(s.workspace.start)[0], start)
        np.testing.assert_allclose(np.asarray(s.workspace.target)[0], target)
        mask = np.asarray(s.workspace.mask)[0]
        got = np.c_[np.asarray(s.workspace.centers)[0][mask], np.asarray(s.workspace.radii)[0][mask]]
        np.testing.assert_allclose(got, obstacles, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(s.workspace.size)[0], (30, 25))
        assert s.obstacles == paper.FIG7[name]["obstacles"] and s.caption


def test_batch_matches_the_single_scenarios():
    ws = paper.fig7_workspaces(CFG)
    assert ws.batch_size == 2
    for i, s in enumerate(paper.fig7_scenarios(CFG).values()):
        for a, b in zip(ws[i], s.workspace):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("name", list(DOCUMENTED))
def test_straight_line_would_collide(name):
    start, target, obstacles = DOCUMENTED[name]
    clearances = [_segment_clearance(start, target, (x, y), r, CFG.robot_radius) for x, y, r in obstacles]
    assert min(clearances) < 0, clearances


def test_teacher_reaches_the_target_in_both_scenarios(fig7):
    ws, cfg, out = fig7
    np.testing.assert_array_equal(np.asarray(out.status), [Status.REACHED, Status.REACHED])
    assert np.all(np.asarray(out.min_clearance) > 0)
    # A detour, not the straight line: the path is longer than the straight distance.
    assert np.all(np.asarray(out.path_length) > np.asarray(out.d0) - cfg.target_radius + 0.5)


# ----------------------------------------------------------------------------- helpers


def test_speed_from_positions_is_eq2():
    target = np.array([10.0, 0.0])
    positions = np.array([[0.0, 0.0], [5.0, 0.0], [9.0, 0.0]])
    v = plot.speed_from_positions(positions, target, v0=-2.0)
    np.testing.assert_allclose(v, [2.0, 2.0 * 0.25, 2.0 * 0.01])


def test_valid_steps_stops_at_the_end_of_the_episode(fig7):
    _, _, out = fig7
    for b in range(2):
        n = viz_style.valid_steps(out, b)
        times = np.asarray(out.times)
        assert times[n - 1] >= float(out.time[b]) and (n == 1 or times[n - 2] < float(out.time[b]))


# ----------------------------------------------------------------------------- figures


def test_plot_functions_return_axes_and_figures(fig7):
    ws, cfg, out = fig7
    ax = plot.plot_trajectories(ws, out, cfg, index=1)
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() and ax.get_ylabel() and ax.get_legend() is not None
    ax_v, ax_l = plot.plot_speed_lyapunov(ws, {"teacher": out}, cfg, index=0)
    assert "v" in ax_v.get_ylabel() and "L" in ax_l.get_ylabel() and "t" in ax_l.get_xlabel()
    # The drawn L is v^2/2 of the drawn v.
    v = ax_v.get_lines()[0].get_ydata()
    np.testing.assert_allclose(ax_l.get_lines()[0].get_ydata(), 0.5 * v**2, rtol=1e-6)
    assert v[0] == pytest.approx(cfg.v0)
    plt.close("all")


def test_scenario_figure_png(fig7, tmp_path):
    ws, cfg, out = fig7
    fig = plot.scenario_figure(ws, {"teacher": out}, cfg, index=0, title="Fig. 7" + paper.FIG7["fig7a"]["caption"])
    assert len(fig.axes) == 3
    img = _check_png(io.save_figure(fig, tmp_path / "fig7a.png", dpi=80))
    assert img.shape[1] > img.shape[0]  # the wide layout
    plt.close(fig)


def test_grid_figure_compares_controllers(fig7, tmp_path):
    ws, cfg, out = fig7
    fig = plot.grid_figure(ws, {"teacher": out, "again": out}, cfg, title="both")
    assert len(fig.axes) == 4  # two workspaces, v(t), L(t)
    _check_png(io.save_figure(fig, tmp_path / "grid.png", dpi=60))
    plt.close(fig)
