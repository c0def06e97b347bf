"""`jaxnav.env.NavEnv`: parity with `jaxnav.rollout`, gymnax conformance, rewards, bad inputs.

Parity: `NavEnv(base=TeacherController())` stepped with zero residuals is the rollout
with the teacher, step for step (positions, status, ending time), for the point mass
and the arm. With the teacher's turn as a held action (the turn fixed over each RK4
step, as any RL action is) the episode is the rollout's up to the local error of
holding the turn, which shrinks with `dt`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav

pytest.importorskip("gymnax")

from gymnax.wrappers import LogWrapper  # noqa: E402

from jaxnav.env import EnvParams, NavEnv, suite_pool  # noqa: E402

CFG = jaxnav.SimConfig(dt=0.1, v0=3.0, d_max=2.0, robot_radius=0.25, target_radius=1.0, steps=1, save_every=0)


def world(start, target, obstacles, k=2, size=(30.0, 25.0)):
    centers = np.zeros((k, 2))
    radii = np.ones(k)
    mask = np.zeros(k, bool)
    for j, (c, r) in enumerate(obstacles):
        centers[j], radii[j], mask[j] = c, r, True
    return jaxnav.make_workspaces(
        np.array(start, float),
        np.array(target, float),
        centers,
        radii,
        mask,
        size,
        robot_radius=0.25,
        target_radius=1.0,
    )


# The teacher turns around the disk at (10, 12.9): it lies 0.4 off the straight line.
POINT_WS = world((5.0, 12.5), (15.0, 12.5), [((10.0, 12.9), 1.5)])
SIDE_WS = world((25.0, 5.0), (10.0, 20.0), [((18.0, 12.0), 2.0), ((12.0, 8.0), 1.0)])
ARM = jaxnav.RPArm(r1=3.0, r_max=20.0, base=(15.0, 2.0))
ARM_WS = world((10.0, 10.0), (20.0, 10.0), [((15.0, 12.5), 1.0)])


def episode(env, params, n, policy=None):
    """`n` steps of `step_env` from a reset (no auto-reset): positions `[n + 1, 2]`, statuses `[n]`."""

    @jax.jit
    def run(key):
        _, s0 = env.reset_env(key, params)

        def body(s, _):
            obs = jaxnav.observe(
                env.position(s), s.scene.target, s.scene.centers, s.scene.radii, s.scene.mask,
                s.scene.robot_radius, s.scene.d_max, offset=s.scene.offset, size=s.scene.walls,
            )  # fmt: skip
            a = jnp.zeros((1,)) if policy is None else policy(obs)[None]
            _, s1, r, term, info = env.step_env(key, s, a, params)
            s1 = jax.tree.map(lambda x, y: jnp.where(s.sim.status == jaxnav.Status.TIMEOUT, x, y), s1, s)
            return s1, (env.position(s1), s1.sim.status, r)

        s_end, (pos, status, reward) = jax.lax.scan(body, s0, None, n)
        return jnp.concatenate([env.position(s0)[None], pos]), status, reward, s_end

    return run(jax.random.key(0))


@pytest.mark.parametrize("robot", [None, pytest.param(ARM, marks=pytest.mark.slow)], ids=["point", "arm"])
def test_residual_teacher_env_is_the_rollout_step_by_step(robot):
    ws = POINT_WS if robot is None else ARM_WS
    n = 700
    out = jaxnav.rollout(ws, jaxnav.TeacherController(), CFG.replace(steps=n, save_every=1), robot)
    assert int(out.status[0]) == jaxnav.Status.REACHED
    assert float(out.max_abs_eps[0]) > 0.3  # the teacher did turn
    env = NavEnv(ws, CFG, robot=robot, base=jaxnav.TeacherController())
    pos, status, _, s_end = episode(env, env.default_params, n)
    ref = np.asarray(out.positions[0])
    live = int(np.argmax(np.asarray(status) != jaxnav.Status.TIMEOUT)) + 2  # up to the ending step
    np.testing.assert_allclose(np.asarray(pos)[:live], ref[:live], rtol=0, atol=2e-5)
    assert int(s_end.sim.status) == int(out.status[0])
    np.testing.assert_allclose(float(s_end.sim.t_end), float(out.time[0]), rtol=1e-5)


@pytest.mark.slow
def test_held_teacher_turn_approaches_the_rollout_as_dt_shrinks():
    gaps = []
    for dt in (0.2, 0.1):
        n = int(round(50 / dt))
        cfg = CFG.replace(dt=dt)
        out = jaxnav.rollout(POINT_WS, jaxnav.TeacherController(), cfg.replace(steps=n, save_every=1))
        env = NavEnv(POINT_WS, cfg)
        pos, status, _, s_end = episode(env, env.default_params, n, policy=jaxnav.TeacherController())
        assert int(s_end.sim.status) == int(out.status[0]) == jaxnav.Status.REACHED
        m = min(int(np.argmax(np.asarray(status) != jaxnav.Status.TIMEOUT)), int(out.time[0] / dt) - 1)
        gaps.append(float(np.max(np.linalg.norm(np.asarray(pos)[:m] - np.asarray(out.positions[0])[:m], axis=-1))))
    assert 0 < gaps[1] < gaps[0] / 1.5, gaps  # holding the turn over a step is a first-order error
    assert gaps[1] < 0.2


def test_straight_action_follows_the_closed_form():
    ws = world((3.0, 5.0), (23.0, 5.0), [], k=1)
    env = NavEnv(ws, CFG)
    n = 200
    pos, status, reward, _ = episode(env, env.default_params, n)
    d = np.linalg.norm(np.asarray(pos) - np.array([23.0, 5.0]), axis=-1)
    t = np.arange(n + 1) * 0.1
    d0 = 20.0
    np.testing.assert_allclose(d, d0 / (1 + 3.0 * t / d0), rtol=1e-5)
    # Progress rewards telescope: their sum is the distance gained relative to d0.
    np.testing.assert_allclose(float(np.sum(reward)), (d0 - d[-1]) / d0, rtol=1e-4)


def test_rewards_of_success_and_collision():
    env = NavEnv(world((3.0, 5.0), (9.0, 5.0), [], k=1), CFG)
    p = env.default_params.replace(success_bonus=2.0)
    _, status, reward, s_end = episode(env, p, 150)
    end = int(np.argmax(np.asarray(status) == jaxnav.Status.REACHED))
    assert int(s_end.sim.status) == jaxnav.Status.REACHED
    d_end = float(s_end.sim.d)
    np.testing.assert_allclose(float(np.sum(reward[: end + 1])), (6.0 - d_end) / 6.0 + 2.0, rtol=1e-4)
    env = NavEnv(world((3.0, 5.0), (15.0, 5.0), [((9.0, 5.0), 1.5)]), CFG)  # a disk straight ahead
    _, status, reward, s_end = episode(env, env.default_params.replace(failure_penalty=3.0), 100)
    assert int(s_end.sim.status) == jaxnav.Status.COLLIDED
    end = int(np.argmax(np.asarray(status) == jaxnav.Status.COLLIDED))
    assert float(reward[end]) < -2.9 and float(reward[end]) > -3.0


def test_gymnax_conformance_shapes_dtypes_spaces():
    env = NavEnv(jaxnav.make_workspaces(*(np.stack([a[0]] * 3) for a in POINT_WS), robot_radius=0.25), CFG)
    p = env.default_params
    assert isinstance(p, EnvParams) and env.num_actions == 1
    obs, s = env.reset(jax.random.key(1), p)
    assert obs.shape == (4,) and obs.dtype == jnp.float32
    assert s.time.dtype == jnp.int32 and int(s.time) == 0 and int(s.limit) > 0
    assert bool(env.observation_space(p).contains(obs))
    a_space = env.action_space(p)
    a = a_space.sample(jax.random.key(2))
    assert a.shape == (1,) and a.dtype == jnp.float32 and bool(a_space.contains(a))
    assert bool(a_space.contains(jnp.array([math.pi / 2 - 1e-6]))) and not bool(a_space.contains(jnp.array([2.0])))
    obs2, s2, r, term, trunc, info = env.step(jax.random.key(3), s, a, p)
    assert obs2.shape == (4,) and obs2.dtype == jnp.float32
    assert r.shape == () and r.dtype == jnp.float32
    assert term.dtype == jnp.bool_ and trunc.dtype == jnp.bool_
    assert int(s2.time) == 1 and info["status"].dtype == jnp.int32
    assert bool(env.observation_space(p).contains(obs2))
    for enc, f in (("paper", 3), ("relative", 3)):
        e = NavEnv(POINT_WS, CFG, encoding=enc)
        o, _ = e.reset(jax.random.key(0), e.default_params)
        assert o.shape == (f,) and bool(e.observation_space().contains(o))


def test_auto_reset_on_termination_and_truncation():
    env = NavEnv(world((3.0, 5.0), (15.0, 5.0), [((9.0, 5.0), 1.5)]), CFG)
    p = env.default_params
    obs, s = env.reset(jax.random.key(0), p)
    step = jax.jit(env.step)
    for i in range(100):
        obs_new, s_new, r, term, trunc, info = step(jax.random.key(i), s, jnp.zeros((1,)), p)
        if term:
            break
        s = s_new
    assert bool(term) and int(info["status"]) == jaxnav.Status.COLLIDED
    assert int(s_new.time) == 0 and int(s_new.sim.status) == jaxnav.Status.TIMEOUT  # a fresh episode
    assert not np.allclose(np.asarray(info["final_observation"]), np.asarray(obs_new))
    np.testing.assert_array_equal(np.asarray(obs_new), np.asarray(env.reset(jax.random.key(0), p)[0]))
    # Truncation at max_steps_in_episode: the third step ends the episode.
    p3 = p.replace(max_steps_in_episode=3)
    _, s = env.reset(jax.random.key(0), p3)
    flags = []
    for i in range(3):
        _, s, _, term, trunc, _ = step(jax.random.key(i), s, jnp.zeros((1,)), p3)
        flags.append((bool(term), bool(trunc)))
    assert flags == [(False, False), (False, False), (False, True)] and int(s.time) == 0


def test_vmap_matches_single_steps_and_works_with_log_wrapper():
    env = NavEnv(jaxnav.Workspace(*(jnp.concatenate(c) for c in zip(POINT_WS, SIDE_WS))), CFG)
    p = env.default_params
    keys = jax.random.split(jax.random.key(1), 8)
    obs, s = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, p)
    assert obs.shape == (8, 4) and s.time.shape == (8,)
    actions = jnp.linspace(-1.0, 1.0, 8)[:, None]
    out = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, s, actions, p)
    for i in (0, 5):
        one = env.step(keys[i], jax.tree.map(lambda x, i=i: x[i], s), actions[i], p)
        np.testing.assert_allclose(np.asarray(out[0][i]), np.asarray(one[0]), rtol=1e-6)
        np.testing.assert_allclose(float(out[2][i]), float(one[2]), rtol=1e-5, atol=1e-8)
    log = LogWrapper(env)
    obs, ls = jax.vmap(log.reset, in_axes=(0, None))(keys, p)

    def body(c, k):
        ls = c
        _, ls, r, term, trunc, info = jax.vmap(log.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, 8), ls, jnp.zeros((8, 1)), p
        )
        return ls, info["returned_episode"]

    ls, ended = jax.jit(lambda ls: jax.lax.scan(body, ls, jax.random.split(jax.random.key(2), 30)))(ls)
    assert ended.shape == (30, 8) and ls.episode_lengths.shape == (8,)


def test_traced_params_change_without_recompiling():
    env = NavEnv(POINT_WS, CFG)
    step = jax.jit(env.step_env)
    _, s = env.reset(jax.random.key(0), env.default_params)
    for v0 in (3.0, 4.5):
        p = env.default_params.replace(v0=jnp.float32(v0))
        _, s1, *_ = step(jax.random.key(0), s, jnp.zeros((1,)), p)
    assert step._cache_size() == 1


def test_actions_are_clipped_to_half_pi():
    env = NavEnv(POINT_WS, CFG)
    p = env.default_params
    _, s = env.reset(jax.random.key(0), p)
    step = jax.jit(env.step_env)
    big = step(jax.random.key(0), s, jnp.array([10.0]), p)[0]
    edge = step(jax.random.key(0), s, jnp.array([math.pi / 2]), p)[0]
    np.testing.assert_array_equal(np.asarray(big), np.asarray(edge))
    scalar = step(jax.random.key(0), s, jnp.float32(math.pi / 2), p)[0]
    np.testing.assert_array_equal(np.asarray(scalar), np.asarray(edge))


@pytest.mark.slow
def test_suite_pool_and_from_suite():
    pool = suite_pool(["default-8", "dense-16"], 0, 4)
    assert pool.batch_size == 8 and pool.max_obstacles == 16
    env = NavEnv.from_suite("near-target", 0, 4)
    assert float(env.default_params.target_radius) == 0.5 and env.n_worlds == 4
    arm_env = NavEnv.from_config(jax.random.key(0), 4, robot=jaxnav.RPArm())
    obs, s = arm_env.reset(jax.random.key(0), arm_env.default_params)
    assert obs.shape == (4,) and arm_env.name == "jaxnav-arm-aware"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(robot="arm"), "robot"),
        (dict(encoding="polar"), "encoding"),
        (dict(horizon_factor=0.0), "horizon_factor"),
        (dict(horizon_factor=True), "horizon_factor"),
        (dict(base=3.0), "base"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(jaxnav.JaxnavError, match=match):
        NavEnv(POINT_WS, CFG, **kwargs)


def test_bad_worlds_are_refused():
    with pytest.raises(jaxnav.JaxnavError, match="Workspace"):
        NavEnv(tuple(POINT_WS), CFG)
    inside = POINT_WS._replace(start=jnp.array([[10.0, 12.9]]))  # the start inside the disk
    with pytest.raises(jaxnav.JaxnavError, match="start"):
        NavEnv(inside, CFG)
    with pytest.raises(jaxnav.JaxnavError, match="dt"):
        NavEnv(POINT_WS, CFG.replace(dt=-0.1))
    with pytest.raises(jaxnav.JaxnavError):
        NavEnv(POINT_WS, CFG, robot=jaxnav.RPArm(r1=3.0, r_max=2.0, base=(15.0, 2.0)))  # out of the arm's reach


def test_auto_reset_state_is_a_fresh_reset_with_the_same_key():
    # The environments whose world has a disk straight ahead collide together (a zero
    # turn), more of them than one chunk of the batched reset (8 of 24); the others, in
    # an open world far from the target, go on with their own episode.
    blocked = world((3.0, 5.0), (15.0, 5.0), [((5.5, 5.0), 1.5)])
    free = world((3.0, 5.0), (23.0, 20.0), [((20.0, 5.0), 1.0)])
    env = NavEnv(jaxnav.Workspace(*(jnp.concatenate(c) for c in zip(blocked, free))), CFG)
    p = env.default_params
    n = 24
    _, s = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(3), n), p)
    in_blocked = np.asarray(s.world) == 0
    assert 8 < in_blocked.sum() < n, in_blocked
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None, None)))
    fresh = jax.jit(jax.vmap(lambda k: env.reset(jax.random.split(k)[1], p)))  # gymnax's reset key
    for i in range(10):
        keys = jax.random.split(jax.random.key(100 + i), n)
        obs, s1, _, term, trunc, _ = step(keys, s, jnp.zeros((1,)), p)
        done = np.asarray(term | trunc)
        if done.any():
            break
        s = s1
    np.testing.assert_array_equal(done, in_blocked)
    obs_f, s_f = fresh(keys)
    for x, y in zip(jax.tree.leaves((obs, s1)), jax.tree.leaves((obs_f, s_f))):
        np.testing.assert_array_equal(np.asarray(x)[done], np.asarray(y)[done])
    assert np.all(np.asarray(s1.time)[done] == 0)
    np.testing.assert_array_equal(np.asarray(s1.time)[~done], np.asarray(s.time)[~done] + 1)


def _gymnax_step(env):
    """gymnax's own `Environment.step` (a reset for every environment) on `env`."""
    from gymnax.environments.environment import Environment

    return lambda k, s, a, p: Environment.step(env, k, s, a, p)


@pytest.mark.slow  # compiles gymnax's wrapper and ours; the auto-reset state is checked above
def test_auto_reset_step_is_gymnax_step_bit_for_bit():
    env = NavEnv(jaxnav.Workspace(*(jnp.concatenate(c) for c in zip(POINT_WS, SIDE_WS))), CFG)
    p = env.default_params.replace(max_steps_in_episode=3)  # truncations every third step
    n = 10
    _, s0 = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(1), n), p)
    actions = jnp.linspace(-1.5, 1.5, n)[:, None]

    def run(step):
        def body(s, k):
            out = jax.vmap(step, in_axes=(0, 0, 0, None))(jax.random.split(k, n), s, actions, p)
            return out[1], (out[0], out[2], out[3], out[4], out[5]["final_observation"])

        return jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(2), 8)))(s0)

    ours, ref = run(env.step), run(_gymnax_step(env))
    assert int(np.sum(np.asarray(ours[1][3]))) == 2 * n  # every environment truncated twice
    for x, y in zip(jax.tree.leaves(ours), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

    # Under a second vmap (seeds), with the step limit reached by one seed only.
    def two(step):
        return jax.jit(jax.vmap(jax.vmap(step, in_axes=(0, 0, 0, None)), in_axes=(0, 0, None, None)))

    s2 = jax.tree.map(lambda x, y: jnp.stack([x, y]), ours[0], s0)
    k2 = jax.random.split(jax.random.key(4), (2, n))
    out, out_ref = two(env.step)(k2, s2, actions, p), two(_gymnax_step(env))(k2, s2, actions, p)
    for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(out_ref)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
