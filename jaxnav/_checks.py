"""Checks of arguments on the host, shared by the API and the command line.

Each check raises a `JaxnavError` whose one-line message names the argument, the
value and what is expected. The limits live here once, so a controller or a
config built in Python is held to the same bounds as the CLI option that sets it.

Values that are JAX tracers (inside `jit`, `vmap`, `grad` or a sweep over traced
parameters) are not read: only their shape and dtype, which are static, are
checked. So the checks never force a value to the host and never change what is
compiled.
"""

from __future__ import annotations

import math
import operator
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._errors import JaxnavError

# The integrator's complex state packing (and XLA's CPU kernels) exist for these
# only: float16 cannot hold the workspace padding, and bfloat16 has no complex type.
SUPPORTED_DTYPES = ("float32", "float64")

# The integrator counts steps in int32 (the scan indices and the step of every
# state), so a larger count would overflow there, after compiling.
MAX_STEPS = 2**31 - 1

HALF_PI = math.pi / 2
# float32(pi/2) rounds up, by 4.4e-8: a float32 controller at the limit must pass.
_EPS_MAX_UPPER = float(np.float32(HALF_PI))


def is_traced(value) -> bool:
    """Whether any leaf of `value` is a JAX tracer."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(value))


def check_flag(value, name: str) -> bool:
    """`value` must be True or False (a Python or NumPy bool)."""
    if not isinstance(value, (bool, np.bool_)):
        raise JaxnavError(f"{name}: need True or False, got {value!r}")
    return bool(value)


def check_count(value, name: str, minimum: int = 1) -> int:
    """An integer `>= minimum`; a bool is refused, although Python counts `True` as 1.

    Returns:
        The value as an `int`.
    """
    if isinstance(value, (bool, np.bool_)):
        raise JaxnavError(f"{name}: need an integer >= {minimum}, got the bool {bool(value)}")
    try:
        count = operator.index(value)
    except TypeError:
        raise JaxnavError(f"{name}: need an integer >= {minimum}, got {value!r}") from None
    if count < minimum:
        raise JaxnavError(f"{name}: need an integer >= {minimum}, got {count}")
    return count


def as_key(key, name: str = "key") -> jax.Array:
    """A JAX PRNG key: a `jax.random.key(...)`, a raw `uint32[2]` key, or an int seed.

    Raises:
        JaxnavError: for anything else (a bool, a float, an array of another shape).
    """
    if isinstance(key, (int, np.integer)) and not isinstance(key, (bool, np.bool_)):
        if not 0 <= int(key) < 2**32:
            raise JaxnavError(f"{name}: an int seed must lie in [0, 2^32), got {int(key)}")
        return jax.random.key(int(key))
    if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key) and key.shape == ():
        return key
    if isinstance(key, (jax.Array, np.ndarray)) and key.dtype == np.uint32 and key.shape == (2,):
        return key
    raise JaxnavError(f"{name}: expected jax.random.key(seed) or an int seed, got {type(key).__name__}")


def check_steps(value, name: str = "steps") -> int:
    """A step count: an integer in `[1, MAX_STEPS]`, the range of the integrator's int32 step counter.

    Returns:
        The value as an `int`.
    """
    count = check_count(value, name, 1)
    if count > MAX_STEPS:
        raise JaxnavError(f"{name}: {count:,} steps is more than the {MAX_STEPS:,} that the integrator counts (int32)")
    return count


def available_memory() -> int | None:
    """Bytes of memory a new allocation can get: `MemAvailable` where the kernel reports it, else the
    physical memory; None where neither is known."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def check_memory(nbytes: int, what: str, hint: str = "") -> None:
    """Refuses a request whose arrays would not fit in the memory available now.

    Args:
        nbytes: the estimated size of the arrays, bytes.
        what: what needs them, for the message (it names the options or arguments).
        hint: how to make the request smaller, appended to the message.

    Raises:
        JaxnavError: with both sizes in GB, when `nbytes` exceeds `available_memory()`.
    """
    available = available_memory()
    if available is None or nbytes <= available:
        return
    more = f"; {hint}" if hint else ""
    raise JaxnavError(
        f"{what}: needs about {nbytes / 1e9:,.1f} GB of memory, more than the {available / 1e9:,.1f} GB available{more}"
    )


def check_dtype(dtype, name: str = "dtype") -> jnp.dtype:
    """A dtype the simulator supports (`SUPPORTED_DTYPES`).

    Returns:
        The dtype as a `jnp.dtype`.
    """
    try:
        d = jnp.dtype(dtype)
    except TypeError:
        raise JaxnavError(f"{name}: {dtype!r} is not a dtype, expected one of {list(SUPPORTED_DTYPES)}") from None
    if d.name not in SUPPORTED_DTYPES:
        raise JaxnavError(f"{name}: {d.name} is not supported, expected one of {list(SUPPORTED_DTYPES)}")
    return d


def check_scalar(value, name: str, *, minimum: float | None = None, positive: bool = False, maximum=None, expect=""):
    """A real, finite scalar, optionally `>= minimum`, `> 0` and `<= maximum`.

    Args:
        value: a Python number, a NumPy or JAX scalar, or a tracer (whose shape alone
            is checked).
        name: the argument's name, for the message.
        minimum: smallest allowed value.
        positive: the value must be above 0.
        maximum: largest allowed value.
        expect: the allowed range as the message states it; default built from the bounds.
    """
    if not expect:
        parts = (["> 0"] if positive else []) + ([f">= {minimum:g}"] if minimum is not None else [])
        parts += [f"<= {maximum:g}"] if maximum is not None else []
        expect = "a finite number" + (" " + " and ".join(parts) if parts else "")
    if isinstance(value, jax.core.Tracer):
        if value.ndim != 0:
            raise JaxnavError(f"{name}: need a scalar, got a traced array of shape {list(value.shape)}")
        return
    if isinstance(value, (bool, np.bool_)):
        raise JaxnavError(f"{name}: need {expect}, got the bool {bool(value)}")
    try:
        arr = np.asarray(value)
    except Exception:
        raise JaxnavError(f"{name}: need {expect}, got {value!r}") from None
    if arr.dtype.kind not in "iuf":
        raise JaxnavError(f"{name}: need {expect}, got {value!r} of dtype {arr.dtype}")
    if arr.shape != ():
        raise JaxnavError(f"{name}: need a scalar, {expect}, got an array of shape {list(arr.shape)}")
    v = float(arr)
    if not math.isfinite(v):
        raise JaxnavError(f"{name}: need {expect}, got {v}")
    if (positive and not v > 0) or (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise JaxnavError(f"{name}: need {expect}, got {v:g}")


def check_eps_max(value, name: str = "eps_max") -> None:
    """The largest turn of a rule-based controller: a scalar in `[0, pi/2]` (Theorem 1's condition).

    0 disables turning. The CLI's `--eps-max` is held to the same range.
    """
    check_scalar(
        value, name, minimum=0.0, maximum=_EPS_MAX_UPPER, expect="0 <= eps_max <= pi/2 (Theorem 1's condition)"
    )


def robot_keyword(robot, arm, who: str):
    """The robot of a function that took `arm=` before it took `robot=`.

    `arm=` still works for one release, with a `DeprecationWarning`; giving both is an error.

    Args:
        robot: the `robot=` argument (None: the point mass).
        arm: the deprecated `arm=` argument (None when not given).
        who: the function's name, for the messages.

    Returns:
        The robot to use, or None for the point mass.
    """
    if arm is None:
        return robot
    if robot is not None:
        raise JaxnavError(f"{who}: pass the robot as robot= only (arm= is its deprecated name)")
    warnings.warn(f"{who}: arm= is deprecated, pass robot= instead", DeprecationWarning, stacklevel=3)
    return arm
