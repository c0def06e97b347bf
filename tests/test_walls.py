"""Walls as obstacles (`SimConfig(walls=True)`), target-aware turning and the aware encoding."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import Status
from jaxnav.learn._data import features_at
from jaxnav.learn._mlp import FEATURE_NAMES, encode
from jaxnav.learn._nn import Net, init_mlp
from jaxnav.sim._observe import FAR, observe


def _empty(start, target, size=(30.0, 25.0)):
    """One workspace with no obstacle (a single masked slot)."""
    return jaxnav.make_workspaces(start, target, np.zeros((0, 2)), np.zeros((0,)), size=size)


def _mlp(encoding, key=0, width=6):
    n_in = len(FEATURE_NAMES[encoding])
    k1, k2 = jax.random.split(jax.random.key(key))
    ones = jnp.ones((n_in,))
    nets = [Net(init_mlp(k, (n_in, width, 1)), jnp.zeros((n_in,)), ones) for k in (k1, k2)]
    return jaxnav.MLPController(ann1=nets[0], ann2=nets[1], encoding=encoding)


def test_observe_sees_each_wall_with_its_normal():
    size = jnp.array([30.0, 25.0])
    centers, radii, mask = jnp.full((1, 2), -1e4), jnp.ones((1,)), jnp.zeros((1,), bool)
    cases = {  # position -> (clearance, direction to the wall)
        (0.75, 12.5): (0.5, (-1.0, 0.0)),
        (15.0, 0.6): (0.35, (0.0, -1.0)),
        (29.0, 12.5): (0.75, (1.0, 0.0)),
        (15.0, 24.4): (0.35, (0.0, 1.0)),
    }
    for pos, (clear, w) in cases.items():
        obs = observe(jnp.array(pos), jnp.array([15.0, 12.5]), centers, radii, mask, 0.25, 2.0, size=size)
        np.testing.assert_allclose(float(obs.R), clear, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(obs.w), w, atol=1e-6)
        assert obs.clearance.shape == (5,) and obs.away.shape == (5, 2)
        np.testing.assert_allclose(float(obs.clearance.min()), clear, rtol=1e-5)
        # `away` of each wall points back into the workspace
        np.testing.assert_allclose(np.asarray(obs.away[1:]), -np.array([[-1, 0], [0, -1], [1, 0], [0, 1]]), atol=1e-6)
        plain = observe(jnp.array(pos), jnp.array([15.0, 12.5]), centers, radii, mask, 0.25, 2.0)
        assert float(plain.R) == FAR


def test_a_disk_nearer_than_every_wall_stays_the_nearest_obstacle():
    pos, target = jnp.array([1.0, 12.5]), jnp.array([20.0, 12.5])
    centers, radii, mask = jnp.array([[2.5, 12.5]]), jnp.array([1.0]), jnp.ones((1,), bool)
    obs = observe(pos, target, centers, radii, mask, 0.25, 2.0, size=jnp.array([30.0, 25.0]))
    np.testing.assert_allclose(float(obs.R), 0.25, rtol=1e-5)  # the disk: 1.5 - 1 - 0.25, the wall: 0.75
    np.testing.assert_allclose(np.asarray(obs.w), [1.0, 0.0], atol=1e-6)


WALL_CONTROLLERS = {
    "teacher": jaxnav.TeacherController(),
    "teacher-aware": jaxnav.TeacherController(target_aware=True),
    "apf": jaxnav.APFController(),
    "mlp-relative": _mlp("relative"),
    "mlp-aware": _mlp("aware"),
}
# Each pair compiles a kernel of its own. The default run covers the rules and a network's inputs
# on the point robot and the arm's walls with the teacher; APF's pushes from the walls, summed in
# the reduction, are checked against the array sums in test_fastpath.py. The other pairs run
# with `-m slow`.
DEFAULT_PAIRS = {("point", "teacher"), ("point", "mlp-aware"), ("arm", "teacher")}


@pytest.mark.parametrize(
    "robot, controller",
    [
        pytest.param(
            robot,
            ctl,
            id=f"{robot_id}-{name}",
            marks=[] if (robot_id, name) in DEFAULT_PAIRS else [pytest.mark.slow],
        )
        for robot_id, robot in (("point", None), ("arm", jaxnav.RPArm()))
        for name, ctl in WALL_CONTROLLERS.items()
    ],
)
def test_every_controller_and_robot_sees_the_walls(controller, robot):
    # Near the left wall, heading along it and a little towards it; no disk anywhere.
    start, target = ([1.4, 8.0], [1.2, 22.0]) if robot is None else ([6.0, 1.4], [20.0, 1.2])
    ws = _empty(start, target)
    cfg = jaxnav.SimConfig(steps=20, save_every=1)
    plain = jaxnav.rollout(ws, controller, cfg, robot)
    walled = jaxnav.rollout(ws, controller, cfg.replace(walls=True), robot)
    assert not np.allclose(np.asarray(walled.eps[0]), np.asarray(plain.eps[0]))  # the wall changes the turn
    assert not np.allclose(np.asarray(walled.positions[0, -1]), np.asarray(plain.positions[0, -1]))
    if not isinstance(controller, jaxnav.MLPController):  # a random network may turn either way
        start_x = ws.start[0, 0] if robot is None else ws.start[0, 1]
        end = walled.positions[0, -1, 0] if robot is None else walled.positions[0, -1, 1]
        assert float(end) > float(start_x) - 0.3  # turned away from the wall, not into it


@dataclasses.dataclass(frozen=True)
class _Orbit:
    """Always turns by pi/2: `d` stays constant, the robot circles the target."""

    def __call__(self, obs):
        return jnp.full_like(obs.d, math.pi / 2)


jax.tree_util.register_dataclass(_Orbit, data_fields=[], meta_fields=[])


def test_leaving_the_workspace_is_out_of_bounds_with_walls_too():
    ws = _empty([5.0, 20.5], [5.0, 12.5])  # the orbit of radius 8 crosses x = 0
    cfg = jaxnav.SimConfig(steps=4000, save_every=0)
    for walls in (False, True):
        s = jaxnav.evaluate(ws, _Orbit(), cfg.replace(walls=walls))
        assert Status(int(s.episodes.status[0])) == Status.OUT_OF_BOUNDS
        assert float(s.episodes.min_clearance[0]) >= FAR  # walls never enter the obstacle clearance


def _stall_world():
    ws = jaxnav.make_workspaces([5.0, 12.5], [20.0, 12.5], [[23.0, 12.5]], [1.5], robot_radius=0.2, target_radius=0.5)
    cfg = jaxnav.SimConfig(robot_radius=0.2, target_radius=0.5, v0=4.0, save_every=10)
    return ws, cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, factor=2))


def test_paper_rules_stall_before_a_target_in_front_of_an_obstacle():
    ws, cfg = _stall_world()
    out = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg)
    assert Status(int(out.status[0])) == Status.TIMEOUT
    d_end = float(out.final_distance[0])
    assert 0.6 < d_end < 0.8  # stopped short of the target disk (radius 0.5)
    assert float(out.max_lyapunov_rise[0]) <= 1e-6  # L never rose ...
    d = np.linalg.norm(np.asarray(out.positions[0]) - np.asarray(ws.target[0]), axis=-1)
    half = d.shape[0] // 2
    assert np.ptp(d[half:]) < 1e-3  # ... but stays flat above zero: d, and so L = v^2/2, stop falling
    assert float(out.max_abs_eps[0]) > 1.5  # the turn tends to pi/2


def test_target_aware_rules_reach_the_same_target():
    ws, cfg = _stall_world()
    for walls in (False, True):
        out = jaxnav.rollout(ws, jaxnav.TeacherController(target_aware=True), cfg.replace(walls=walls))
        assert Status(int(out.status[0])) == Status.REACHED


def test_target_aware_turns_only_for_obstacles_nearer_than_the_target():
    centers, radii, mask = jnp.array([[10.0, 12.5]]), jnp.array([1.0]), jnp.ones((1,), bool)
    paper, aware = jaxnav.TeacherController(), jaxnav.TeacherController(target_aware=True)
    for target_x, nearer in ((20.0, True), (8.4, False)):  # R = 0.75 at x = 8; d = 12 or 0.4
        obs = observe(jnp.array([8.0, 12.4]), jnp.array([target_x, 12.5]), centers, radii, mask, 0.25, 2.0)
        assert float(paper(obs)) != 0.0
        assert (float(aware(obs)) != 0.0) == nearer
        assert float(aware.direction(obs)) == (float(paper.direction(obs)) if nearer else 0.0)


def test_aware_encoding_adds_the_target_distance():
    obs = observe(
        jnp.array([3.0, 4.0]),
        jnp.array([6.0, 8.0]),
        jnp.array([[10.0, 10.0]]),
        jnp.ones((1,)),
        jnp.ones((1,), bool),
        0.25,
        2.0,
    )
    x = encode(obs, "aware")
    assert x.shape == (4,)
    np.testing.assert_allclose(np.asarray(x[:3]), np.asarray(encode(obs, "relative")), rtol=1e-6)
    np.testing.assert_allclose(float(x[3]), 5.0, rtol=1e-6)


def test_aware_networks_save_load_and_refuse_the_wrong_width(tmp_path):
    ctl = _mlp("aware")
    path = tmp_path / "aware.npz"
    jaxnav.save_mlp(path, ctl)
    back = jaxnav.load_mlp(path)[0]
    assert back.encoding == "aware" and back.ann1.sizes[0] == 4
    obs = observe(jnp.array([3.0, 4.0]), jnp.array([20.0, 8.0]), jnp.array([[6.0, 4.5]]), jnp.ones((1,)),
                  jnp.ones((1,), bool), 0.25, 2.0)  # fmt: skip
    assert float(back(obs)) == float(ctl(obs))
    # A 3-input network cannot be given the 4-feature encoding: refused when built.
    with pytest.raises(jaxnav.JaxnavError, match="3 inputs, need 4"):
        dataclasses.replace(_mlp("relative"), encoding="aware")


def test_demonstrations_record_the_target_distance_and_see_walls():
    key = jax.random.key(3)
    ds = jaxnav.teacher_demonstrations(key, 4, no_turn_share=None)
    assert np.all(np.isfinite(ds.d)) and np.all(ds.d > 0)
    assert ds.inputs("aware").shape == (ds.n, 4)
    ws1 = tuple(a[0] for a in _empty([0.75, 12.5], [20.0, 12.5]))
    for walls, R in ((False, FAR), (True, 0.5)):
        f = features_at(jnp.array([0.75, 12.5]), ws1, jaxnav.SimConfig(walls=walls), jaxnav.TeacherController())
        np.testing.assert_allclose(float(f["R"]), R, rtol=1e-6)
        np.testing.assert_allclose(float(f["d"]), 19.25, rtol=1e-6)


def test_walls_must_be_a_bool():
    with pytest.raises(jaxnav.JaxnavError, match="walls"):
        jaxnav.SimConfig(walls=1).validate()
