"""Controllers: pure functions from an `Observation` to the turn angle `eps`.

A controller is a frozen dataclass registered as a pytree: its numeric
parameters are leaves (traced, vmappable, differentiable) and its switches are
static metadata. Every controller is called the same way, `eps = ctl(obs)`, for
one robot position; `rollout` batches it. `eps > 0` turns counter-clockwise.

A controller checks its arguments when it is built (or `dataclasses.replace`d),
with the limits of the CLI options that set them (`jaxnav._checks`), and raises a
`JaxnavError` for a bad one. Traced values are checked for shape only. JAX's own
rebuilding of the pytree (`jax.tree.map`, gradients, optimiser states, vmap axis
specs) skips the checks, because those trees hold gradients, masks or axis
numbers in the controller's fields; a batch of controllers for `vmap` is
therefore built with `jax.tree.map(lambda *x: jnp.stack(x), *controllers)`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxnav._checks import HALF_PI, check_eps_max, check_flag, check_scalar
from jaxnav._fast import fastmath as fastmath
from jaxnav.sim._observe import Observation, obstacle_sum


def strong_leaves(tree):
    """`tree` with every leaf a strongly typed JAX array of its own dtype.

    A Python float leaf (a default `eps_max`, a value read from JSON) is weakly
    typed, so the same controller after an optimiser update (or any array
    arithmetic) would have another signature and compile its kernels again.
    """
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


def _static(default):
    return dataclasses.field(default=default, metadata=dict(static=True))


def checked_pytree(cls):
    """Registers a frozen dataclass as a pytree that JAX rebuilds without `__init__`.

    Fields with `metadata=dict(static=True)` are static, the others leaves, as with
    `jax.tree_util.register_dataclass` (the tree structure prints the same). JAX
    rebuilds nodes for tree maps, gradients and vmap axis specs, whose leaves are
    not the controller's values (a negative gradient, a bool mask, an axis number),
    so the rebuild sets the fields directly and `__post_init__`'s checks run only
    when a caller constructs the object.
    """
    fields = dataclasses.fields(cls)
    data = tuple(f.name for f in fields if not f.metadata.get("static", False))
    meta = tuple(f.name for f in fields if f.metadata.get("static", False))

    def flatten_with_keys(obj):
        return [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data], tuple(getattr(obj, n) for n in meta)

    def flatten(obj):
        return [getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in meta)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for n, v in zip(meta, aux):
            object.__setattr__(obj, n, v)
        for n, v in zip(data, children):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls


@checked_pytree
@dataclasses.dataclass(frozen=True)
class TeacherController:
    """The paper's Rules 1-4, turning away from the obstacle (`eps > 0` is left).

    The robot turns only while the nearest obstacle is closer than `d_max`
    (Rule 2) and it heads towards it (`cos(theta - phi) > 0`). It turns away
    from the obstacle: left when `wrap(theta - phi) >= 0`, right otherwise. The
    magnitude is `eps_max * cos(theta - phi)`: largest when the obstacle lies
    straight ahead, zero when it is abeam (Rule 4). With `eps_max = pi/2` the
    heading then never points towards the nearest obstacle centre.

    Attributes:
        eps_max: largest turn, radians, a scalar in `[0, pi/2]`; 0 disables turning.
        literal_rule3: apply the paper's Rule 3 as printed ("turn right if
            theta >= phi", raw angles), which turns towards the obstacle. For
            demonstrating that error only.
        target_aware: also require the obstacle to be nearer than the target
            (`R < d`): an obstacle beyond the target no longer makes the robot turn.
            The paper's rules keep turning away from such an obstacle, the turn tends
            to pi/2 and the approach rate `v cos(eps)` to zero, so the robot can stop
            short of a target that lies close to an obstacle. False: the paper's rules.
    """

    eps_max: float = HALF_PI
    literal_rule3: bool = _static(False)
    target_aware: bool = _static(False)

    def __post_init__(self):
        check_eps_max(self.eps_max)
        check_flag(self.literal_rule3, "literal_rule3")
        check_flag(self.target_aware, "target_aware")

    def turning(self, obs: Observation) -> jax.Array:
        """Whether the rules turn at all (Rule 2, and the target test if `target_aware`)."""
        turn = (obs.R < obs.d_max) & (obs.cos_delta > 0)
        if self.target_aware:
            turn = turn & (obs.R < obs.d)
        return turn

    def direction(self, obs: Observation) -> jax.Array:
        """Turn direction label in {-1, 0, +1} (ANN1's target)."""
        turn = self.turning(obs)
        if self.literal_rule3:
            side = jnp.where(obs.theta >= obs.phi, -1.0, 1.0)
        else:
            side = jnp.where(obs.sin_delta >= 0, 1.0, -1.0)
        return jnp.where(turn, side, 0.0).astype(obs.d.dtype)

    def magnitude(self, obs: Observation) -> jax.Array:
        """`|eps| / eps_max` in [0, 1] (ANN2's target); 0 where no turn is needed."""
        return jnp.where(self.turning(obs), obs.cos_delta, 0.0)

    def __call__(self, obs: Observation) -> jax.Array:
        return self.direction(obs) * self.magnitude(obs) * self.eps_max


@checked_pytree
@dataclasses.dataclass(frozen=True)
class APFController:
    """Khatib's artificial potential field, the classical baseline.

    The force is an attractive pull `k_att * (p - x)` plus, for every obstacle
    with clearance `R_k < rho0`, a push `eta (1/R_k - 1/rho0) / R_k^2` away from
    its centre (the negative gradient of `eta/2 (1/R_k - 1/rho0)^2`). Unlike the
    paper's scheme it sees all obstacles at once. The robot keeps the speed of
    eq. (2) and steers along the force: `eps` is the angle from the target
    direction to the force, clipped to `[-eps_max, eps_max]`.

    Attributes:
        k_att: attractive gain, 1 / second, finite and positive.
        eta: repulsive gain, length^3 / second, finite and positive.
        rho0: influence distance of an obstacle, length, finite and positive.
        eps_max: largest turn, radians, in `[0, pi/2]`.
    """

    k_att: float = 1.0
    eta: float = 4.0
    rho0: float = 2.0
    eps_max: float = HALF_PI

    def __post_init__(self):
        for name in ("k_att", "eta", "rho0"):
            check_scalar(getattr(self, name), name, positive=True)
        check_eps_max(self.eps_max)

    def obstacle_term(self, clearance, away_x, away_y):
        """One obstacle's push `(fx, fy)`, scalars (`jaxnav.sim.ObstacleTerm`); zero beyond `rho0`."""
        R = jnp.maximum(clearance, 1e-3)  # keep the push finite at contact
        push = jnp.where(R < self.rho0, self.eta * (1.0 / R - 1.0 / self.rho0) / R**2, 0.0)
        return push * away_x, push * away_y

    def __call__(self, obs: Observation) -> jax.Array:
        # The pushes summed over the obstacles: in rollouts the integrator adds them up in
        # its obstacle pass (`obs.sums`), so the per-obstacle values never leave that loop.
        fx, fy = obstacle_sum(obs, self.obstacle_term)
        fx = self.k_att * obs.d * obs.u[0] + fx
        fy = self.k_att * obs.d * obs.u[1] + fy
        # Angle from u to force: atan2(u x f, u . f). fastmath.atan2 (a vectorising
        # polynomial in float32, error <= 4e-7 rad; exact in float64) because XLA's CPU
        # atan2 is a scalar library call and dominated the step.
        c = obs.u[0] * fx + obs.u[1] * fy
        s = obs.u[0] * fy - obs.u[1] * fx
        return jnp.clip(fastmath.atan2(s, c), -self.eps_max, self.eps_max)


@checked_pytree
@dataclasses.dataclass(frozen=True)
class StraightController:
    """Never turns (`eps = 0`): the obstacle-free law of Lemma 1."""

    def __call__(self, obs: Observation) -> jax.Array:
        return jnp.zeros_like(obs.d)
