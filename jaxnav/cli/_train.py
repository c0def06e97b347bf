"""`jaxnav train`: ANN1 (direction) and ANN2 (angle) trained on a dataset, saved as a controller."""

from __future__ import annotations

import json
import math
import os
import time

from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import holds_outputs, info, open_result_file
from jaxnav.learn._mlp import ENCODINGS


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train ANN1 (direction) and ANN2 (angle) on a dataset and save the controller",
        description="Trains the paper's two one-hidden-layer networks (tanh ANN1, sigmoid ANN2) on a dataset "
        "from `jaxnav teach` or `jaxnav record`, prints progress per epoch, writes the loss curves "
        "(JSON, CSV, PNG) and the controller file for `jaxnav evaluate --controller mlp --params FILE`.",
    )
    p.add_argument("--data", required=True, help="dataset file (.npz)")
    p.add_argument("--width", type=opt.int_at_least(1), required=True, help="hidden neurons of ANN1 (and ANN2)")
    p.add_argument("--width2", type=opt.int_at_least(1), default=None, help="hidden neurons of ANN2 (default --width)")
    p.add_argument("--out", required=True, help="controller file (.npz)")
    p.add_argument("--encoding", choices=ENCODINGS, default="paper", help="network inputs (default paper)")
    p.add_argument("--epochs", type=opt.int_at_least(1), default=30, help="passes over the data (default 30)")
    p.add_argument("--batch-size", type=opt.int_at_least(1), default=256, help="minibatch size (default 256)")
    p.add_argument("--lr", type=opt.positive, default=3e-3, help="learning rate (default 3e-3)")
    p.add_argument(
        "--optimizer", choices=("adam", "sgd", "paper"), default="adam", help="adam (default), sgd, or the paper's rule"
    )
    p.add_argument("--schedule", choices=("constant", "cosine", "exponential"), default="cosine")
    p.add_argument("--scaling", choices=("standard", "range", "none"), default="standard", help="input scaling")
    p.add_argument("--ann2-samples", choices=("all", "turning"), default="all", help="ANN2's training samples")
    p.add_argument("--val-fraction", type=opt.share, default=0.2, help="episodes held out (default 0.2)")
    p.add_argument("--seed", type=opt.seed, default=0, help="random seed (default 0)")
    p.add_argument("--eps-max", type=opt.positive, default=None, help="controller's eps_max (default from data)")
    p.add_argument("--plot", default=None, help="loss plot (default OUT with .loss.png)")
    p.add_argument("--curves", default=None, help="loss curves prefix for .json and .csv (default OUT stem + .loss)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _stem(path: str) -> str:
    return path[:-4] if path.endswith(".npz") else path


@holds_outputs
def run(args) -> int:
    """The `train` handler."""
    from jaxnav.learn._data import load_dataset
    from jaxnav.learn._netfile import save_mlp
    from jaxnav.learn._train import TrainConfig, history_rows, save_history, train_controller
    from jaxnav.viz import plot_training_history

    plot_path = args.plot or _stem(args.out) + ".loss.png"
    curves = args.curves or _stem(args.out) + ".loss"
    if args.val_fraction <= 0:
        raise JaxnavError("--val-fraction: need a share in (0, 1)")
    # Each output file: its folder made and probed, its lock taken, before any work.
    open_result_file(args, args.out, "--out")
    open_result_file(args, plot_path, "--plot")
    open_result_file(args, curves + ".json", "--curves")
    ds, meta = load_dataset(args.data, with_meta=True)
    if ds.n < 2:
        raise JaxnavError(f"--data: {args.data} holds {ds.n} samples, too few to train on")
    data_info = meta.get("info", {})
    eps_max = args.eps_max if args.eps_max is not None else float(data_info.get("eps_max", math.pi / 2))
    config = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        optimizer=args.optimizer,
        schedule=args.schedule,
        val_fraction=args.val_fraction,
        scaling=args.scaling,
        seed=args.seed,
        ann2_samples=args.ann2_samples,
    )
    info(args.quiet, f"training on {ds.n:,} samples of {args.data} (encoding {args.encoding}, width {args.width})")
    t0 = time.perf_counter()
    progress = None if args.quiet else True
    rep = train_controller(
        ds,
        width=args.width,
        width2=args.width2,
        encoding=args.encoding,
        eps_max=eps_max,
        config=config,
        progress=progress,
    )
    rows = history_rows(rep.ann1, 0, "ANN1") + history_rows(rep.ann2, 0, "ANN2")
    save_history(rows, curves + ".json", curves + ".csv")
    plot_training_history(
        rows, plot_path, title=f"{os.path.basename(args.out)}: {args.encoding} encoding, width {args.width}"
    )
    train_info = dict(
        data=os.path.abspath(args.data),
        data_info=data_info,
        config=dict(config.__dict__),
        width=args.width,
        width2=args.width2 or args.width,
        best_epoch=[int(rep.ann1.best_epoch[0]), int(rep.ann2.best_epoch[0])],
        val_metrics=rep.val_metrics,
        seconds=time.perf_counter() - t0,
        d_max=data_info.get("d_max"),
        **rep.train_stats,
    )
    save_mlp(args.out, rep.controller, info=train_info)
    m = rep.val_metrics
    if m:
        info(
            args.quiet,
            f"held-out: direction accuracy {100 * m['direction_accuracy']:.2f} %, "
            f"angle error {m['angle_mae_deg']:.2f} deg (turning samples {m['angle_mae_turning_deg']:.2f} deg)",
        )
    info(args.quiet, f"saved {args.out}; loss curves {curves}.json/.csv, plot {plot_path}")
    print(json.dumps({"out": args.out, **{k: m.get(k) for k in ("direction_accuracy", "angle_mae_deg")}}))
    return 0
