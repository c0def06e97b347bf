"""Kernel options: the switches of the simulation kernel, one static argument.

Every entry point that runs the batched driver (`rollout`, `evaluate`,
`evaluate_arrays`, `sweep`, the suites, fine-tuning's evaluation and the
benchmark) takes a `KernelOptions` and passes it down unchanged, as a static
(hashable) argument of the jitted kernels. The defaults are what users get; the
benchmark's ablations pass other values instead of changing any module state.
None of these switches changes the mathematics: with the defaults, and with any
of `store`, `pack`, `scalarize` or `unroll` changed, the same formulas are
integrated; only how XLA is asked to compile them differs.
"""

from __future__ import annotations

import dataclasses

from jaxnav._errors import JaxnavError

STORE_MODES = ("cond", "divide", "none")


@dataclasses.dataclass(frozen=True)
class KernelOptions:
    """How the simulation kernel is compiled and placed; frozen and hashable (a static argument).

    Attributes:
        store: how each RK stage derivative is made a stored value that XLA CPU does
            not recompute inside the obstacle reduction: `"cond"` (passed through a
            `lax.cond` whose predicate is always true), `"divide"` (divided by a
            traced 1.0) or `"none"` (left to XLA's fusion).
        pack: carry a two-component state as one complex scalar, so that each RK
            stage is one fused loop rather than one per component.
        scalarize: evaluate the controller through `jaxnav._fast.scalarize.scalarized`
            (its small arrays split into scalars, so it fuses into the RK stage).
        devices: `"auto"`: split a batch over every local device at top level
            (several GPUs, or CPU devices from `jaxnav.runs.set_cpu_devices`); `1`:
            run on one device.
        unroll: RK4 steps per iteration of the time loop in top-level calls on at
            least `unroll_min_batch` episodes. The default, one, compiles the step
            once; on XLA CPU more steps per iteration lengthen compilation without
            speeding the loop (`docs/performance.md`). Calls nested in a user's `jit` or `grad` and
            smaller batches always run one step per iteration: inside checkpointed
            blocks unrolling slows the backward pass and lengthens its compilation.
        unroll_min_batch: the smallest batch (episodes per compiled call) that is unrolled.
        vector_width: `xla_cpu_prefer_vector_width` of the top-level kernels, in bits
            (512 uses AVX-512 where the CPU has it); None leaves XLA's default.
        region_copy_insertion: `xla_cpu_copy_insertion_use_region_analysis`: without
            it XLA copies the carry buffers of the time loop every step.
    """

    store: str = "cond"
    pack: bool = True
    scalarize: bool = True
    devices: str | int = "auto"
    unroll: int = 1
    unroll_min_batch: int = 4096
    vector_width: int | None = 512
    region_copy_insertion: bool = True

    def __post_init__(self):
        if self.store not in STORE_MODES:
            raise JaxnavError(f"store: need one of {', '.join(STORE_MODES)}, got {self.store!r}")
        for name in ("pack", "scalarize", "region_copy_insertion"):
            if not isinstance(getattr(self, name), bool):
                raise JaxnavError(f"{name}: need True or False, got {getattr(self, name)!r}")
        if self.devices != "auto" and not (_is_int(self.devices) and self.devices == 1):
            raise JaxnavError(f"devices: need 'auto' or 1, got {self.devices!r}")
        for name in ("unroll", "unroll_min_batch"):
            v = getattr(self, name)
            if not (_is_int(v) and v >= 1):
                raise JaxnavError(f"{name}: need an integer >= 1, got {v!r}")
        if self.vector_width is not None and not (_is_int(self.vector_width) and self.vector_width > 0):
            raise JaxnavError(f"vector_width: need None or a positive number of bits, got {self.vector_width!r}")

    def replace(self, **changes) -> KernelOptions:
        """A copy with the fields in `changes` changed (validated); returns the new `KernelOptions`."""
        return dataclasses.replace(self, **changes)

    def compiler_options(self) -> dict:
        """The per-computation XLA options of the top-level kernels, as a dict for `jax.jit(compiler_options=...)`.

        No global flags are set; other backends than XLA CPU ignore these options.
        """
        opts = {}
        if self.vector_width is not None:
            opts["xla_cpu_prefer_vector_width"] = int(self.vector_width)
        if self.region_copy_insertion:
            opts["xla_cpu_copy_insertion_use_region_analysis"] = True
        return opts

    def for_call(self, batch: int, *, nested: bool) -> KernelOptions:
        """These options with `unroll` resolved for one call on `batch` episodes.

        Args:
            batch: episodes per compiled call.
            nested: True inside a user's transformation (`jit`, `grad`, `vmap`).

        Returns:
            The same options, with `unroll = 1` for nested calls and batches under
            `unroll_min_batch`.
        """
        if nested or batch < self.unroll_min_batch:
            return self if self.unroll == 1 else self.replace(unroll=1)
        return self


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


DEFAULT_OPTIONS = KernelOptions()


def check_options(options) -> KernelOptions:
    """`options`, or `DEFAULT_OPTIONS` for None; anything but a `KernelOptions` raises `JaxnavError`."""
    if options is None:
        return DEFAULT_OPTIONS
    if not isinstance(options, KernelOptions):
        raise JaxnavError(f"options: expected a jaxnav.KernelOptions, got {type(options).__name__}")
    return options
