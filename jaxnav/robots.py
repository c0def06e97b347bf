"""Robots: the state, its map to the plane, and the vector fields of eq. (3) and (4).

A robot is a pytree whose leaves are its physical parameters. It maps its state
to the controlled point (`position`), turns a Cartesian velocity of that point
into a state derivative (`state_velocity`), may add artificial obstacles, and
says when the state leaves its limits. The velocity law and the controller are
shared by all robots (`cartesian_velocity`), so the arm runs exactly the point
mass's law at its gripper.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxnav.observe import Observation, observe
from jaxnav.workspace import validate_arm


class Scene(NamedTuple):
    """One episode's workspace and settings as seen by a vector field (no batch axis).

    Attributes:
        target: `[2]`; centers: `[K, 2]`; radii: `[K]`; mask: `[K]` (the robot's
        artificial obstacles already appended); size: `[2]`; v0, d0, d_max,
        robot_radius: `[]`.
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


class Aux(NamedTuple):
    """What the integrator keeps of each vector-field call."""

    pos: jax.Array  # [2]
    d: jax.Array  # []
    R: jax.Array  # []
    eps: jax.Array  # []


def cartesian_velocity(pos, scene: Scene, controller) -> tuple[jax.Array, Aux]:
    """Eq. (2)-(3): velocity of the controlled point and the observation summary.

    `v = |v0| d^2 / d0^2` along `theta + eps`, with `theta` the target direction
    and `eps = controller(obs)`. The rotation by `eps` is applied to the unit
    vector `u = (cos theta, sin theta)` so `theta` itself is never computed.
    """
    obs: Observation = observe(
        pos, scene.target, scene.centers, scene.radii, scene.mask, scene.robot_radius, scene.d_max
    )
    eps = controller(obs)
    v = jnp.abs(scene.v0) * (obs.d / scene.d0) ** 2
    c, s = jnp.cos(eps), jnp.sin(eps)
    heading = jnp.stack([obs.u[0] * c - obs.u[1] * s, obs.u[1] * c + obs.u[0] * s])
    return v * heading, Aux(pos=pos, d=obs.d, R=obs.R, eps=eps)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PointMass:
    """The point-mass robot of eq. (3); its state is the position `[2]`."""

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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RPArm:
    """The planar revolute-prismatic arm of eq. (4); state `(r, psi)`.

    The gripper sits at `base + (r1 + r) (cos psi, sin psi)`. The disk of radius
    `r1` around the base (the mechanical singularity) is an artificial obstacle,
    and `r` must stay in `[0, r_max]`.

    Attributes:
        r1: length of the revolute link, > 0.
        r_max: stroke of the prismatic link, > 0.
        base: `(x, y)` of the base.
    """

    r1: float = 5.0
    r_max: float = 30.0
    base: tuple[float, float] = (0.0, 0.0)

    def init_state(self, start):
        rel = start - jnp.asarray(self.base, start.dtype)
        rho = jnp.sqrt(rel[0] ** 2 + rel[1] ** 2)
        return jnp.stack([rho - self.r1, jnp.arctan2(rel[1], rel[0])])

    def position(self, state):
        r, psi = state[0], state[1]
        base = jnp.asarray(self.base, state.dtype)
        return base + (self.r1 + r) * jnp.stack([jnp.cos(psi), jnp.sin(psi)])

    def state_velocity(self, state, vel):
        # Eq. (4) with X = gripper - base: r' = (X . v) / |X|, psi' = (X x v) / |X|^2.
        # Written with |X| = r1 + r and X = |X| (cos psi, sin psi) to avoid a sqrt.
        r, psi = state[0], state[1]
        c, s = jnp.cos(psi), jnp.sin(psi)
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


def vector_field(robot, controller, scene: Scene):
    """Returns `f(state) -> (state', Aux)` for one episode."""

    def f(state):
        pos = robot.position(state)
        vel, aux = cartesian_velocity(pos, scene, controller)
        return robot.state_velocity(state, vel), aux

    return f
