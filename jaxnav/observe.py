"""What the controller sees: the target and the nearest obstacle.

Everything here is written for one robot position (no batch axis). Angles are
kept as unit vectors; the paper's raw angles `theta` and `phi` are properties
that call `atan2` only when a controller asks for them, because `atan2` is the
most expensive operation in the step on a CPU (DESIGN.md section 6).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# Clearance given to masked obstacle slots; large but far from float32 overflow.
FAR = 1.0e9


class Observation(NamedTuple):
    """Features of one robot position.

    Attributes:
        d: `[]` distance to the target centre.
        u: `[2]` unit vector towards the target, `(cos theta, sin theta)`.
        R: `[]` clearance to the nearest (inflated) obstacle, `|o - x| - r - rt`.
        w: `[2]` unit vector towards the nearest obstacle centre, `(cos phi, sin phi)`.
        clearance: `[K]` clearance to every obstacle (`FAR` for masked slots).
        away: `[K, 2]` unit vectors from each obstacle centre towards the robot.
        d_max: `[]` the turning distance of Rule 2.
    """

    d: jax.Array
    u: jax.Array
    R: jax.Array
    w: jax.Array
    clearance: jax.Array
    away: jax.Array
    d_max: jax.Array

    @property
    def theta(self) -> jax.Array:
        """Direction to the target, `atan2(p2 - y, p1 - x)`, in `(-pi, pi]`."""
        return jnp.arctan2(self.u[1], self.u[0])

    @property
    def phi(self) -> jax.Array:
        """Direction to the nearest obstacle centre, in `(-pi, pi]`."""
        return jnp.arctan2(self.w[1], self.w[0])

    @property
    def cos_delta(self) -> jax.Array:
        """`cos(theta - phi)`; positive while the robot heads towards the obstacle."""
        return self.u[0] * self.w[0] + self.u[1] * self.w[1]

    @property
    def sin_delta(self) -> jax.Array:
        """`sin(theta - phi)`; positive when the target lies counter-clockwise of the obstacle."""
        return self.u[1] * self.w[0] - self.u[0] * self.w[1]

    @property
    def delta(self) -> jax.Array:
        """`wrap(theta - phi)` in `(-pi, pi]`."""
        return jnp.arctan2(self.sin_delta, self.cos_delta)


def observe(pos, target, centers, radii, mask, robot_radius, d_max) -> Observation:
    """Nearest-obstacle features of DESIGN.md section 2 for one position.

    Args:
        pos: `[2]` robot (gripper) position.
        target: `[2]` target centre.
        centers: `[K, 2]` obstacle centres (the arm appends its base disk).
        radii: `[K]` obstacle radii.
        mask: `[K]` bool, real obstacles.
        robot_radius: `rt`.
        d_max: turning distance, passed through to the controller.

    Returns:
        An `Observation`.
    """
    to_t = target - pos
    d = jnp.sqrt(to_t[0] ** 2 + to_t[1] ** 2)
    u = to_t / d
    to_o = centers - pos  # [K, 2]
    dist = jnp.sqrt(to_o[:, 0] ** 2 + to_o[:, 1] ** 2)  # [K]
    clearance = jnp.where(mask, dist - radii - robot_radius, FAR)
    k = jnp.argmin(clearance)
    # A one-hot sum rather than a gather: it vectorises over the batch on CPU.
    onehot = jnp.arange(clearance.shape[0]) == k
    R = jnp.sum(jnp.where(onehot, clearance, 0.0))
    w = jnp.sum(jnp.where(onehot[:, None], to_o, 0.0), axis=0) / jnp.sum(jnp.where(onehot, dist, 0.0))
    away = -to_o / dist[:, None]
    return Observation(d=d, u=u, R=R, w=w, clearance=clearance, away=away, d_max=jnp.asarray(d_max, d.dtype))
