"""`jaxnav benchmark`: robot-steps per second against a vectorised NumPy implementation.

The options are parsed and checked here (sizes against the memory, the output files
probed) before `jaxnav.bench`'s `main` starts any work. `main(argv)` is the same
command for `python experiments/benchmark.py`.
"""

from __future__ import annotations

import argparse

from jaxnav._checks import check_memory
from jaxnav.bench import _benchmark as benchmark
from jaxnav.cli import _options as opt
from jaxnav.cli._common import workspace_bytes
from jaxnav.runs._io import probe_output


def cpu_devices(text: str) -> int:
    """An XLA CPU device count in [1, MAX_CPU_DEVICES]."""
    value = opt.int_at_least(1)(text)
    if value > benchmark.MAX_CPU_DEVICES:
        raise argparse.ArgumentTypeError(f"need at most {benchmark.MAX_CPU_DEVICES} devices, got {value}")
    return value


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "benchmark",
        help="robot-steps per second against a vectorised NumPy implementation (jaxnav.benchmark)",
        description=benchmark.__doc__.split("\n\n")[0],
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="the ~2 minute preset (default)")
    g.add_argument("--full", action="store_true", help="the full preset (more points and repeats, ablations)")
    p.add_argument("--out", default="benchmark.json", metavar="FILE", help="JSON result file (written atomically)")
    p.add_argument("--plot", default="benchmark.png", metavar="FILE", help="PNG plot (written atomically); '' for none")
    p.add_argument("--batch", type=opt.int_at_least(1), metavar="B", help="episodes of the main table")
    p.add_argument("--steps", type=opt.step_count, metavar="T", help="RK4 steps of the main table")
    p.add_argument("--repeats", type=opt.int_at_least(1), metavar="R", help="alternating repeats")
    p.add_argument(
        "--cpu-devices",
        type=cpu_devices,
        default=None,
        metavar="D",
        help="split the batch over this many XLA CPU devices, 1 to "
        f"{benchmark.MAX_CPU_DEVICES} (jax_num_cpu_devices; must be set before JAX starts, so only from this "
        "command line); default: the devices a plain `import jaxnav` has (one, unless JAX_NUM_CPU_DEVICES "
        "says more), so that the public rows are what a user's call gets",
    )
    p.set_defaults(func=run, compile_cache=False)  # it measures compile times


def run(args) -> int:
    """The `benchmark` handler: sizes and outputs are checked before the benchmark starts."""
    preset = "full" if args.full else "quick"
    overrides = {
        k: v for k, v in dict(batch=args.batch, steps=args.steps, repeats=args.repeats).items() if v is not None
    }
    # The largest batch's workspaces, drawn in blocks and joined (so twice for a moment).
    sizes = benchmark.PRESETS[preset]
    batch = max(overrides.get("batch", 0), *sizes["batch_sizes"])
    k = max(sizes["obstacles"], *sizes["obstacle_counts"])
    check_memory(2 * batch * workspace_bytes(k), f"--batch {batch:,}", hint="take a smaller --batch")
    for path, flag in ((args.out, "--out"), (args.plot, "--plot")):
        if path:
            probe_output(path, "file", flag)
    return benchmark.main(
        preset, out=args.out or None, plot=args.plot or None, cpu_devices=args.cpu_devices, **overrides
    )


def main(argv=None) -> int:
    """`python experiments/benchmark.py [--quick | --full] [--out F] [--plot F] ...`: `jaxnav benchmark ...`,
    through the same parser and error handler."""
    import sys

    from jaxnav.cli._main import main as cli_main

    return cli_main(["benchmark", *(sys.argv[1:] if argv is None else argv)])
