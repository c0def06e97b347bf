"""The RP arm of eq. (4): kinematics, joint space against Cartesian space, statuses, input checks."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import Status


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ConstantTurn:
    """Always turns by `eps` (pi/2 makes the gripper circle the target)."""

    eps: float = math.pi / 2

    def __call__(self, obs):
        return jnp.full_like(obs.d, self.eps)


def _with_base_obstacle(ws: jaxnav.Workspace, arm: jaxnav.RPArm) -> jaxnav.Workspace:
    """The same workspaces with the arm's singularity disk as an ordinary obstacle."""
    b = ws.batch_size
    base = jnp.broadcast_to(jnp.asarray(arm.base, ws.centers.dtype), (b, 1, 2))
    return ws._replace(
        centers=jnp.concatenate([ws.centers, base], axis=1),
        radii=jnp.concatenate([ws.radii, jnp.full((b, 1), arm.r1, ws.radii.dtype)], axis=1),
        mask=jnp.concatenate([ws.mask, jnp.ones((b, 1), bool)], axis=1),
    )


def test_eq4_is_the_jacobian_inverse_of_the_forward_kinematics():
    with jax.enable_x64(True):
        arm = jaxnav.RPArm(r1=3.0, r_max=20.0, base=(1.5, -2.0))
        key = jax.random.key(0)
        for i in range(20):
            k1, k2, k3 = jax.random.split(jax.random.fold_in(key, i), 3)
            state = jnp.stack(
                [
                    jax.random.uniform(k1, (), minval=0.0, maxval=20.0),
                    jax.random.uniform(k2, (), minval=-math.pi, maxval=math.pi),
                ]
            )
            vel = jax.random.normal(k3, (2,))
            jac = jax.jacfwd(arm.position)(state)
            expected = jnp.linalg.solve(jac, vel)
            np.testing.assert_allclose(arm.state_velocity(state, vel), expected, rtol=1e-12, atol=1e-12)
            # and the forward kinematics inverts init_state
            np.testing.assert_allclose(arm.init_state(arm.position(state)), state, rtol=1e-12, atol=1e-12)


def _joint_vs_cartesian(dt: float, controller, n: int = 6):
    arm = jaxnav.RPArm(r1=5.0, r_max=30.0)
    ws = jaxnav.sample_workspaces(jax.random.key(3), n, jaxnav.WorkspaceConfig(n_obstacles=(4, 6)), robot=arm)
    horizon = 20.0
    cfg = jaxnav.SimConfig(dt=dt, steps=int(round(horizon / dt)), save_every=int(round(5.0 / dt)))
    joint = jaxnav.rollout(ws, controller, cfg, robot=arm)
    cart = jaxnav.rollout(_with_base_obstacle(ws, arm), controller, cfg)
    return joint, cart


@pytest.mark.slow  # float64 compilations; the float32 teacher case below is the default one
def test_joint_space_matches_cartesian_integration_float64():
    """Eq. (4) integrated in (r, psi) and mapped through the forward kinematics follows eq. (3)."""
    with jax.enable_x64(True):
        errs = []
        for dt in (0.02, 0.01):
            joint, cart = _joint_vs_cartesian(dt, jaxnav.APFController())
            assert joint.positions.dtype == jnp.float64
            both_running = np.ones(joint.status.shape, bool)
            np.testing.assert_array_equal(joint.status, cart.status)
            err = np.abs(np.asarray(joint.positions - cart.positions))[both_running].max()
            errs.append(err)
            # forward kinematics of the saved joints is the saved gripper path
            r, psi = joint.joints[..., 0], joint.joints[..., 1]
            fk = np.stack([(5.0 + r) * np.cos(psi), (5.0 + r) * np.sin(psi)], -1)
            np.testing.assert_allclose(fk, joint.positions, atol=1e-10)
        assert errs[0] < 1e-5, errs
        # Both are RK4 discretisations of one ODE: their gap shrinks with dt (APF's force is only C1
        # where an obstacle enters its range, which limits the observed order).
        assert errs[1] < errs[0] / 1.5 or errs[1] < 1e-10, errs


def test_joint_space_matches_cartesian_with_teacher():
    with jax.enable_x64(True):
        joint, cart = _joint_vs_cartesian(0.02, jaxnav.TeacherController(), n=8)
        np.testing.assert_array_equal(joint.status, cart.status)
        np.testing.assert_allclose(joint.time, cart.time, rtol=1e-4)
        # The teacher's gate (R < d_max) switches eps discontinuously, so the two discretisations may
        # cross it in different RK4 stages: positions agree to O(dt * step), not to round-off.
        np.testing.assert_allclose(joint.positions, cart.positions, atol=1e-2)


def test_arm_obstacle_free_reaches_at_t_star():
    arm = jaxnav.RPArm(r1=5.0, r_max=30.0)
    ws = jaxnav.make_workspaces([[20.0, 5.0]], [[5.0, 20.0]], np.zeros((1, 0, 2)), np.zeros((1, 0)))
    cfg = jaxnav.SimConfig(dt=0.05, steps=4000, save_every=100)
    out = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg, robot=arm)
    assert out.status[0] == Status.REACHED
    np.testing.assert_allclose(out.time, out.t_star, rtol=1e-3)
    # Lemma 1 holds for the gripper: it stays on the start-target segment.
    p = np.asarray(out.positions[0])
    s, t = np.array([20.0, 5.0]), np.array([5.0, 20.0])
    cross = (t - s)[0] * (p - s)[:, 1] - (t - s)[1] * (p - s)[:, 0]
    assert np.abs(cross).max() < 1e-3 * np.linalg.norm(t - s)


def test_singularity_disk_is_an_obstacle_seen_by_the_controller():
    """A target behind the base disk: straight motion hits it, the teacher goes around."""
    arm = jaxnav.RPArm(r1=5.0, r_max=30.0, base=(15.0, 12.5))
    ws = jaxnav.make_workspaces([[7.0, 12.6]], [[24.0, 12.4]], np.zeros((1, 0, 2)), np.zeros((1, 0)))
    cfg = jaxnav.SimConfig(dt=0.05, steps=6000, save_every=0)
    hit = jaxnav.rollout(ws, jaxnav.StraightController(), cfg, robot=arm)
    assert hit.status[0] == Status.COLLIDED
    ok = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg, robot=arm)
    assert ok.status[0] == Status.REACHED
    assert ok.min_clearance[0] > 0


def test_joint_limit_status():
    arm = jaxnav.RPArm(r1=5.0, r_max=20.0, base=(50.0, 50.0))
    ws = jaxnav.make_workspaces([[65.0, 50.0]], [[72.0, 50.0]], np.zeros((1, 0, 2)), np.zeros((1, 0)), size=(100, 100))
    out = jaxnav.rollout(ws, ConstantTurn(), jaxnav.SimConfig(dt=0.05, steps=2000, save_every=0), robot=arm)
    assert out.status[0] == Status.JOINT_LIMIT
    summary = jaxnav.evaluate(ws, ConstantTurn(), jaxnav.SimConfig(dt=0.05, steps=2000), robot=arm)
    assert summary.joint_limit_rate == 1.0


@pytest.mark.slow  # one arm kernel per controller
def test_every_controller_runs_on_the_arm():
    arm = jaxnav.RPArm(r1=5.0, r_max=30.0)
    ws = jaxnav.sample_workspaces(jax.random.key(1), 32, robot=arm)
    cfg = jaxnav.SimConfig(steps=2000, save_every=0)
    for ctl in (jaxnav.TeacherController(), jaxnav.APFController()):
        s = jaxnav.evaluate(ws, ctl, cfg, robot=arm)
        assert s.success_rate > 0.8, (type(ctl).__name__, s.to_dict())


def test_arm_sampling_respects_reach():
    arm = jaxnav.RPArm(r1=4.0, r_max=18.0, base=(2.0, 3.0))
    c = jaxnav.WorkspaceConfig(n_obstacles=(2, 6))
    ws = jaxnav.sample_workspaces(jax.random.key(5), 500, c, robot=arm)
    base = np.array(arm.base)
    for p, extra in ((ws.start, 0.0), (ws.target, c.target_radius)):
        rho = np.linalg.norm(np.asarray(p) - base, axis=-1)
        assert (rho - arm.r1 - c.robot_radius - extra >= c.clearance - 1e-5).all()
        assert (rho <= arm.r1 + arm.r_max - c.margin + 1e-5).all()
    gap = np.linalg.norm(np.asarray(ws.centers) - base, axis=-1) - np.asarray(ws.radii) - arm.r1
    assert (gap[np.asarray(ws.mask)] >= c.obstacle_gap - 1e-5).all()


@pytest.mark.parametrize(
    "arm, start, target, match",
    [
        (jaxnav.RPArm(r1=-1.0), [10.0, 10.0], [20.0, 20.0], "r1"),
        (jaxnav.RPArm(r1=0.0), [10.0, 10.0], [20.0, 20.0], "r1"),
        (jaxnav.RPArm(r1=5.0, r_max=-2.0), [10.0, 10.0], [20.0, 20.0], "r_max"),
        (jaxnav.RPArm(r1=5.0, r_max=10.0), [10.0, 5.0], [20.0, 20.0], "target: out of the arm's reach"),
        (jaxnav.RPArm(r1=5.0, r_max=30.0), [3.0, 2.0], [20.0, 20.0], "start: inside the arm's singularity disk"),
        (jaxnav.RPArm(r1=5.0, r_max=30.0, base=(float("nan"), 0.0)), [10.0, 10.0], [20.0, 20.0], "base"),
    ],
)
def test_bad_arm_input(arm, start, target, match):
    ws = jaxnav.make_workspaces([start], [target], np.zeros((1, 0, 2)), np.zeros((1, 0)))
    with pytest.raises(jaxnav.JaxnavError, match=match):
        jaxnav.rollout(ws, jaxnav.TeacherController(), jaxnav.SimConfig(steps=10), robot=arm)
    with pytest.raises(jaxnav.JaxnavError, match=match):
        jaxnav.evaluate(ws, jaxnav.TeacherController(), jaxnav.SimConfig(steps=10), robot=arm)


def test_bad_arm_sampling_input():
    with pytest.raises(jaxnav.JaxnavError, match="r1"):
        jaxnav.sample_workspaces(jax.random.key(0), 4, robot=jaxnav.RPArm(r1=-3.0))
