"""Batched rollouts and evaluation: vmap against loops, determinism, early exit, chunking,
saved instants, freezing, TIMEOUT and NUMERICAL endings."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.sim._observe import FAR

S = jaxnav.Status
PER_EPISODE = ("status", "time", "path_length", "min_clearance", "final_distance", "max_abs_eps", "max_lyapunov_rise")


def assert_close(a, b, rtol=1e-6):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    if np.issubdtype(a.dtype, np.integer) or a.dtype == bool:
        np.testing.assert_array_equal(a, b)
    else:
        scale = np.max(np.abs(b[np.isfinite(b)]), initial=1.0)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


@pytest.fixture(scope="module")
def teacher_out(sampled_ws, cfg):
    return jaxnav.rollout(sampled_ws, jaxnav.TeacherController(), cfg)


def test_sampled_batch_has_varied_outcomes(teacher_out):
    """The batch used below is not trivial: it holds obstacles and both finished and running episodes."""
    status = np.asarray(teacher_out.status)
    assert np.any(status == S.REACHED)
    assert np.any(np.asarray(teacher_out.max_abs_eps) > 0)  # the teacher turned somewhere


def test_vmapped_rollout_equals_a_loop_of_single_rollouts(sampled_ws, cfg, teacher_out):
    ctl = jaxnav.TeacherController()
    singles = [jaxnav.rollout(sampled_ws[i], ctl, cfg) for i in range(sampled_ws.batch_size)]
    for name in ("positions", "eps", "d0", "t_star", *PER_EPISODE):
        looped = np.concatenate([np.asarray(getattr(o, name)) for o in singles])
        assert_close(getattr(teacher_out, name), looped)
    np.testing.assert_array_equal(np.asarray(singles[0].times), np.asarray(teacher_out.times))


def test_same_inputs_give_identical_bits(sampled_ws, cfg, teacher_out):
    again = jaxnav.rollout(sampled_ws, jaxnav.TeacherController(), cfg)
    for name in ("positions", "eps", *PER_EPISODE):
        np.testing.assert_array_equal(np.asarray(getattr(again, name)), np.asarray(getattr(teacher_out, name)))
    a = jaxnav.evaluate(sampled_ws, jaxnav.TeacherController(), cfg)
    b = jaxnav.evaluate(sampled_ws, jaxnav.TeacherController(), cfg)
    for name in a.episodes._fields:
        np.testing.assert_array_equal(getattr(a.episodes, name), getattr(b.episodes, name))
    assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())


def test_different_workspaces_give_different_rollouts(cfg, teacher_out):
    other = jaxnav.sample_workspaces(
        jax.random.key(7),
        8,
        jaxnav.WorkspaceConfig(n_obstacles=(0, 4), radius_range=(1.0, 2.5), min_start_target=8.0, target_radius=1.0),
    )
    out = jaxnav.rollout(other, jaxnav.TeacherController(), cfg)
    assert not np.array_equal(np.asarray(out.positions), np.asarray(teacher_out.positions))


def test_evaluate_matches_rollout_and_chunking_does_not_matter(sampled_ws, cfg, teacher_out):
    """`final_episode`'s early exit and the chunking/padding of `evaluate` change nothing."""
    whole = jaxnav.evaluate(sampled_ws, jaxnav.TeacherController(), cfg)
    np.testing.assert_array_equal(whole.episodes.status, np.asarray(teacher_out.status))
    for name in PER_EPISODE + ("d0", "t_star"):
        ref = np.asarray(getattr(teacher_out, name))
        if name == "min_clearance":  # the summary reports "no obstacle" as an infinite clearance
            ref = np.where(ref >= FAR / 2, np.inf, ref)
        assert_close(getattr(whole.episodes, name), ref)
    chunked = jaxnav.evaluate(sampled_ws, jaxnav.TeacherController(), cfg, chunk_size=3)  # 3 + 3 + 2 (padded)
    # Same statuses; floats may differ in the last bit, since XLA vectorises a 3-wide and an 8-wide
    # batch differently (the same chunk size always gives the same bits, which resuming relies on).
    np.testing.assert_array_equal(chunked.episodes.status, whole.episodes.status)
    for name in whole.episodes._fields:
        assert_close(getattr(chunked.episodes, name), getattr(whole.episodes, name))


def test_saved_instants_and_freezing(sampled_ws, cfg, teacher_out):
    out = teacher_out
    s = cfg.steps // cfg.save_every + 1
    assert out.positions.shape == (8, s, 2) and out.eps.shape == (8, s) and out.joints is None
    np.testing.assert_allclose(np.asarray(out.times), np.arange(s) * cfg.save_every * cfg.dt, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.positions[:, 0]), np.asarray(sampled_ws.start))
    pos = np.asarray(out.positions)
    ended = np.asarray(out.status) != S.TIMEOUT
    t = np.asarray(out.times)
    for i in np.flatnonzero(ended):
        after = t > float(out.time[i]) + float(cfg.dt) * cfg.save_every
        assert after.sum() > 1
        # Frozen: the state no longer changes once the episode has ended.
        np.testing.assert_array_equal(pos[i, after], np.broadcast_to(pos[i, -1], pos[i, after].shape))
    reached = np.asarray(out.status) == S.REACHED
    final = np.linalg.norm(pos[:, -1] - np.asarray(sampled_ws.target), axis=-1)
    np.testing.assert_allclose(final, np.asarray(out.final_distance), rtol=1e-5)
    assert np.all(final[reached] <= cfg.target_radius)
    assert np.all(np.asarray(out.time)[reached] <= cfg.steps * cfg.dt)


def test_saved_times_are_one_rounded_product_inside_and_outside_jit(free_ws, cfg):
    """`times[i] = float(i * every) * dt`: the step count is exact, the product with dt rounds once."""
    short = cfg.replace(dt=0.0137, steps=777, save_every=7)  # dt and the counts where reassociation rounds otherwise
    plain = np.asarray(jaxnav.rollout(free_ws, jaxnav.StraightController(), short).times)
    nested = np.asarray(jax.jit(lambda c: jaxnav.rollout(free_ws, jaxnav.StraightController(), c).times)(short))
    expected = (np.arange(777 // 7 + 1) * 7).astype(np.float32) * np.float32(0.0137)
    assert plain.dtype == nested.dtype == np.float32
    np.testing.assert_array_equal(plain, expected)
    np.testing.assert_array_equal(nested, expected)


def test_timeout_when_steps_are_too_short(free_ws, cfg):
    short = cfg.replace(steps=200, save_every=0)  # 10 s, well below every t*; keep only start and end
    out = jaxnav.rollout(free_ws, jaxnav.StraightController(), short)
    assert np.all(np.asarray(out.t_star) > 10.0)
    np.testing.assert_array_equal(np.asarray(out.status), S.TIMEOUT)
    np.testing.assert_allclose(np.asarray(out.time), 200 * cfg.dt, rtol=1e-6)
    final = np.asarray(out.final_distance)
    assert np.all(final > cfg.target_radius)
    # save_every = 0: S = 2, the start and the end.
    assert out.positions.shape == (4, 2, 2)
    np.testing.assert_allclose(np.asarray(out.times), [0.0, 200 * cfg.dt], rtol=1e-6)
    end = np.linalg.norm(np.asarray(out.positions[:, 1]) - np.asarray(free_ws.target), axis=-1)
    np.testing.assert_allclose(end, final, rtol=1e-5)
    s = jaxnav.summarize(jaxnav.Episodes.from_arrays(out._asdict(), float(cfg.target_radius)))
    assert s.timeout_rate == 1.0 and s.success_rate == 0.0 and math.isnan(s.time_ratio_median)
    # horizon_steps sizes a horizon from t* instead: factor 1.5 covers every episode.
    t_star = float(np.max(np.asarray(out.t_star)))
    steps = jaxnav.horizon_steps(free_ws, cfg, factor=1.5)
    assert steps % cfg.save_every == 0
    assert steps * cfg.dt >= 1.5 * t_star - 1e-6
    assert (steps - cfg.save_every) * cfg.dt < 1.5 * t_star


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NaNWhenHeadingLeft:
    """Returns NaN once a robot heading in -x comes closer than `d_nan` to its target."""

    d_nan: float = 5.0

    def __call__(self, obs):
        bad = (obs.u[0] < 0) & (obs.d < self.d_nan)
        return jnp.where(bad, jnp.nan, 0.0).astype(obs.d.dtype)


@pytest.fixture(scope="module")
def nan_ws():
    start = np.array([[5.0, 12.5], [25.0, 12.5], [5.0, 5.0], [25.0, 5.0]])
    target = np.array([[15.0, 12.5], [15.0, 12.5], [15.0, 5.0], [15.0, 5.0]])
    return jaxnav.make_workspaces(start, target, np.zeros((4, 0, 2)), np.zeros((4, 0)))


def test_numerical_status_is_provoked_and_contained(nan_ws, cfg):
    out = jaxnav.rollout(nan_ws, NaNWhenHeadingLeft(), cfg)
    np.testing.assert_array_equal(np.asarray(out.status), [S.REACHED, S.NUMERICAL, S.REACHED, S.NUMERICAL])
    # No non-finite state is ever stored, and the bad episodes stop where it happened.
    assert np.all(np.isfinite(np.asarray(out.positions)))
    for name in ("time", "path_length", "min_clearance", "final_distance"):
        assert np.all(np.isfinite(np.asarray(getattr(out, name)))), name
    fd = np.asarray(out.final_distance)
    assert np.all(fd[[1, 3]] < 5.0 + 0.5) and np.all(fd[[1, 3]] > 4.0)  # ended near d = 5 (d0 = 10)


def test_numerical_is_counted_without_poisoning_medians(nan_ws, cfg):
    s = jaxnav.evaluate(nan_ws, NaNWhenHeadingLeft(), cfg)
    assert s.numerical_rate == 0.5 and s.success_rate == 0.5
    ep = s.episodes
    ok = ep.status != S.NUMERICAL
    for name in ("time_ratio_median", "path_length_ratio_median", "final_distance_median"):
        assert math.isfinite(getattr(s, name)), name
    # Obstacle-free workspaces: the clearance is infinite, reported as NaN (JSON null), never as a placeholder.
    assert not math.isfinite(s.min_clearance_median) and s.to_dict()["min_clearance_median"] is None
    assert s.final_distance_median == pytest.approx(float(np.median(ep.final_distance[ok])))
    assert s.time_ratio_median == pytest.approx(1.0, abs=1e-4)  # the two clean, straight episodes
    assert s.path_length_ratio_median == pytest.approx(1.0, abs=1e-5)
    assert s.lyapunov_monotone_rate == 1.0
    d = s.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["numerical_rate"] == 0.5
