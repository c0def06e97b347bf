"""jaxnav as a gymnax environment: `NavEnv`, its state and parameters, and its spaces.

An optional extra (`pip install "jaxnav[rl]"`, which brings gymnax): the rest of
jaxnav does not import it. `NavEnv` subclasses gymnax's `Environment`, so its
`reset`/`step` work with `jit`, `vmap`, `lax.scan` and gymnax's wrappers
(`gymnax.wrappers.LogWrapper`, ...). One step is one RK4 step of the vector field
and the statuses of `jaxnav.rollout`, with the turn angle `eps` as the action.
"""

try:
    import gymnax as _gymnax  # noqa: F401
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError('jaxnav.env needs gymnax: pip install "jaxnav[rl]" (or pip install gymnax)') from e

from jaxnav.env._navenv import (
    EnvParams as EnvParams,
    EnvState as EnvState,
    HeldTurn as HeldTurn,
    NavEnv as NavEnv,
    suite_pool as suite_pool,
)

__all__ = ["EnvParams", "EnvState", "HeldTurn", "NavEnv", "suite_pool"]
