"""Robots: the state, its map to the plane, and the vector fields of eq. (3) and (4).

A robot is a pytree whose leaves are its physical parameters, and implements the
`Robot` protocol: it maps its state to the controlled point (`position`), turns a
Cartesian velocity of that point into a state derivative (`state_velocity`), may
add artificial obstacles, and says when the state leaves its limits. The velocity law and the controller are
shared by all robots (`cartesian_velocity`), so the arm runs exactly the point
mass's law at its gripper.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jax.extend import core as jcore

from jaxnav._errors import JaxnavError
from jaxnav._fast import fastmath as fastmath
from jaxnav._fast.scalarize import scalarized
from jaxnav.sim import _observe
from jaxnav.sim._observe import Observation, assemble, clearance_offset, geometry
from jaxnav.sim._workspace import validate_arm, validate_arm_params


class Scene(NamedTuple):
    """One episode's workspace and settings as seen by a vector field (no batch axis).

    Attributes:
        target: `[2]`; centers: `[K, 2]`; radii: `[K]`; mask: `[K]` (the robot's
        artificial obstacles already appended); size: `[2]`; v0, d0, d_max,
        robot_radius: `[]`.
        offset: optional `[K]` `jaxnav.sim._observe.clearance_offset(radii, mask,
            robot_radius)`, precomputed once per episode by the integrator
            (computed on the fly when None).
        speed: optional `[]` `|v0| / d0^2`, so that `v = speed * d^2`.
        inv_d0: optional `[]` `1 / d0`.
        walls: None, or the `[2]` workspace size when the controller sees the walls
            (`SimConfig.walls`).
    """

    target: jax.Array
    centers: jax.Array
    radii: jax.Array
    mask: jax.Array
    size: jax.Array
    v0: jax.Array
    d0: jax.Array
    d_max: jax.Array
    robot_radius: jax.Array
    offset: jax.Array | None = None
    speed: jax.Array | None = None
    inv_d0: jax.Array | None = None
    walls: jax.Array | None = None


class Aux(NamedTuple):
    """What the integrator keeps of each vector-field call."""

    pos: jax.Array  # [2]
    d: jax.Array  # []
    R: jax.Array  # [] clearance of the nearest disk (walls never count here: leaving is OUT_OF_BOUNDS)
    eps: jax.Array  # []


def _control(controller, g, d_max):
    obs = assemble(g, d_max)
    return controller(obs), obs.d, obs.u


# Under `jit` the scalar re-trace runs once per controller type and input shapes, not once
# per RK stage: the kernel then calls one cached jaxpr, which vmap batches once and XLA
# inlines, so it still fuses into the stage while tracing takes a fraction of the time.
_scalarized_control = jax.jit(scalarized(_control))


_ARRAYS = ("ox", "oy", "q", "raw")


def _reads_obstacle_arrays(controller, g, d_max) -> bool:
    """Whether the controller's `eps` depends on the per-obstacle arrays of `g` (traced, not run).

    A nested call (a controller's own `jit`) counts as reading all of its inputs.
    """
    closed = jax.make_jaxpr(lambda arrays: _control(controller, g._replace(**dict(zip(_ARRAYS, arrays))), d_max)[0])(
        [getattr(g, n) for n in _ARRAYS]
    )
    jaxpr = closed.jaxpr
    live = {v for v in jaxpr.outvars if not isinstance(v, jcore.Literal)}
    for eqn in reversed(jaxpr.eqns):
        if any(v in live for v in eqn.outvars):
            live.update(v for v in eqn.invars if not isinstance(v, jcore.Literal))
    return any(v in live for v in jaxpr.invars)


def _velocity(pos, scene: Scene, controller, scalarize: bool, store):
    offset = scene.offset
    if offset is None:
        offset = clearance_offset(scene.radii, scene.mask, scene.robot_radius)
    walls = None if scene.walls is None else (scene.walls, scene.robot_radius)
    g = geometry(pos, scene.target, scene.centers, offset, walls, term=getattr(controller, "obstacle_term", None))
    control = _scalarized_control if scalarize else _control
    eps, d, u = control(controller, g, scene.d_max)
    R = g.R_disk
    if (
        store is not None
        and scene.centers.shape[0] > _observe.STRIDED_MAX
        and _reads_obstacle_arrays(controller, g, scene.d_max)
    ):
        # eps and R as one stored value: every later use reads it, so that XLA CPU does not
        # re-compute the controller in each of them nor keep its per-obstacle values in
        # buffers of their own, which the loops reading them ran scalar (one buffer each).
        # Controllers that see the nearest obstacle alone (teacher, MLP) ran slower with it.
        er = store(jax.lax.complex(eps, R))
        eps, R = jnp.real(er), jnp.imag(er)
    obs = Observation(d=d, u=u, R=R, w=None, clearance=None, away=None, d_max=None)
    if scene.speed is None:
        v = jnp.abs(scene.v0) * (obs.d / scene.d0) ** 2
    else:
        v = scene.speed * (obs.d * obs.d)
    s, c = fastmath.sincos(eps)
    ux, uy = obs.u[0], obs.u[1]
    vel = jnp.stack([v * (ux * c - uy * s), v * (uy * c + ux * s)])
    return vel, (obs.d, obs.R, eps)


def cartesian_velocity(pos, scene: Scene, controller, *, scalarize: bool = True, store=None) -> tuple[jax.Array, Aux]:
    """Eq. (2)-(3): velocity of the controlled point and the observation summary.

    `v = |v0| d^2 / d0^2` along `theta + eps`, with `theta` the target direction
    and `eps = controller(obs)`. The rotation by `eps` is applied to the unit
    vector `u = (cos theta, sin theta)` so `theta` itself is never computed, and
    `cos eps`, `sin eps` come from `jaxnav._fast.fastmath.sincos` (a polynomial in
    float32, exact in float64).

    Args:
        pos: `[2]` controlled point, workspace units.
        scene: the episode's `Scene`.
        controller: a controller pytree (`eps = controller(obs)`, radians).
        scalarize: evaluate the controller through `jaxnav._fast.scalarize.scalarized`,
            so that its small vectors fuse into the loop of the RK stage
            (`KernelOptions.scalarize`; same values).
        store: None, or the identity that XLA must compute once and keep (the
            integrator's `_store`): with more than `jaxnav.sim._observe.STRIDED_MAX`
            obstacles and a controller that reads the per-obstacle arrays (`clearance`,
            `away`), `eps` and `R` are passed through it as one complex scalar before
            they are used (same values).

    Returns:
        `(velocity [2], Aux)`: the velocity in workspace units per second.
    """
    vel, (d, R, eps) = _velocity(pos, scene, controller, scalarize, store)
    return vel, Aux(pos=pos, d=d, R=R, eps=eps)


class Reach(NamedTuple):
    """The annulus `r1 < |x - base| < r1 + r_max` that an arm's gripper reaches (host floats)."""

    r1: float
    r_max: float
    base: tuple[float, float]


@runtime_checkable
class Robot(Protocol):
    """What the simulator asks of a robot; `PointMass` and `RPArm` implement it.

    A robot is a pytree whose leaves are its physical parameters. The integrator
    carries the robot's own state (`init_state`), maps it to the controlled point
    (`position`), turns the Cartesian velocity of eq. (2) at that point into a state
    derivative (`state_velocity`), appends the robot's artificial obstacles to the
    workspace's (`obstacles`), and stops an episode whose state leaves its limits
    (`limit_violated`). Code outside the integrator asks the robot instead of
    testing its type: `n_artificial` (obstacle slots it appends), `has_joints`
    (whether rollouts keep joint coordinates) and `reach()` (where starts and
    targets may be drawn). All methods see one episode (no batch axis).
    """

    @property
    def n_artificial(self) -> int:
        """Number of artificial obstacles `obstacles` appends (static)."""
        ...

    @property
    def has_joints(self) -> bool:
        """Whether `joints` returns an array (rollouts then keep `[B, S, 2]` joints)."""
        ...

    def reach(self) -> Reach | None:
        """The region starts and targets must lie in: None for the whole workspace."""
        ...

    def init_state(self, start):
        """The state at the start position `[2]`."""
        ...

    def position(self, state):
        """`[2]` controlled point of a state."""
        ...

    def state_velocity(self, state, vel):
        """The state derivative that moves the controlled point at velocity `vel` `[2]`."""
        ...

    def obstacles(self, centers, radii, mask):
        """`(centers [K + n, 2], radii [K + n], mask [K + n])`: the workspace's obstacles and the robot's own."""
        ...

    def limit_violated(self, state):
        """`[]` bool: the state is outside the robot's limits (status JOINT_LIMIT)."""
        ...

    def joints(self, state):
        """The joint coordinates saved with a trajectory, or None."""
        ...

    def validate(self, ws, cfg) -> None:
        """Host-side checks against a concrete workspace batch; raises `JaxnavError`."""
        ...


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PointMass:
    """The point-mass robot of eq. (3); its state is the position `[2]`."""

    @property
    def n_artificial(self) -> int:
        return 0

    @property
    def has_joints(self) -> bool:
        return False

    def reach(self) -> None:
        return None

    def init_state(self, start):
        return start

    def position(self, state):
        return state

    def state_velocity(self, state, vel):
        return vel

    def obstacles(self, centers, radii, mask):
        return centers, radii, mask

    def limit_violated(self, state):
        return jnp.zeros((), bool)

    def joints(self, state):
        return None

    def validate(self, ws, cfg) -> None:
        """Host-side checks; the point mass adds none to the workspace's own."""


# The arm of the paper's fig. 9 experiments: the one place its default geometry is written.
ARM_R1 = 5.0
ARM_R_MAX = 30.0
ARM_BASE = (0.0, 0.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RPArm:
    """The planar revolute-prismatic arm of eq. (4); state `(r, psi)`.

    The gripper sits at `base + (r1 + r) (cos psi, sin psi)`. The disk of radius
    `r1` around the base (the mechanical singularity) is an artificial obstacle,
    and `r` must stay in `[0, r_max]`. `cos psi` and `sin psi` come from
    `jaxnav._fast.fastmath.sincos` (a polynomial in float32, exact in float64).

    Attributes:
        r1: length of the revolute link, > 0 (default `ARM_R1`).
        r_max: stroke of the prismatic link, > 0 (default `ARM_R_MAX`).
        base: `(x, y)` of the base (default `ARM_BASE`).
    """

    r1: float = ARM_R1
    r_max: float = ARM_R_MAX
    base: tuple[float, float] = ARM_BASE

    @property
    def n_artificial(self) -> int:
        return 1

    @property
    def has_joints(self) -> bool:
        return True

    def reach(self) -> Reach:
        """The gripper's annulus; the geometry is checked first (`JaxnavError` if malformed)."""
        validate_arm_params(self.r1, self.r_max, self.base)
        return Reach(float(self.r1), float(self.r_max), (float(self.base[0]), float(self.base[1])))

    def init_state(self, start):
        rel = start - jnp.asarray(self.base, start.dtype)
        rho = jnp.sqrt(rel[0] ** 2 + rel[1] ** 2)
        return jnp.stack([rho - self.r1, jnp.arctan2(rel[1], rel[0])])

    def position(self, state):
        r, psi = state[0], state[1]
        s, c = fastmath.sincos(psi)
        rho = self.r1 + r
        return jnp.stack([self.base[0] + rho * c, self.base[1] + rho * s]).astype(state.dtype)

    def state_velocity(self, state, vel):
        # Eq. (4) with X = gripper - base: r' = (X . v) / |X|, psi' = (X x v) / |X|^2.
        # Written with |X| = r1 + r and X = |X| (cos psi, sin psi) to avoid a sqrt.
        r, psi = state[0], state[1]
        s, c = fastmath.sincos(psi)
        rho = self.r1 + r
        return jnp.stack([c * vel[0] + s * vel[1], (c * vel[1] - s * vel[0]) / rho])

    def obstacles(self, centers, radii, mask):
        base = jnp.asarray(self.base, centers.dtype)[None]
        r1 = jnp.asarray(self.r1, radii.dtype)[None]
        return (
            jnp.concatenate([centers, base]),
            jnp.concatenate([radii, r1]),
            jnp.concatenate([mask, jnp.ones((1,), bool)]),
        )

    def limit_violated(self, state):
        return (state[0] < 0) | (state[0] > self.r_max)

    def joints(self, state):
        return state

    def validate(self, ws, cfg) -> None:
        """Host-side checks of the arm against a concrete workspace batch."""
        validate_arm(ws, r1=self.r1, r_max=self.r_max, base=self.base, robot_radius=float(cfg.robot_radius))


def check_robot(robot) -> Robot:
    """`robot`, or `PointMass()` for None; anything that is not a `Robot` raises `JaxnavError`."""
    if robot is None:
        return PointMass()
    if not isinstance(robot, Robot):
        raise JaxnavError(
            f"robot: expected a jaxnav.Robot (PointMass(), RPArm(...) or an implementation of the protocol), "
            f"got {type(robot).__name__}"
        )
    return robot


def vector_field(robot, controller, scene: Scene, *, scalarize: bool = True, store=None):
    """Returns `f(state) -> (state', Aux)` for one episode.

    Args:
        robot: a `Robot`.
        controller: a controller pytree.
        scene: the episode's `Scene`.
        scalarize: as for `cartesian_velocity`.
        store: as for `cartesian_velocity`.

    Returns:
        `f(state) -> (state derivative, Aux)` for one episode (no batch axis).
    """

    def f(state):
        pos = robot.position(state)
        vel, aux = cartesian_velocity(pos, scene, controller, scalarize=scalarize, store=store)
        return robot.state_velocity(state, vel), aux

    return f
