"""The `jaxnav` command line (also `python -m jaxnav`): one parser, one error handler.

Commands, one module each:
    evaluate   Monte Carlo evaluation of a controller on sampled workspaces (`_evaluate`).
    plot       Fig. 7-style trajectories; with --robot arm, Fig. 9-style arm figures (`_plot`).
    sweep      a grid of settings x controllers, compiled once per controller type (`_sweep`).
    finetune   gradient fine-tuning of a saved MLP through differentiable rollouts (`_finetune`).
    reproduce  the paper's results and the Monte Carlo tables (`_reproduce`).
    benchmark  robot-steps per second against NumPy (`_benchmark`).
    teach, train, record   the neural controller's data and training (`_teach`, `_train`, `_record`).
    suite      controllers on the held-out worlds of the hard suites (`_suite`).
    cache      the compiled programs kept between runs (`_cache`).

Every command but `benchmark` and `cache` first points JAX's persistent
compilation cache at the command line's folder (`_cache.enable_compile_cache`), so
a rerun reads its compiled kernels back instead of compiling them again.

Bad arguments, and any `JaxnavError` from the library, print one line
`jaxnav: error: <message>` on stderr and exit with status 2, no traceback. A
command refuses what it can before any work: it builds and checks its configs,
checks step counts and horizons against the integrator's counter
(`check_horizon_bound`) and array sizes against the memory available
(`check_sampling_memory`, `check_trajectory_memory`), loads its networks, and
then probes and locks its output (`_common.open_results` for a results folder, published as one
unit; `_common.open_result_file` for one file), all before it samples or simulates.

Adding a command: a module with `add_parser(subparsers)` (which builds its parser
from the shared options of `_options` and calls `set_defaults(func=run)`) and
`run(args) -> int` (decorated with `_common.holds_outputs`, which releases its output locks when
it ends), listed in `COMMANDS`. Controllers come from
`_common.make_controller` (names in `_options.CONTROLLERS`), robots from `make_robot`.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import jax

import jaxnav
from jaxnav._errors import JaxnavError
from jaxnav.cli import (
    _benchmark,
    _cache,
    _evaluate,
    _finetune,
    _plot,
    _record,
    _reproduce,
    _suite,
    _sweep,
    _teach,
    _train,
)
from jaxnav.cli._common import PROG, STEP_WARNING

COMMANDS = (_evaluate, _plot, _sweep, _finetune, _reproduce, _benchmark, _teach, _train, _record, _suite, _cache)
"""The command modules, in the order `jaxnav --help` lists them."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, `jaxnav: error: ...`, exit 2."""

    def error(self, message):
        _fail(message)


def _fail(message: str, code: int = 2):
    print(f"{PROG}: error: {' '.join(str(message).splitlines())}", file=sys.stderr)
    sys.exit(code)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command; each subcommand's `func` is its handler."""
    parser = _Parser(prog=PROG, description="jaxnav: batched JAX simulation of a neural navigation controller.")
    parser.add_argument("--version", action="version", version=f"jaxnav {jaxnav.__version__} (jax {jax.__version__})")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        command.add_parser(subparsers)
    return parser


def main(argv=None) -> int:
    """Runs the command line; returns 0, or exits with status 2 on bad input (one line on stderr)."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = build_parser().parse_args(argv)
    args.argv = argv
    if getattr(args, "compile_cache", True):
        _cache.enable_compile_cache()
    try:
        with warnings.catch_warnings():
            # The commands print the step-length warning as one line before the work
            # (`_common.warn_step_length`); the library's, on the drawn obstacles, would repeat it.
            warnings.filterwarnings("ignore", message=STEP_WARNING, category=UserWarning)
            return int(args.func(args) or 0)
    except JaxnavError as e:
        _fail(str(e))
    except KeyboardInterrupt:
        _fail("interrupted", code=130)
    except OSError as e:
        _fail(f"{e.filename or ''}{': ' if e.filename else ''}{e.strerror or e}", code=1)
    except OverflowError as e:  # a number beyond what a check foresaw: still one line, not a traceback
        _fail(f"a value is too large for the simulator ({e})")
