"""`jaxnav reproduce`: the paper's results and the Monte Carlo tables, in one directory."""

from __future__ import annotations

import argparse
from pathlib import Path

from jaxnav.cli import _options as opt
from jaxnav.cli._common import holds_outputs, open_results


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "reproduce",
        help="the main job: re-create the paper's results and the Monte Carlo tables",
        description="Makes teacher data (the paper's ten-workspace preset and a large one), trains ANN1 and\n"
        "ANN2, evaluates teacher, MLP and APF on fresh workspaces for the point mass and the RP arm,\n"
        "draws the Fig. 7 and Fig. 9 scenarios, checks Lemma 1, Claims 1-3 and Theorem 1, and writes\n"
        "DIR/report.md, DIR/results.json, CSV tables and PNG figures. The numbers depend on --seed only.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    size = p.add_mutually_exclusive_group()
    size.add_argument(
        "--quick",
        action="store_const",
        const="quick",
        dest="preset",
        help="small sizes, about 2 minutes (most of it compilation)",
    )
    size.add_argument(
        "--full",
        action="store_const",
        const="full",
        dest="preset",
        help="100,000 episodes per table and a wider network",
    )
    p.add_argument("--seed", type=opt.seed, default=0, help="the seed every random draw derives from (default 0)")
    opt.add_quiet_option(p, "no progress lines")
    p.set_defaults(func=run, preset="default")


@holds_outputs
def run(args) -> int:
    """The `reproduce` handler."""
    from jaxnav.paper._reproduce import reproduce

    results = open_results(args, args.out)
    out_dir = results.path
    reproduce(results, preset=args.preset, seed=args.seed, progress=not args.quiet)
    results.publish()
    print(f"jaxnav reproduce: wrote {out_dir / 'report.md'}, results.json, point_mass.csv, arm.csv, figures/")
    return 0
