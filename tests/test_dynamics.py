"""The obstacle-free dynamics against the paper's closed forms (Lemma 1, Claims 1-3, Theorem 1).

Without obstacles eq. (2)-(3) reduce to `d' = -|v0| d^2 / d0^2` on the start-target
segment, so `d(t) = d0 / (1 + |v0| t / d0)` and the target disk is entered at
`t* = d0 (d0 - rT) / (|v0| rT)`. Everything here is computed independently in
NumPy float64 from the inputs and compared with what the simulator reports.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxnav

F32_EPS = float(np.finfo(np.float32).eps)


def closed_form_d(d0, v0, t):
    return d0 / (1.0 + abs(v0) * t / d0)


def closed_form_t_star(d0, v0, r_target):
    return d0 * (d0 - r_target) / (abs(v0) * r_target)


@pytest.fixture(scope="module")
def straight(free_ws, cfg):
    return jaxnav.rollout(free_ws, jaxnav.StraightController(), cfg)


@pytest.fixture(scope="module")
def teacher(free_ws, cfg):
    return jaxnav.rollout(free_ws, jaxnav.TeacherController(), cfg)


def _geometry(ws):
    start = np.asarray(ws.start, float)
    target = np.asarray(ws.target, float)
    d0 = np.linalg.norm(target - start, axis=1)
    return start, target, d0


def _running(out):
    """[B, S] True at saved instants strictly before the episode ended."""
    return np.asarray(out.times, float)[None, :] < np.asarray(out.time, float)[:, None]


def test_obstacle_free_episodes_all_reach(straight, teacher):
    assert np.all(np.asarray(straight.status) == jaxnav.Status.REACHED)
    assert np.all(np.asarray(teacher.status) == jaxnav.Status.REACHED)
    assert np.all(np.asarray(teacher.max_abs_eps) == 0.0)


@pytest.mark.parametrize("which", ["straight", "teacher"])
def test_lemma1_positions_lie_on_the_start_target_segment(which, request, free_ws):
    out = request.getfixturevalue(which)
    start, target, d0 = _geometry(free_ws)
    pos = np.asarray(out.positions, float)
    u = (target - start) / d0[:, None]
    rel = pos - start[:, None]
    across = rel[..., 0] * u[:, None, 1] - rel[..., 1] * u[:, None, 0]
    along = np.einsum("bsk,bk->bs", rel, u) / d0[:, None]
    # float32 round-off of coordinates of size <= 30, accumulated over the steps.
    np.testing.assert_allclose(across, 0.0, atol=5e-5)
    assert np.all(along >= -1e-6) and np.all(along <= 1.0 + 1e-6)
    assert np.all(np.diff(along, axis=1) >= 0.0)
    # It really moved: the last saved point is past the target boundary, near the centre.
    assert np.all(along[:, -1] > 0.8)


def test_distance_matches_closed_form(straight, free_ws, cfg):
    _, target, d0 = _geometry(free_ws)
    t = np.asarray(straight.times, float)
    d = np.linalg.norm(np.asarray(straight.positions, float) - target[:, None], axis=-1)
    exact = closed_form_d(d0[:, None], float(cfg.v0), t[None, :])
    running = _running(straight)
    assert running.sum(axis=1).min() > 20  # many saved instants are compared
    # RK4 error is ~1e-10 here; what is left is float32 round-off (about 20 ulp seen).
    rel = np.abs(d - exact) / exact
    assert np.max(rel[running]) < 1e-5, np.max(rel[running])


def test_speed_and_lyapunov_strictly_decrease(straight, free_ws, cfg):
    """Claim 1 (d decreases), Claim 2 (v decreases), Theorem 1 (L = v^2/2 decreases)."""
    _, target, d0 = _geometry(free_ws)
    d = np.linalg.norm(np.asarray(straight.positions, float) - target[:, None], axis=-1)
    v = abs(float(cfg.v0)) * d**2 / d0[:, None] ** 2
    lyap = v**2 / 2
    running = _running(straight)
    pairs = running[:, 1:]  # both ends of the interval saved while running (or the final step)
    for series in (d, v, lyap):
        steps = np.diff(series, axis=1)
        assert np.all(steps[pairs] < 0)
    # At every single step the simulator saw L fall, never rise.
    assert np.all(np.asarray(straight.max_lyapunov_rise) < 0)
    # Claim 3: at the end the speed is a small fraction of v0 (v -> 0 at the centre).
    assert np.all(v[:, -1] < abs(float(cfg.v0)) * (float(cfg.target_radius) / d0) ** 2 * 1.01)


def test_entry_time_equals_t_star(straight, free_ws, cfg):
    _, _, d0 = _geometry(free_ws)
    t_star = closed_form_t_star(d0, float(cfg.v0), float(cfg.target_radius))
    np.testing.assert_allclose(np.asarray(straight.t_star, float), t_star, rtol=1e-6)
    # Linear interpolation within the step and float32 round-off of the position:
    # far below one step (a missing interpolation would be off by up to dt).
    dt = float(cfg.dt)
    tol = 1e-3 * dt + 1e-5 * t_star
    err = np.abs(np.asarray(straight.time, float) - t_star)
    assert np.all(err < tol), (err, tol)


def test_path_length_ratio_is_one(straight, free_ws, cfg):
    _, _, d0 = _geometry(free_ws)
    ratio = np.asarray(straight.path_length, float) / (d0 - float(cfg.target_radius))
    np.testing.assert_allclose(ratio, 1.0, atol=1e-5)


def test_evaluate_obstacle_free_summary(free_ws, cfg, straight):
    s = jaxnav.evaluate(free_ws, jaxnav.StraightController(), cfg)
    # Every episode ends long before the horizon, so evaluate's early exit is taken: same results.
    assert float(np.max(np.asarray(straight.time))) < 0.5 * cfg.steps * float(cfg.dt)
    for name in ("status", "time", "path_length", "final_distance", "max_lyapunov_rise"):
        np.testing.assert_array_equal(getattr(s.episodes, name), np.asarray(getattr(straight, name)))
    assert s.n == 4 and s.success_rate == 1.0
    np.testing.assert_allclose(s.episodes.path_length_ratio, 1.0, atol=1e-5)
    np.testing.assert_allclose(s.episodes.time_ratio, 1.0, atol=1e-5)
    assert abs(s.path_length_ratio_median - 1.0) < 1e-5
    assert abs(s.time_ratio_median - 1.0) < 1e-5
    assert s.lyapunov_monotone_rate == 1.0
    assert s.final_distance_median <= float(cfg.target_radius)


def test_teacher_without_obstacles_is_the_straight_law(straight, teacher):
    np.testing.assert_allclose(np.asarray(teacher.positions), np.asarray(straight.positions), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(teacher.status), np.asarray(straight.status))


# ---------------------------------------------------------------- float64


H = 1.0  # coarsest step of the convergence study
STEPS64 = 160  # one compilation for every dt: steps and save_every are static, dt is traced
SAVE64 = 10
D0_64 = np.array([20.0, 14.0])


@pytest.fixture(scope="module")
def x64_runs():
    """Obstacle-free float64 rollouts at dt = H, H/2, H/4, H/8, plus an evaluate and a sample."""
    start = np.array([[5.0, 5.0], [20.0, 3.0]])
    direction = np.array([[1.0, 0.0], [-0.6, 0.8]])
    target = start + D0_64[:, None] * direction
    res = {}
    with jax.enable_x64(True):
        ws = jaxnav.make_workspaces(start, target, np.zeros((2, 0, 2)), np.zeros((2, 0)))
        res["ws_dtype"] = ws.start.dtype
        cfg = jaxnav.SimConfig(dt=H, steps=STEPS64, v0=3.0, target_radius=0.5, save_every=SAVE64)
        runs = []
        for level in range(4):
            out = jaxnav.rollout(ws, jaxnav.StraightController(), cfg.replace(dt=H / 2**level))
            runs.append(out)
        res["runs"] = runs
        res["summary"] = jaxnav.evaluate(ws, jaxnav.StraightController(), cfg.replace(dt=H / 4))
        res["sampled"] = jaxnav.sample_workspaces(jax.random.key(3), 4, jaxnav.WorkspaceConfig(n_obstacles=(1, 2)))
    res["target"] = target
    return res


def test_float64_end_to_end_dtypes(x64_runs):
    assert x64_runs["ws_dtype"] == np.float64
    out = x64_runs["runs"][0]
    for name in ("positions", "eps", "times", "time", "path_length", "min_clearance", "final_distance", "t_star"):
        assert getattr(out, name).dtype == np.float64, name
    ep = x64_runs["summary"].episodes
    for name in ("time", "path_length", "final_distance", "time_ratio", "path_length_ratio"):
        assert getattr(ep, name).dtype == np.float64, name
    sampled = x64_runs["sampled"]
    assert sampled.start.dtype == np.float64 and sampled.centers.dtype == np.float64
    # Not merely cast: float64 resolves the closed form far below float32 round-off.
    t = np.asarray(x64_runs["runs"][3].times)
    d = np.linalg.norm(np.asarray(x64_runs["runs"][3].positions) - x64_runs["target"][:, None], axis=-1)
    rel = np.abs(d - closed_form_d(D0_64[:, None], 3.0, t[None])) / d
    assert rel.max() < 1e-7  # RK4 error at dt = H/8 (~3e-9); float32 alone gives ~3e-6


def test_rollout_converges_at_order_four_in_float64(x64_runs):
    """Error of d at the common time T = 20 H as dt halves: slope ~4 (classical RK4)."""
    t_common = 20 * H
    errors = []
    for level, out in enumerate(x64_runs["runs"]):
        dt = H / 2**level
        idx = round(t_common / (dt * SAVE64))
        assert abs(float(out.times[idx]) - t_common) < 1e-12
        assert np.all(np.asarray(out.time) >= t_common)  # still running at T (the horizon at H/8)
        d = np.linalg.norm(np.asarray(out.positions[:, idx]) - x64_runs["target"], axis=-1)
        errors.append(np.abs(d - closed_form_d(D0_64, 3.0, t_common)))
    errors = np.array(errors)  # [level, B]
    assert np.all(errors[-1] > 1e-13)  # still above float64 round-off
    slopes = np.log2(errors[:-1] / errors[1:])
    assert np.all((slopes > 3.6) & (slopes < 4.4)), slopes
