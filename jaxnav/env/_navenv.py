"""`NavEnv`: the navigation task as a gymnax `Environment`.

The robot (point mass or RP arm) starts at a world's start and must enter its
target disk. The agent chooses the turn angle `eps` of eq. (2) at every step; the
step is one RK4 step of `cfg.dt` of the rollout's vector field with that turn held
over the step (the RK4 stages see the same `eps`), and the episode ends with the
statuses of `jaxnav.rollout`: REACHED on entering the target disk, COLLIDED,
OUT_OF_BOUNDS, JOINT_LIMIT (arm) or NUMERICAL; TIMEOUT means still running.

With a `base` controller the action is a residual instead: the turn at every RK4
stage is `clip(base(obs) + action, -pi/2, pi/2)`, evaluated at the stage's state as
in a rollout, so `NavEnv(base=TeacherController())` stepped with zero actions is
`jaxnav.rollout` with the teacher, step for step.

Worlds come from a bank (`EnvParams.worlds`, a `Workspace` with a leading axis of
`N` worlds) drawn when the environment is built, from a `WorkspaceConfig`
(`NavEnv.from_config`), a suite (`NavEnv.from_suite`, `suite_pool`) or given
directly; `reset` picks one uniformly at random. The bank and every physical value
are traced leaves of `EnvParams`, so they change without recompiling.

Reward of a step (all weights are `EnvParams` leaves):

- progress: `w_progress * (d_before - d_after) / d0`, the distance to the target
  centre gained, relative to the start distance (it sums to about 1 over an
  episode that reaches the target);
- success: `+success_bonus` on the step that enters the target disk (REACHED);
- failure: `-failure_penalty` on the step that collides, leaves the workspace,
  breaks a joint limit or goes non-finite.

`terminated` is true on the step that ends the episode with one of those statuses;
`truncated` once `time` reaches the episode's limit: `horizon_factor` times its
obstacle-free time `t*` (`jaxnav.sim.obstacle_free_time`) in steps, and at most
`max_steps_in_episode`. `step` then resets as gymnax's does (`info["final_observation"]`
holds the last observation of the finished episode): the fresh episode is
`reset_env(split(key)[1], params)`, gymnax's reset key. Under `vmap` only the
environments whose episode ended compute it (gathered in chunks, scattered back), so
the auto-reset step costs about what `step_env` does instead of a reset per
environment and step.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces
from jax.custom_batching import custom_vmap

from jaxnav._checks import HALF_PI
from jaxnav._errors import JaxnavError
from jaxnav.learn import ENCODINGS, encode
from jaxnav.runs import sample_suite
from jaxnav.sim import (
    KernelOptions,
    PointMass,
    RPArm,
    Scene,
    SimConfig,
    Status,
    Workspace,
    WorkspaceConfig,
    observe,
    obstacle_free_time,
    pad_obstacles,
    sample_workspaces,
)
from jaxnav.sim._integrate import Carry, _episode_init, _episode_step, _one, _packed_field, _unpack, check_inputs
from jaxnav.sim._observe import FAR

# The kernel switches of the environment's step: the defaults, as `jaxnav.rollout` uses them.
_OPTIONS = KernelOptions()

FEATURE_BOUNDS = {
    # (low, high) of each raw feature; unit-vector entries and angles keep float32 round-off.
    "R": (-math.inf, FAR),
    "phi": (-math.pi - 1e-5, math.pi + 1e-5),
    "theta": (-math.pi - 1e-5, math.pi + 1e-5),
    "sin_delta": (-1.0 - 1e-5, 1.0 + 1e-5),
    "cos_delta": (-1.0 - 1e-5, 1.0 + 1e-5),
    "d": (0.0, math.inf),
}
FEATURES = {
    "paper": ("R", "phi", "theta"),
    "relative": ("R", "sin_delta", "cos_delta"),
    "aware": ("R", "sin_delta", "cos_delta", "d"),
}


@partial(jax.tree_util.register_dataclass, data_fields=["eps", "base"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class HeldTurn:
    """The controller of one environment step: the action's turn, or a residual on `base`.

    Attributes:
        eps: `[]` turn angle, radians (the action, already clipped to `[-pi/2, pi/2]`).
        base: None (the turn is `eps` at every RK4 stage), or a controller: the turn
            is then `clip(base(obs) + eps, -pi/2, pi/2)` at each stage's state.
    """

    eps: jax.Array
    base: object = None

    def __call__(self, obs) -> jax.Array:
        eps = jnp.asarray(self.eps, obs.d.dtype)
        if self.base is None:
            return jnp.zeros_like(obs.d) + eps
        return jnp.clip(self.base(obs) + eps, -HALF_PI, HALF_PI)


@struct.dataclass
class EnvState(environment.EnvState):
    """One episode between steps (no batch axis; `vmap` adds one).

    Attributes:
        time: `[]` int32, steps taken in the episode.
        sim: the integrator's per-episode carry (`jaxnav.sim._integrate.Carry`): packed
            robot state `z`, the derivative there, distance `d` to the target centre,
            status (TIMEOUT while running), path length, smallest clearance, ...
        scene: the episode's workspace as the vector field sees it (`jaxnav.sim.Scene`).
        world: `[]` int32, index of the episode's world in `EnvParams.worlds`.
        limit: `[]` int32, the episode's step limit (`horizon_factor * t* / dt`, rounded up).
    """

    sim: Carry
    scene: Scene
    world: jax.Array
    limit: jax.Array


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Traced settings of `NavEnv` (change them with `params.replace(...)`, no recompilation).

    Attributes:
        max_steps_in_episode: `[]` int, a cap on every episode's step limit.
        worlds: the bank of `N` worlds, a `Workspace` with leaves `[N, ...]`.
        dt: RK4 step, seconds.
        v0: initial speed `|v0|` of eq. (2), length / second.
        d_max: turning distance of Rule 2, length (seen by a `base` controller).
        robot_radius: protective radius `rt`, length.
        target_radius: target radius `rT`, length.
        horizon_factor: an episode is truncated after this many times its obstacle-free `t*`.
        w_progress: weight of the progress reward.
        success_bonus: reward on entering the target disk.
        failure_penalty: subtracted on a collision, exit, joint-limit or numerical failure.
    """

    max_steps_in_episode: int = 1_000_000
    worlds: Workspace | None = None
    dt: float = SimConfig.dt
    v0: float = SimConfig.v0
    d_max: float = SimConfig.d_max
    robot_radius: float = SimConfig.robot_radius
    target_radius: float = SimConfig.target_radius
    horizon_factor: float = 2.0
    w_progress: float = 1.0
    success_bonus: float = 1.0
    failure_penalty: float = 1.0


def suite_pool(suites, key, per_suite: int, *, split: str = "train") -> Workspace:
    """`per_suite` worlds of each suite's `split`, padded to one obstacle count and shuffled.

    Args:
        suites: names of `jaxnav.SUITES`.
        key: a `jax.random.key` (or an int seed), as for `jaxnav.sample_suite`.
        per_suite: worlds drawn from each suite, >= 1.
        split: `"train"` (default), `"val"` or `"test"`.

    Returns:
        A `Workspace` of `len(suites) * per_suite` worlds, `K` the largest obstacle count.
    """
    suites = list(suites)
    if not suites:
        raise JaxnavError("suites: need at least one suite")
    parts = [sample_suite(s, key, per_suite, split=split) for s in suites]
    k = max(p.max_obstacles for p in parts)
    parts = [pad_obstacles(p, k) for p in parts]
    pool = Workspace(*(jnp.concatenate(cols) for cols in zip(*parts)))
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        key = jax.random.key(int(key))
    order = jax.random.permutation(jax.random.fold_in(key, len(suites)), pool.batch_size)
    return Workspace(*(a[order] for a in pool))


def _reset_chunk(n: int) -> int:
    """Environments reset together by one pass of the batched auto-reset: `n / 64`, 8 to `n`."""
    return min(n, max(8, n // 64))


class NavEnv(environment.Environment[EnvState, EnvParams]):
    """The navigation task of the paper as a gymnax environment.

    Observation: the `[F]` float MLP input of `encoding` (`jaxnav.learn.encode`):
    `"paper"` `(R, phi, theta)`, `"relative"` `(R, sin delta, cos delta)` or `"aware"`
    `(R, sin delta, cos delta, d)`, with the walls among the obstacles when `walls`.
    Action: `[1]` (or `[]`) turn angle `eps`, radians, clipped to `[-pi/2, pi/2]`
    (`action_space`). See the module docstring for the step, reward and termination.

    Args:
        worlds: the bank, a `Workspace` of `N >= 1` worlds (checked like `jaxnav.rollout`'s).
        cfg: a `SimConfig` for the defaults of `dt`, `v0`, `d_max` and the radii; its
            `walls` (static) says whether the observation and a `base` controller see
            the walls. `steps` and `save_every` are not used.
        robot: `PointMass()` (default) or an `RPArm`.
        encoding: one of `jaxnav.learn.ENCODINGS`, default `"aware"`.
        base: None, or a controller on which the action is a residual.
        horizon_factor: default of `EnvParams.horizon_factor`, > 0.
    """

    def __init__(
        self,
        worlds: Workspace,
        cfg: SimConfig | None = None,
        *,
        robot=None,
        encoding: str = "aware",
        base=None,
        horizon_factor: float = 2.0,
    ):
        super().__init__()
        cfg = SimConfig() if cfg is None else cfg
        robot = PointMass() if robot is None else robot
        if not isinstance(robot, (PointMass, RPArm)):
            raise JaxnavError(f"robot: need a jaxnav.PointMass or jaxnav.RPArm, got {type(robot).__name__}")
        if not isinstance(encoding, str) or encoding not in ENCODINGS:
            raise JaxnavError(f"encoding: unknown {encoding!r}, expected one of {list(ENCODINGS)}")
        if base is not None and not callable(base):
            raise JaxnavError(f"base: need a controller (eps = base(obs)) or None, got {type(base).__name__}")
        if isinstance(horizon_factor, bool) or not (
            isinstance(horizon_factor, (int, float)) and math.isfinite(horizon_factor) and horizon_factor > 0
        ):
            raise JaxnavError(f"horizon_factor: need a positive number, got {horizon_factor!r}")
        check_inputs(worlds, cfg, robot)
        self.worlds = Workspace(*(jnp.asarray(a) for a in worlds))
        self.cfg = cfg
        self.robot = robot
        self.encoding = encoding
        self.base = base
        self.horizon_factor = float(horizon_factor)
        self.walls = bool(cfg.walls)

    @classmethod
    def from_config(cls, key, n: int, config: WorkspaceConfig | None = None, cfg: SimConfig | None = None, **kw):
        """An environment over `n` worlds of `jaxnav.sample_workspaces(key, n, config)`.

        For an `RPArm` (`robot=` in `kw`) the worlds are drawn inside its reach. The
        remaining keywords go to `NavEnv`.
        """
        config = WorkspaceConfig() if config is None else config
        cfg = SimConfig(robot_radius=config.robot_radius, target_radius=config.target_radius) if cfg is None else cfg
        robot = kw.get("robot")
        return cls(sample_workspaces(key, n, config, robot=robot), cfg, **kw)

    @classmethod
    def from_suite(cls, name: str, key, n: int, *, split: str = "train", base_cfg: SimConfig | None = None, **kw):
        """An environment over `n` worlds of a suite's `split` (default `"train"`).

        The simulation settings are the suite's (`Suite.sim_config(base_cfg)`).
        """
        from jaxnav.runs import get_suite

        suite = get_suite(name)
        return cls(sample_suite(suite, key, n, split=split), suite.sim_config(base_cfg), **kw)

    # ----------------------------------------------------------------- gymnax API

    @property
    def name(self) -> str:
        return f"jaxnav-{'arm' if isinstance(self.robot, RPArm) else 'point'}-{self.encoding}"

    @property
    def num_actions(self) -> int:
        return 1

    @property
    def n_worlds(self) -> int:
        return int(self.worlds.start.shape[0])

    @property
    def default_params(self) -> EnvParams:
        c = self.cfg
        return EnvParams(
            worlds=self.worlds,
            dt=c.dt,
            v0=c.v0,
            d_max=c.d_max,
            robot_radius=c.robot_radius,
            target_radius=c.target_radius,
            horizon_factor=self.horizon_factor,
        )

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        """The turn angle `eps`: a `[1]` Box on `[-pi/2, pi/2]`."""
        return spaces.Box(-HALF_PI, HALF_PI, (1,), jnp.float32)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """The `[F]` features of the encoding, with their ranges (`FEATURE_BOUNDS`)."""
        names = FEATURES[self.encoding]
        low = jnp.asarray([FEATURE_BOUNDS[n][0] for n in names], jnp.float32)
        high = jnp.asarray([FEATURE_BOUNDS[n][1] for n in names], jnp.float32)
        return spaces.Box(low, high, (len(names),), self.worlds.start.dtype)

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Picks a world of the bank uniformly and starts an episode there."""
        n = params.worlds.start.shape[0]
        world = jax.random.randint(key, (), 0, n, dtype=jnp.int32)
        ws1 = tuple(leaf[world] for leaf in params.worlds)
        cfg = self._sim_config(params)
        ctl = self._controller(jnp.zeros((), ws1[0].dtype))
        scene, carry = _episode_init(ws1, ctl, cfg, self.robot, _OPTIONS)
        dtype = scene.d0.dtype
        t_star = obstacle_free_time(scene.d0, scene.v0, jnp.asarray(params.target_radius, dtype))
        limit = jnp.ceil(jnp.asarray(params.horizon_factor, dtype) * t_star / jnp.asarray(params.dt, dtype))
        limit = jnp.clip(limit, 1, jnp.iinfo(jnp.int32).max // 2).astype(jnp.int32)
        state = EnvState(time=jnp.zeros((), jnp.int32), sim=carry, scene=scene, world=world, limit=limit)
        return self._features(state), state

    def step_env(self, key: jax.Array, state: EnvState, action, params: EnvParams):
        """One RK4 step with the action's turn; `(obs, state, reward, terminated, info)`."""
        del key
        scene, c = state.scene, state.sim
        dtype = scene.d0.dtype
        eps = jnp.clip(jnp.reshape(jnp.asarray(action, dtype), ()), -HALF_PI, HALF_PI)
        cfg = self._sim_config(params)
        ctl = self._controller(eps)
        # The carry's derivative belongs to the previous action: the first RK4 stage is
        # evaluated again with this step's turn.
        k1, aux = _packed_field(self.robot, ctl, scene, _one(cfg, dtype), _OPTIONS)(c.z)
        c1 = _episode_step(c._replace(k1=k1, eps=aux.eps), state.time, scene, ctl, cfg, self.robot, _OPTIONS)
        status = c1.status
        terminated = status != Status.TIMEOUT
        reached = status == Status.REACHED
        progress = (c.d - c1.d) / scene.d0
        reward = (
            jnp.asarray(params.w_progress, dtype) * progress
            + jnp.where(reached, jnp.asarray(params.success_bonus, dtype), 0.0)
            - jnp.where(terminated & ~reached, jnp.asarray(params.failure_penalty, dtype), 0.0)
        ).astype(dtype)
        new = state.replace(time=state.time + 1, sim=c1)
        info = {"status": status, "distance": c1.d}
        return self._features(new), new, reward, terminated, info

    def observe(self, key, state: EnvState, action, params: EnvParams) -> jax.Array:
        del key, action, params
        return self._features(state)

    def is_truncated(self, state: EnvState, params: EnvParams) -> jax.Array:
        """Whether the episode has used its step limit (`state.limit`, at most `max_steps_in_episode`)."""
        return state.time >= jnp.minimum(state.limit, params.max_steps_in_episode)

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return state.sim.status != Status.TIMEOUT

    @partial(jax.jit, static_argnames=("self",))
    def step(self, key: jax.Array, state: EnvState, action, params: EnvParams | None = None):
        """One step, and a fresh episode where this one ended (gymnax's auto-reset).

        The same outputs as gymnax's `Environment.step`, bit for bit: the step is
        `step_env(split(key)[0], ...)`, and where the episode terminated or was truncated
        the observation and state are those of `reset_env(split(key)[1], params)`. Under
        `vmap` the reset is computed only for the environments that need it, by a
        `while_loop`: the vmapped step is forward- but not reverse-differentiable (for
        gradients through transitions use `step_env`, or `jaxnav.rollout`).

        Args:
            key: a PRNG key.
            state: the `EnvState` before the step.
            action: `[1]` (or `[]`) turn angle, radians.
            params: `EnvParams` (default `default_params`).

        Returns:
            `(obs, state, reward, terminated, truncated, info)`: `obs` `[F]`, `reward` `[]`
            float, `terminated` and `truncated` `[]` bool; `info` holds `status`,
            `distance`, `terminated`, `truncated` and `final_observation` (`[F]`, the last
            observation of the step's own episode).
        """
        if params is None:
            params = self.default_params
        key_step, _ = jax.random.split(key)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        obs, state = self._reset_where(done, key, params, (obs_st, state_st))
        info = {**info, "terminated": terminated, "truncated": truncated, "final_observation": obs_st}
        return obs, state, reward, terminated, truncated, info

    def _reset_where(self, done, key, params: EnvParams, stepped):
        """`stepped`, or where `done` the fresh episode `reset_env(split(key)[1], params)`.

        Unbatched, a select between the two. Batched over `B` environments (a
        `custom_vmap` rule), the ended environments are reset in chunks of
        `_reset_chunk(B)` (their indices found by `lax.top_k`), each chunk scattered into
        the stepped batch: one chunk at every step, then a `while_loop` over chunks while
        ended environments are left.

        Args:
            done: `[]` bool, whether the episode ended at this step.
            key: the step's PRNG key (the reset uses its second split, as gymnax's `step`).
            params: `EnvParams`.
            stepped: `(obs, state)` after the step.

        Returns:
            `(obs, state)`.
        """

        def fresh(key, params):
            return self.reset_env(jax.random.split(key)[1], params)

        @custom_vmap
        def reset_where(done, key, params, stepped):
            return jax.tree.map(lambda x, y: jax.lax.select(done, x, y), fresh(key, params), stepped)

        @reset_where.def_vmap
        def reset_where_batched(axis_size, in_batched, done, key, params, stepped):
            n = axis_size
            done_b, key_b, params_b, stepped_b = in_batched
            done = done if done_b else jnp.broadcast_to(done, (n,))
            key = key if key_b else jnp.broadcast_to(key, (n,) + key.shape)
            out = jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (n,) + x.shape), stepped, stepped_b)
            chunk = _reset_chunk(n)
            p_axes = jax.tree.map(lambda b: 0 if b else None, params_b)

            def take(left):
                # The first `chunk` environments still to reset (top_k puts the lower index
                # first among equals); n, dropped by the scatter, where fewer are left.
                flag, rows = jax.lax.top_k(left, chunk)
                rows = jnp.where(flag > 0, rows, n)
                return rows, left.at[rows].set(0.0, mode="drop")

            def reset_rows(out, rows):
                safe = jnp.minimum(rows, n - 1)
                p_rows = jax.tree.map(lambda x, b: x[safe] if b else x, params, params_b)
                new = jax.vmap(fresh, in_axes=(0, p_axes))(key[safe], p_rows)
                return jax.tree.map(lambda o, v: o.at[rows].set(v, mode="drop"), out, new)

            # One chunk always (it covers nearly every step), then more while any are left.
            rows, left = take(done.astype(jnp.float32))
            out = reset_rows(out, rows)

            def more(c):
                left, out = c
                rows, left = take(left)
                return left, reset_rows(out, rows)

            _, out = jax.lax.while_loop(lambda c: jnp.any(c[0] > 0), more, (left, out))
            return out, jax.tree.map(lambda _: True, out)

        return reset_where(done, key, params, stepped)

    # ----------------------------------------------------------------- helpers

    def position(self, state: EnvState) -> jax.Array:
        """`[2]` the controlled point (the gripper for the arm) of a state."""
        return self.robot.position(_unpack(state.sim.z))

    def _controller(self, eps) -> HeldTurn:
        return HeldTurn(eps, self.base)

    def _sim_config(self, params: EnvParams) -> SimConfig:
        # The integrator keeps XLA from recomputing each RK stage in every consumer by
        # passing values through a conditional on a traced 1.0 (`dt / dt`). With `params`
        # closed over by a jitted function, `dt` would be a constant, the conditional would
        # fold away and the stages be recomputed in each consumer (auto-reset's selects
        # read every state leaf): the barrier keeps `dt` opaque to constant folding.
        return SimConfig(
            dt=jax.lax.optimization_barrier(jnp.asarray(params.dt)),
            steps=1,
            v0=params.v0,
            d_max=params.d_max,
            robot_radius=params.robot_radius,
            target_radius=params.target_radius,
            save_every=0,
            walls=self.walls,
        )

    def _features(self, state: EnvState) -> jax.Array:
        s = state.scene
        obs = observe(
            self.position(state), s.target, s.centers, s.radii, s.mask, s.robot_radius, s.d_max, offset=s.offset,
            size=s.walls,
        )  # fmt: skip
        return encode(obs, self.encoding)
