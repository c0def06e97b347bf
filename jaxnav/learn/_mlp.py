"""The paper's two-network controller, `eps = y1 * y2 * eps_max`, and its input encodings.

ANN1 (tanh hidden and output) gives the turn direction `y1` in (-1, 1), trained
on the teacher's labels -1 (right), 0 (none), +1 (left); ANN2 (sigmoid hidden and
output) gives the turn size `y2 = |eps| / eps_max` in (0, 1). Both see the same
raw features of the nearest obstacle and the target:

- `"paper"` (default, the paper's inputs): `(R, phi, theta)`, raw angles in
  `(-pi, pi]`. The labels depend on `theta - phi` only, whose wrap at +-pi cuts
  the input square into diagonal bands, so the networks must learn those bands.
- `"relative"`: `(R, sin delta, cos delta)`, `delta = theta - phi`; continuous,
  and it needs no `atan2` (the most expensive operation on a CPU).
- `"aware"`: `(R, sin delta, cos delta, d)`, the relative encoding and the
  distance `d` to the target centre: what the target-aware rule
  (`TeacherController(target_aware=True)`) uses. With `SimConfig(walls=True)` the
  nearest obstacle, and so `R` and `delta`, include the walls, in every encoding.

Each network carries its own input scaling (`jaxnav.Net`), so a saved
controller applies to raw features.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxnav._checks import HALF_PI, check_flag, check_scalar
from jaxnav._errors import JaxnavError
from jaxnav.learn._nn import ACTIVATIONS, Net, check_net, net_apply, net_apply_fast
from jaxnav.sim._controllers import checked_pytree
from jaxnav.sim._observe import Observation

ENCODINGS = ("paper", "relative", "aware")
FEATURE_NAMES = {
    "paper": ("R", "phi", "theta"),
    "relative": ("R", "sin_delta", "cos_delta"),
    "aware": ("R", "sin_delta", "cos_delta", "d"),
}


def check_encoding(encoding: str) -> str:
    """`encoding` if it names one of `ENCODINGS`."""
    if not isinstance(encoding, str) or encoding not in ENCODINGS:
        raise JaxnavError(f"encoding: unknown {encoding!r}, expected one of {list(ENCODINGS)}")
    return encoding


def encode(obs: Observation, encoding: str = "paper") -> jax.Array:
    """The `[F]` network input of one observation (`F = len(FEATURE_NAMES[encoding])`)."""
    if encoding == "paper":
        return jnp.stack([obs.R, obs.phi, obs.theta])
    if encoding == "relative":
        return jnp.stack([obs.R, obs.sin_delta, obs.cos_delta])
    if encoding == "aware":
        return jnp.stack([obs.R, obs.sin_delta, obs.cos_delta, obs.d])
    raise JaxnavError(f"encoding: unknown {encoding!r}, expected one of {list(ENCODINGS)}")


def _static(default):
    return dataclasses.field(default=default, metadata=dict(static=True))


def _check_activations(acts, name: str) -> tuple[str, str]:
    if isinstance(acts, str) or not isinstance(acts, (tuple, list)) or len(acts) != 2:
        raise JaxnavError(f"{name}: need (hidden, output) activation names, got {acts!r}")
    for a in acts:
        if a not in ACTIVATIONS:
            raise JaxnavError(f"{name}: unknown activation {a!r}, expected one of {sorted(ACTIVATIONS)}")
    return tuple(acts)


@checked_pytree
@dataclasses.dataclass(frozen=True)
class MLPController:
    """The paper's neural controller: `eps = y1 * y2 * eps_max`.

    A pytree: the layers and scalings of both networks and `eps_max` are leaves
    (so a rollout is differentiable in them and they can be vmapped); the
    encoding, the activations and the two switches are static.

    Construction checks the networks (`jaxnav.learn._nn.check_net`): each layer's
    `w: [n_in, n_out]` and `b: [n_out]` chain, the first layer takes one input per
    feature of the encoding, each network has one output, arrays are float32 or
    float64 and, when concrete, finite. A `JaxnavError` names the first bad array.
    As for every controller, JAX's rebuilding of the pytree skips the checks
    (`jaxnav.sim._controllers.checked_pytree`).

    Attributes:
        ann1: direction network (`Net`), one input per feature of the encoding, 1 output.
        ann2: angle network (`Net`), likewise.
        eps_max: turn scale, radians, a finite scalar >= 0: `eps = y1 * y2 * eps_max`, clipped
            to `[-pi/2, pi/2]` (Theorem 1's condition). Imitation sets `pi/2`; since `|y1 y2| < 1`,
            fine-tuning may raise it a little to let the largest turn reach `pi/2`, so there is
            no upper bound: the clip keeps the turn within `pi/2`.
        encoding: "paper" `(R, phi, theta)`, "relative" `(R, sin delta, cos delta)` or
            "aware" `(R, sin delta, cos delta, d)`.
        round_direction: round `y1` to {-1, 0, +1} (an evaluation option; the
            gradient through `y1` is then zero).
        act1: (hidden, output) activations of ANN1, default tanh, tanh.
        act2: (hidden, output) activations of ANN2, default sigmoid, sigmoid.
        fast: float32 forward passes through `jaxnav.learn._nn.net_apply_fast` (sigmoids
            written through tanh, scaling folded into the first layer,
            `jaxnav._fast.fastmath.tanh`): faster MLP rollouts, statuses equal to the
            float64 plain formulas on >= 99.9 % of episodes (tests/test_fastpath.py).
            False: `jaxnav.learn._nn.net_apply`, the plain formulas. Float64 is always plain.
    """

    ann1: Net
    ann2: Net
    eps_max: float = HALF_PI
    encoding: str = _static("paper")
    round_direction: bool = _static(False)
    act1: tuple[str, str] = _static(("tanh", "tanh"))
    act2: tuple[str, str] = _static(("sigmoid", "sigmoid"))
    fast: bool = _static(True)

    def __post_init__(self):
        check_encoding(self.encoding)
        n_in = len(FEATURE_NAMES[self.encoding])
        why = f"encoding {self.encoding!r} has {n_in} features {FEATURE_NAMES[self.encoding]}"
        check_net(self.ann1, "ann1", n_in=n_in, n_out=1, why=why)
        check_net(self.ann2, "ann2", n_in=n_in, n_out=1, why=why)
        check_scalar(self.eps_max, "eps_max", minimum=0.0)
        # Static fields are hashed by jit: a list of names would not hash, a tuple does.
        object.__setattr__(self, "act1", _check_activations(self.act1, "act1"))
        object.__setattr__(self, "act2", _check_activations(self.act2, "act2"))
        check_flag(self.round_direction, "round_direction")
        check_flag(self.fast, "fast")

    def features(self, obs: Observation) -> jax.Array:
        """The raw `[F]` input of both networks."""
        return encode(obs, self.encoding)

    def outputs(self, obs: Observation) -> tuple[jax.Array, jax.Array]:
        """`(y1, y2)`, the two networks' scalar outputs (y1 rounded if asked)."""
        x = self.features(obs)
        apply = net_apply_fast if self.fast else net_apply
        y1 = apply(self.ann1, x, *self.act1)[0]
        y2 = apply(self.ann2, x, *self.act2)[0]
        if self.round_direction:
            y1 = jnp.round(y1)
        return y1, y2

    def direction(self, obs: Observation) -> jax.Array:
        """ANN1's output `y1` (continuous unless `round_direction`)."""
        return self.outputs(obs)[0]

    def magnitude(self, obs: Observation) -> jax.Array:
        """ANN2's output `y2`, the predicted `|eps| / eps_max`."""
        return self.outputs(obs)[1]

    def __call__(self, obs: Observation) -> jax.Array:
        y1, y2 = self.outputs(obs)
        # |y1 y2| < 1, so with eps_max <= pi/2 the clip never acts (the result is
        # bit-identical); it keeps Theorem 1's |eps| <= pi/2 for a fine-tuned
        # eps_max above pi/2 (`finetune.tune_mask("eps_max")`).
        return jnp.clip(y1 * y2 * self.eps_max, -HALF_PI, HALF_PI)

    def replace(self, **changes) -> MLPController:
        return dataclasses.replace(self, **changes)

    @property
    def widths(self) -> tuple[int, int]:
        """Hidden widths of ANN1 and ANN2."""
        return self.ann1.sizes[1], self.ann2.sizes[1]
