"""The `jaxnav suite` command: controllers on the held-out worlds of the hard suites.

Every chosen
controller runs on the same test worlds of every chosen suite (see
`jaxnav.runs`); the command writes DIR/suite.md (the table and the paired sign
tests), DIR/suite.csv (one row per suite and controller), DIR/suite.json (rows,
sign tests, per-episode statuses, suite parameters, the command) and
DIR/suite.png, and prints the table.

    jaxnav suite --controllers paper,improved,apf --n 4096 --out runs/suite
    jaxnav suite --controllers paper --mlp net=runs/net.npz --mlp net+w=runs/net.npz+walls \\
        --suites near-target,narrow-gaps --n 1024 --out runs/suite-mlp
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import check_sampling_memory, holds_outputs, info, open_results
from jaxnav.runs._suites import CONTROLLER_NAMES, SPLITS, SUITES, named_entries

STEM = "suite"


def _name_list(known, what: str):
    def parse(text: str) -> list[str]:
        names = [t.strip() for t in text.split(",")]
        if any(not t for t in names):
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}")
        for t in names:
            if t not in known:
                raise argparse.ArgumentTypeError(f"unknown {what[:-1]} {t!r} (choose from {', '.join(known)})")
        if len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"a name is given twice in {text!r}")
        return names

    return parse


def _mlp_spec(text: str) -> tuple[str, Path, bool]:
    """`LABEL=FILE` or `LABEL=FILE+walls`."""
    label, sep, path = text.partition("=")
    label = label.strip()
    walls = path.endswith("+walls")
    if walls:
        path = path[: -len("+walls")]
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(f"expected LABEL=FILE or LABEL=FILE+walls, got {text!r}")
    if "," in label:
        raise argparse.ArgumentTypeError(f"a label may not contain a comma, got {label!r}")
    return label, Path(path), walls


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "suite",
        help="controllers on the held-out test worlds of the hard suites (success, failures, sign tests)",
        description="Runs every controller on the same held-out worlds of every suite (jaxnav.suites)\n"
        "and writes DIR/suite.md, suite.csv, suite.json and suite.png; prints the table.\n\n"
        "Controllers: paper (the paper's teacher, walls off), improved (the target-aware teacher\n"
        "with walls), apf, apf+walls, and networks given by --mlp LABEL=FILE[+walls].\n"
        f"Suites: {', '.join(SUITES)}.\n"
        "The horizon of a suite is --horizon-factor times its slowest obstacle-free t*, the\n"
        "same for every controller. Results are for --split test; train and select models on\n"
        "train and val only.",
        epilog="example:\n  jaxnav suite --controllers paper,improved,apf --n 4096 --out runs/suite\n"
        "  jaxnav suite --controllers paper --mlp net=net.npz --mlp net+walls=net.npz+walls \\\n"
        "      --suites near-target,narrow-gaps --n 1024 --out runs/suite-mlp",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--controllers",
        type=_name_list(CONTROLLER_NAMES, "controllers"),
        default=None,
        metavar="NAME[,NAME...]",
        help=f"from {', '.join(CONTROLLER_NAMES)} (default paper,improved; none if only --mlp is given)",
    )
    p.add_argument(
        "--mlp",
        type=_mlp_spec,
        action="append",
        default=[],
        metavar="LABEL=FILE[+walls]",
        help="a network saved by jaxnav train or finetune, labelled LABEL; +walls runs it with walls (repeatable)",
    )
    p.add_argument(
        "--suites",
        type=_name_list(tuple(SUITES), "suites"),
        default=None,
        metavar="NAME[,NAME...]",
        help="suites to run (default all)",
    )
    p.add_argument("--split", choices=tuple(SPLITS), default="test", help="which worlds (default test)")
    p.add_argument("--n", type=opt.int_at_least(1), default=1024, metavar="N", help="worlds per suite (default 1024)")
    p.add_argument("--seed", type=opt.seed, default=0, metavar="S", help="random seed, jax.random.key(S) (default 0)")
    p.add_argument(
        "--horizon-factor",
        type=opt.positive,
        default=2.0,
        metavar="F",
        help="horizon in multiples of the slowest obstacle-free t* of a suite (default 2)",
    )
    opt.add_chunk_option(p)
    opt.add_out_option(p)
    opt.add_quiet_option(p)
    p.set_defaults(func=run)


def _slots(world) -> int:
    """Obstacle slots `K` of a suite's drawn worlds."""
    return world.slots if hasattr(world, "slots") else int(world.n_obstacles[1])


@holds_outputs
def run(args) -> int:
    """The `suite` handler."""
    import jax

    from jaxnav.learn._netfile import load_mlp
    from jaxnav.runs import _io as io
    from jaxnav.runs._suites import check_entries, evaluate_suite
    from jaxnav.sim._controllers import strong_leaves

    names = args.controllers if args.controllers is not None else ([] if args.mlp else ["paper", "improved"])
    labels = list(names)
    for label, _, _ in args.mlp:
        if label in labels:
            raise JaxnavError(f"--mlp: the label {label!r} is used twice")
        labels.append(label)
    entries = named_entries(names)
    for label, path, walls in args.mlp:
        entries[label] = (strong_leaves(load_mlp(path)[0]), walls)
    check_entries(entries)  # walls requested where SimConfig has none: refused before any work
    suites = args.suites if args.suites is not None else list(SUITES)
    k = max(_slots(SUITES[name].world) for name in suites)
    check_sampling_memory(len(suites) * args.n, k, f"--n {args.n:,} worlds for each of {len(suites)} suite(s)")
    results = open_results(args, args.out)

    result = evaluate_suite(
        entries,
        suites=args.suites,
        n=args.n,
        key=jax.random.key(args.seed),
        split=args.split,
        horizon_factor=args.horizon_factor,
        chunk_size=args.chunk_size,
        progress=not args.quiet,
    )
    extra = dict(
        command=["jaxnav", *args.argv] if hasattr(args, "argv") else None,
        seed=args.seed,
        controllers={label: {"walls": walls, "type": type(ctl).__name__} for label, (ctl, walls) in entries.items()},
        mlp_files={label: str(path) for label, path, _ in args.mlp},
        versions=io.run_info(),
    )
    result.write(results.stage, STEM, extra=extra)
    written = results.publish()
    print(result.markdown())
    info(args.quiet, "wrote " + ", ".join(str(p) for p in written))
    return 0
