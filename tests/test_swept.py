"""Swept checks: collisions, exits and the target are judged along each step's segment.

A step moves the controlled point from one step end to the next; the integrator
judges every event on the straight segment between them, so a step that jumps
over an obstacle or through the target is not missed, whatever `dt`.
"""

from __future__ import annotations

import warnings

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

import jaxnav
from jaxnav.sim._integrate import _scene, _step_status, segment_disk_clearance2
from jaxnav.sim._robots import Aux

RT = 0.25
RTARGET = 1.0
CFG = jaxnav.SimConfig(robot_radius=RT, target_radius=RTARGET)
SIZE = (30.0, 25.0)

# -------------------------------------------------------------- float64 reference


def segment_clearance(p0, p1, centers, radii):
    """Float64 clearance `min_k min_l |o_k - x(l)| - r_k` over the segments `p0 -> p1`.

    Args:
        p0, p1: `[N, 2]` segment ends.
        centers: `[K, 2]`; radii: `[K]` (inflated radii).

    Returns:
        `[N]` the smallest clearance of each segment.
    """
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    s = p1 - p0  # [N, 2]
    a = np.asarray(centers, np.float64)[None] - p0[:, None]  # [N, K, 2]
    ss = np.sum(s * s, axis=-1)[:, None]  # [N, 1]
    lam = np.clip(np.sum(a * s[:, None], axis=-1) / np.where(ss > 0, ss, 1.0), 0.0, 1.0)  # [N, K]
    e = a - lam[..., None] * s[:, None]
    return np.min(np.sqrt(np.sum(e * e, axis=-1)) - np.asarray(radii, np.float64)[None], axis=-1)


def reached_paths_clearance(out, ws, cfg, extra=()):
    """Smallest float64 clearance of every REACHED path (saved every step) from the inflated obstacles.

    The last step is cut where it first crosses the target boundary, as the integrator does.

    Args:
        out: a `RolloutOutput` with `save_every = 1`.
        ws: its `Workspace`.
        cfg: its `SimConfig`.
        extra: `(centre, radius)` obstacles of the robot (the arm's base disk).

    Returns:
        A list of the clearances of the REACHED episodes.
    """
    pos = np.asarray(out.positions, np.float64)
    status = np.asarray(out.status)
    rt, rT = float(cfg.robot_radius), float(cfg.target_radius)
    result = []
    for b in np.flatnonzero(status == jaxnav.Status.REACHED):
        mask = np.asarray(ws.mask[b], bool)
        centers = np.asarray(ws.centers[b], np.float64)[mask]
        radii = np.asarray(ws.radii[b], np.float64)[mask] + rt
        for c, r in extra:
            centers = np.concatenate([centers, np.asarray(c, np.float64)[None]])
            radii = np.concatenate([radii, [r + rt]])
        if not len(radii):
            continue
        target = np.asarray(ws.target[b], np.float64)
        p = pos[b]
        # The step in which the episode ended: the first saved position that no longer moves
        # after it, or the first one inside the target disk.
        n = int(np.ceil(float(out.time[b]) / float(cfg.dt)))
        n = min(max(n, 1), p.shape[0] - 1)
        p0, p1 = p[: n - 1], p[1:n]
        last0, last1 = p[n - 1], p[n]
        # Cut the last segment at its first crossing of the target boundary.
        s = last1 - last0
        a = target - last0
        ss, bb, cc = s @ s, a @ s, a @ a - rT * rT
        disc = bb * bb - ss * cc
        if ss > 0 and disc >= 0:
            lam = np.clip((bb - np.sqrt(disc)) / ss, 0.0, 1.0)
            last1 = last0 + lam * s
        q0 = np.concatenate([p0, last0[None]])
        q1 = np.concatenate([p1, last1[None]])
        result.append(float(np.min(segment_clearance(q0, q1, centers, radii))))
    return result


# -------------------------------------------------------------- the segment-disk distance


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-10.0, 10.0), min_size=6, max_size=6),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
)
def test_segment_distance_matches_dense_sampling(v, u, w):
    p0 = np.array(v[0:2])
    p1 = np.array(v[2:4])
    o = np.array(v[4:6])
    lo, hi = min(u, w), max(u, w)
    with jax.enable_x64(True):
        got = float(
            segment_disk_clearance2(
                jnp.asarray([o[0] - p1[0]]),
                jnp.asarray([o[1] - p1[1]]),
                jnp.asarray(p1[0] - p0[0]),
                jnp.asarray(p1[1] - p0[1]),
                jnp.asarray(lo),
                jnp.asarray(hi),
            )[0]
        )
    tau = np.linspace(lo, hi, 20001)
    x = p1[None] - tau[:, None] * (p1 - p0)[None]
    dense = np.min(np.sum((o[None] - x) ** 2, axis=-1))
    # The exact minimum is never above the sampled one and at most one sample spacing below it.
    step = np.linalg.norm(p1 - p0) * (hi - lo) / 20000
    assert got <= dense + 1e-9
    assert np.sqrt(max(got, 0.0)) >= np.sqrt(dense) - step - 1e-9


def test_segment_distance_closed_forms():
    # A horizontal segment from (0, 0) to (4, 0) and centres above, before and behind it.
    p0, p1 = np.array([0.0, 0.0]), np.array([4.0, 0.0])
    o = np.array([[1.0, 3.0], [-3.0, 4.0], [7.0, -4.0], [4.0, 0.0]])
    got = segment_disk_clearance2(
        jnp.asarray(o[:, 0] - p1[0]), jnp.asarray(o[:, 1] - p1[1]), p1[0] - p0[0], p1[1] - p0[1]
    )
    np.testing.assert_allclose(np.asarray(got), [9.0, 25.0, 25.0, 0.0], rtol=1e-6)
    # A zero-length segment: the squared distance to its point.
    got = segment_disk_clearance2(jnp.asarray([3.0]), jnp.asarray([4.0]), 0.0, 0.0)
    np.testing.assert_allclose(np.asarray(got), [25.0])


# -------------------------------------------------------------- one step, built by hand


def _one_step(p0, p1, obstacles=(), target=(28.0, 12.5), limit=None):
    """`_step_status` of a point-mass step `p0 -> p1` in a hand-built workspace."""
    k = max(1, len(obstacles))
    centers = np.zeros((k, 2), np.float32)
    radii = np.ones((k,), np.float32)
    mask = np.zeros((k,), bool)
    for j, (c, r) in enumerate(obstacles):
        centers[j], radii[j], mask[j] = c, r, True
    ws1 = tuple(jnp.asarray(a) for a in (np.float32(p0), np.float32(target), centers, radii, mask, np.float32(SIZE)))
    scene = _scene(ws1, CFG, jaxnav.PointMass())
    p0, p1 = jnp.asarray(p0, jnp.float32), jnp.asarray(p1, jnp.float32)
    tgt = jnp.asarray(target, jnp.float32)
    clear = jnp.where(jnp.asarray(mask), jnp.linalg.norm(jnp.asarray(centers) - p1, axis=-1) - radii - RT, 1e9)
    aux = Aux(pos=p1, d=jnp.linalg.norm(tgt - p1), R=jnp.min(clear), eps=jnp.zeros(()))
    status, frac = _step_status(
        jaxnav.PointMass(), p1, jnp.zeros(2), aux, p0, jnp.linalg.norm(tgt - p0), scene, RTARGET
    )
    return int(status), float(frac)


S = jaxnav.Status


def test_step_jumping_over_an_obstacle_collides():
    # Both ends are 3 away from the disk's centre; the segment passes through it.
    assert _one_step((10.0, 12.5), (16.0, 12.5), [((13.0, 12.5), 1.0)]) == (S.COLLIDED, 1.0)
    # The same step with the obstacle beside the segment runs on.
    assert _one_step((10.0, 12.5), (16.0, 12.5), [((13.0, 15.0), 1.0)])[0] == S.TIMEOUT


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_grazing_both_sides_of_the_inflated_radius(side):
    # The segment passes at distance 1.25 + delta from the centre: the inflated radius is 1.25.
    for delta, expected in ((-1e-3, S.COLLIDED), (1e-3, S.TIMEOUT)):
        c = (13.0, 12.5 + side * (1.0 + RT + delta))
        assert _one_step((10.0, 12.5), (16.0, 12.5), [(c, 1.0)])[0] == expected, (side, delta)


def test_tangent_to_the_inflated_disk_is_not_a_collision():
    # Exactly tangent (clearance 0, representable): touching is not colliding, as at a step end.
    assert _one_step((10.0, 12.5), (16.0, 12.5), [((13.0, 11.0), 1.25 - RT)])[0] == S.TIMEOUT


def test_step_jumping_through_the_target_reaches_it_at_the_first_crossing():
    # Target at (20, 12.5), radius 1: the step 16 -> 24 crosses its boundary first at x = 19.
    status, frac = _one_step((16.0, 12.5), (24.0, 12.5), target=(20.0, 12.5))
    assert status == S.REACHED
    assert frac == pytest.approx(3.0 / 8.0, rel=1e-6)
    # A step that passes beside the target does not reach it.
    assert _one_step((16.0, 14.0), (24.0, 14.0), target=(20.0, 12.5))[0] == S.TIMEOUT


def test_step_ending_inside_the_target_keeps_the_distance_interpolation():
    # d goes from 4 to 0.5: the fraction is (4 - 1) / (4 - 0.5).
    status, frac = _one_step((16.0, 12.5), (19.5, 12.5), target=(20.0, 12.5))
    assert status == S.REACHED
    assert frac == pytest.approx(3.0 / 3.5, rel=1e-6)


def test_obstacle_then_target_in_one_step_collides():
    # The obstacle at x = 18 lies before the target's boundary at x = 19 along the segment.
    obstacles = [((18.0, 12.5), 0.5)]
    assert _one_step((16.0, 12.5), (24.0, 12.5), obstacles, target=(20.0, 12.5)) == (S.COLLIDED, 1.0)


def test_target_then_obstacle_in_one_step_reaches():
    # The target's boundary at x = 19 comes first; the obstacle at x = 23 lies beyond it.
    obstacles = [((23.0, 12.5), 0.5)]
    status, frac = _one_step((16.0, 12.5), (24.0, 12.5), obstacles, target=(20.0, 12.5))
    assert status == S.REACHED
    assert frac == pytest.approx(3.0 / 8.0, rel=1e-6)


def test_leaving_the_box_is_judged_at_the_cut_end():
    # The step ends outside the workspace; without the target on its way it is OUT_OF_BOUNDS...
    assert _one_step((26.0, 12.5), (31.0, 12.5), target=(20.0, 12.5))[0] == S.OUT_OF_BOUNDS
    # ...and with the target crossed first it is REACHED.
    assert _one_step((24.0, 12.5), (31.0, 12.5), target=(27.0, 12.5))[0] == S.REACHED


# -------------------------------------------------------------- whole rollouts


def _straight_step_ws(offset: float, radius: float = 1.0):
    """A workspace with an obstacle beside the midpoint of StraightController's first step at dt = 4."""
    start, target = np.array([2.0, 12.5]), np.array([28.0, 12.5])
    free = jaxnav.make_workspaces(start[None], target[None], np.zeros((1, 0, 2)), np.zeros((1, 0)))
    cfg = jaxnav.SimConfig(dt=4.0, steps=2, save_every=1)
    p1 = np.asarray(jaxnav.rollout(free, jaxnav.StraightController(), cfg).positions[0, 1], np.float64)
    mid = 0.5 * (start + p1)
    centre = mid + np.array([0.0, offset])
    ws = jaxnav.make_workspaces(
        start[None], target[None], centre[None, None], np.array([[radius]]), robot_radius=RT, target_radius=RTARGET
    )
    return ws, cfg, p1


def test_rollout_detects_a_step_over_an_obstacle():
    ws, cfg, p1 = _straight_step_ws(0.0)
    assert np.linalg.norm(p1 - np.array([2.0, 12.5])) > 2 * (1.0 + RT)  # the step is longer than the disk
    with pytest.warns(UserWarning, match="can cross a whole obstacle"):  # such a dt is what this test needs
        out = jaxnav.rollout(ws, jaxnav.StraightController(), cfg)
    assert int(out.status[0]) == S.COLLIDED
    assert float(out.time[0]) == pytest.approx(4.0)
    # Beside it, the episode runs on.
    ws, cfg, _ = _straight_step_ws(1.0 + RT + 0.01)
    with pytest.warns(UserWarning, match="can cross a whole obstacle"):
        assert int(jaxnav.rollout(ws, jaxnav.StraightController(), cfg).status[0]) == S.TIMEOUT


@pytest.mark.slow  # one compilation per dt
def test_straight_statuses_do_not_depend_on_dt():
    # The straight controller's path is the same segment at every dt, so its statuses must be too.
    ws = jaxnav.sample_workspaces(jax.random.key(0), 400)
    statuses = []
    for dt, factor in ((0.1, 1.2), (4.0, 3.0)):
        cfg = jaxnav.SimConfig(dt=dt, save_every=0)
        cfg = cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, factor=factor, multiple=1))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # dt = 4 warns: a step can cross an obstacle
            statuses.append(np.asarray(jaxnav.evaluate(ws, jaxnav.StraightController(), cfg).episodes.status))
    counts = np.bincount(statuses[0], minlength=6)
    assert counts[S.REACHED] > 0 and counts[S.COLLIDED] > 0 and counts[S.TIMEOUT] == 0
    np.testing.assert_array_equal(statuses[0], statuses[1])


@pytest.mark.slow
def test_straight_statuses_do_not_depend_on_dt_2000():
    ws = jaxnav.sample_workspaces(jax.random.key(0), 2000)
    statuses = []
    for dt in (0.1, 4.0):
        cfg = jaxnav.SimConfig(dt=dt, save_every=0)
        cfg = cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, multiple=1))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            statuses.append(np.asarray(jaxnav.evaluate(ws, jaxnav.StraightController(), cfg).episodes.status))
    np.testing.assert_array_equal(statuses[0], statuses[1])


def _controllers(tiny_net):
    from jaxnav.learn._netfile import load_mlp

    return {
        "teacher": jaxnav.TeacherController(),
        "apf": jaxnav.APFController(),
        "mlp": load_mlp(tiny_net)[0],
    }


# One step count for every dt (so each controller compiles once): 60 s at dt = 0.1.
STEPS = 600
WS_CFG = jaxnav.WorkspaceConfig(n_obstacles=(8, 8), min_start_target=10.0)


@pytest.fixture(scope="module")
def swept_ws():
    return jaxnav.sample_workspaces(jax.random.key(3), 32, WS_CFG)


@pytest.mark.parametrize("name", ["teacher", "apf", "mlp"])
def test_no_reached_path_passes_through_an_obstacle(name, tiny_net, swept_ws):
    ctl = _controllers(tiny_net)[name]
    reached = 0
    for dt in (0.1, 0.5, 2.0):
        cfg = jaxnav.SimConfig(dt=dt, steps=STEPS, save_every=1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            out = jaxnav.rollout(swept_ws, ctl, cfg)
        clear = reached_paths_clearance(out, swept_ws, cfg)
        reached += len(clear)
        # float32 steps: a penetration below 1e-4 is round-off, not a path through a disk.
        assert not clear or min(clear) > -1e-4, (name, dt, min(clear))
    if name != "mlp":  # the random network rarely gets anywhere
        assert reached > 0


@pytest.mark.slow  # the arm's rollouts at three dt; the point mass's are checked above
def test_arm_gripper_never_reaches_through_an_obstacle():
    arm = jaxnav.RPArm()
    ws = jaxnav.sample_workspaces(jax.random.key(4), 16, jaxnav.WorkspaceConfig(n_obstacles=(4, 4)), robot=arm)
    reached = 0
    for dt in (0.1, 0.5, 2.0):
        cfg = jaxnav.SimConfig(dt=dt, steps=STEPS, save_every=1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            out = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg, robot=arm)
        clear = reached_paths_clearance(out, ws, cfg, extra=[(arm.base, arm.r1)])
        reached += len(clear)
        assert not clear or min(clear) > -1e-4, (dt, min(clear))
    assert reached > 0


# -------------------------------------------------------------- the step-length warning


def test_largest_safe_dt_closed_form():
    # 2 (r + rt) / |v0|: 2 (1 + 0.25) / 3.
    assert jaxnav.sim.largest_safe_dt(3.0, 1.0, 0.25) == pytest.approx(2.5 / 3.0)
    assert jaxnav.sim.largest_safe_dt(-3.0, 1.0, 0.25) == pytest.approx(2.5 / 3.0)


def test_warning_at_a_large_dt_not_at_the_default():
    ws = jaxnav.sample_workspaces(jax.random.key(0), 4, jaxnav.WorkspaceConfig(n_obstacles=(2, 2)))
    small = float(np.min(np.asarray(ws.radii)))
    safe = jaxnav.sim.largest_safe_dt(3.0, small, RT)
    cfg = jaxnav.SimConfig(steps=2, save_every=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jaxnav.rollout(ws, jaxnav.StraightController(), cfg)  # dt = 0.1: no warning
        jaxnav.rollout(ws, jaxnav.StraightController(), cfg.replace(dt=safe))  # at the bound: none
    with pytest.warns(UserWarning, match=f"the largest safe dt is {safe:.4g} s"):
        jaxnav.rollout(ws, jaxnav.StraightController(), cfg.replace(dt=4.0))
    with pytest.warns(UserWarning, match="can cross a whole obstacle"):
        jaxnav.evaluate(ws, jaxnav.StraightController(), cfg.replace(dt=4.0))


def test_no_warning_under_tracing():
    ws = jaxnav.sample_workspaces(jax.random.key(0), 2, jaxnav.WorkspaceConfig(n_obstacles=(2, 2)))
    cfg = jaxnav.SimConfig(steps=2, save_every=1)

    def status(dt):
        return jaxnav.rollout(ws, jaxnav.StraightController(), cfg.replace(dt=dt)).status

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jax.jit(status)(4.0)


def test_cli_warns_in_one_line(capsys):
    from jaxnav.cli._common import warn_step_length

    wcfg = jaxnav.WorkspaceConfig(radius_range=(1.0, 2.5))
    warn_step_length(wcfg, jaxnav.SimConfig(dt=0.1))
    assert capsys.readouterr().err == ""
    warn_step_length(wcfg, jaxnav.SimConfig(dt=4.0))
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("jaxnav: warning: dt: ") and "the largest safe dt is 0.8333 s" in err
    # No obstacles, nothing to cross.
    warn_step_length(jaxnav.WorkspaceConfig(n_obstacles=(0, 0)), jaxnav.SimConfig(dt=4.0))
    assert capsys.readouterr().err == ""


def test_cli_prints_the_warning_once_before_the_work(tmp_path, capsys):
    from jaxnav.cli import _main as cli

    argv = ["evaluate", "--controller", "apf", "--n", "4", "--obstacles", "2:2", "--seed", "1"]
    argv += ["--dt", "4", "--steps", "20", "--out", str(tmp_path / "run")]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("jaxnav: warning:")]
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxnav: warning: dt: ") and "the largest safe dt is 0.8333 s" in lines[0]
    assert "UserWarning" not in err and err.count("can cross a whole obstacle") == 1
