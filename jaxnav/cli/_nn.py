"""Command-line subcommands for the neural controller: `teach`, `train`, `record`.

`jaxnav.cli.main` calls `add_parsers(subparsers)` to register them; each handler takes
the parsed `args` and returns an exit status, raising `JaxnavError` for bad
input (the CLI prints it as one line and exits 2). `load_mlp_controller(path)`
builds the controller of a saved network file, for
`jaxnav evaluate --controller mlp --params FILE`.

    jaxnav teach --n-workspaces 1000 --seed 0 --out demos.npz
    jaxnav train --data demos.npz --width 32 --out net.npz --epochs 30
    jaxnav record --out mine.npz          # interactive window (Fig. 6)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import jax

from jaxnav._checks import check_eps_max
from jaxnav._errors import JaxnavError
from jaxnav.learn._mlp import ENCODINGS, MLPController


def load_mlp_controller(path, round_direction: bool | None = None) -> MLPController:
    """The `MLPController` saved in `path` (see `jaxnav.save_mlp`).

    Raises:
        JaxnavError: for a missing, truncated, corrupted or mismatched file.
    """
    from jaxnav.learn._netfile import load_mlp

    ctl, _ = load_mlp(path, round_direction=round_direction)
    return ctl


def _say(args, message: str) -> None:
    if not getattr(args, "quiet", False):
        print(f"jaxnav: {message}", file=sys.stderr, flush=True)


# Bytes that teach holds per workspace and recorded instant while it labels a chunk: the
# rollout's position and turn angle, the eight label and feature columns, the
# selection of the steps before the end and its copies (float32 throughout).
TEACH_BYTES_PER_INSTANT = 16 * 4


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"need an integer >= 1, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"need a positive number, got {text!r}")
    return v


def _share(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need a share in [0, 1), got {text!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"need a share in [0, 1), got {text!r}")
    return v


def _cli_type(name: str):
    """The argument type `name` of `jaxnav.cli.main`, looked up when an argument is parsed
    (`jaxnav.cli.main` imports this module, so it cannot be imported here first)."""

    def parse(text: str):
        from jaxnav.cli import _main as cli

        return getattr(cli, name)(text)

    parse.__name__ = name.lstrip("_")
    return parse


_seed = _cli_type("_seed")
_steps = _cli_type("_steps")
_non_negative = _cli_type("_non_negative")


def _probe(path: str, flag: str = "--out") -> str:
    """Creates the parent directory of an output file and checks that it can be written, before any work."""
    from jaxnav.runs._io import probe_output

    probe_output(path, "file", flag)
    return path


def _add_sim(p) -> None:
    g = p.add_argument_group("simulation")
    g.add_argument("--dt", type=_positive_float, default=0.1, help="RK4 step, s (default 0.1)")
    g.add_argument("--v0", type=_positive_float, default=3.0, help="initial speed |v0| (default 3)")
    g.add_argument("--d-max", type=_positive_float, default=2.0, help="turning distance d_max (default 2)")
    g.add_argument("--robot-radius", type=_non_negative, default=0.25, help="robot radius rt (default 0.25)")
    g.add_argument("--target-radius", type=_positive_float, default=1.0, help="target radius rT (default 1)")
    g.add_argument("--obstacles", type=_positive_int, default=8, help="obstacles per workspace (default 8)")
    g.add_argument(
        "--walls", action="store_true", help="the controller sees the workspace walls as obstacles (SimConfig.walls)"
    )


def _sim_config(args):
    from jaxnav.sim._config import SimConfig

    cfg = SimConfig(
        dt=args.dt,
        v0=args.v0,
        d_max=args.d_max,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
        walls=bool(getattr(args, "walls", False)),
    )
    cfg.validate()
    return cfg


def _ws_config(args):
    from jaxnav.sim._workspace import WorkspaceConfig

    w = WorkspaceConfig(
        n_obstacles=(args.obstacles, args.obstacles),
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
    )
    w.check()
    return w


# --- teach ----------------------------------------------------------------------------------


def _add_teach(subparsers) -> None:
    p = subparsers.add_parser(
        "teach",
        help="record teacher demonstrations (ANN1/ANN2 training data) in random workspaces",
        description="Rolls the rule-based teacher out in random workspaces and saves, for every step, "
        "the inputs (R, phi, theta), (R, sin delta, cos delta) and the labels direction in {-1,0,1} and "
        "|eps|/eps_max. --n-workspaces 10 mirrors the paper's ten recorded data sets.",
    )
    p.add_argument("--n-workspaces", type=_positive_int, default=10, help="random workspaces (default 10, the paper)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="dataset file (.npz)")
    p.add_argument(
        "--no-turn-share",
        type=_share,
        default=0.5,
        help="keep every turning sample and this share of no-turn samples (default 0.5)",
    )
    p.add_argument("--keep-all", action="store_true", help="no class balancing: keep every sample")
    p.add_argument("--stride", type=_positive_int, default=1, help="record every N-th step (default 1)")
    p.add_argument("--horizon-factor", type=_positive_float, default=1.5, help="horizon in slowest t* (default 1.5)")
    p.add_argument("--steps", type=_steps, default=None, help="fixed horizon in steps (overrides the factor)")
    p.add_argument("--chunk", type=_positive_int, default=None, help="workspaces per compiled call (default <= 512)")
    p.add_argument("--eps-max", type=_positive_float, default=math.pi / 2, help="teacher's largest turn, rad")
    _add_sim(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no information on stderr")
    p.set_defaults(func=cmd_teach)


def cmd_teach(args) -> int:
    from jaxnav._checks import check_memory
    from jaxnav.cli import _main as cli
    from jaxnav.learn._data import label_stats, save_dataset, teacher_demonstrations
    from jaxnav.sim._controllers import TeacherController

    check_eps_max(args.eps_max, "--eps-max")
    cfg = _sim_config(args)
    if args.steps is not None:
        if args.steps % args.stride:
            raise JaxnavError(f"--steps: {args.steps} is not a multiple of --stride {args.stride}")
        cfg = cfg.replace(steps=args.steps)
    wcfg = _ws_config(args)
    steps = cli._check_horizon_bound(
        args, wcfg, dt=cfg.dt, v0=cfg.v0, target_radius=cfg.target_radius, multiple=args.stride
    )
    chunk = min(512, args.n_workspaces) if args.chunk is None else args.chunk
    check_memory(
        chunk * (steps // args.stride + 1) * TEACH_BYTES_PER_INSTANT,
        f"teach: {chunk:,} workspaces per call x {steps:,} steps recorded every {args.stride}",
        hint="take a smaller --chunk, a larger --stride or fewer --steps",
    )
    _probe(args.out)
    t0 = time.perf_counter()
    ds = teacher_demonstrations(
        jax.random.key(args.seed),
        args.n_workspaces,
        ws_config=wcfg,
        cfg=cfg,
        horizon_factor=None if args.steps is not None else args.horizon_factor,
        stride=args.stride,
        no_turn_share=None if args.keep_all else args.no_turn_share,
        teacher=TeacherController(eps_max=args.eps_max),
        chunk=args.chunk,
    )
    stats = label_stats(ds)
    meta = dict(
        source="teacher",
        n_workspaces=args.n_workspaces,
        seed=args.seed,
        no_turn_share=None if args.keep_all else args.no_turn_share,
        stride=args.stride,
        horizon_factor=args.horizon_factor,
        eps_max=args.eps_max,
        d_max=args.d_max,
        dt=args.dt,
        v0=args.v0,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
        obstacles=args.obstacles,
        walls=bool(args.walls),
    )
    save_dataset(args.out, ds, meta)
    _say(
        args,
        f"{stats['n']:,} samples from {args.n_workspaces} workspaces in {time.perf_counter() - t0:.1f} s "
        f"(left {stats['left']:,}, none {stats['none']:,}, right {stats['right']:,}) -> {args.out}",
    )
    return 0


# --- train ----------------------------------------------------------------------------------


def _add_train(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train ANN1 (direction) and ANN2 (angle) on a dataset and save the controller",
        description="Trains the paper's two one-hidden-layer networks (tanh ANN1, sigmoid ANN2) on a dataset "
        "from `jaxnav teach` or `jaxnav record`, prints progress per epoch, writes the loss curves "
        "(JSON, CSV, PNG) and the controller file for `jaxnav evaluate --controller mlp --params FILE`.",
    )
    p.add_argument("--data", required=True, help="dataset file (.npz)")
    p.add_argument("--width", type=_positive_int, required=True, help="hidden neurons of ANN1 (and ANN2)")
    p.add_argument("--width2", type=_positive_int, default=None, help="hidden neurons of ANN2 (default --width)")
    p.add_argument("--out", required=True, help="controller file (.npz)")
    p.add_argument("--encoding", choices=ENCODINGS, default="paper", help="network inputs (default paper)")
    p.add_argument("--epochs", type=_positive_int, default=30, help="passes over the data (default 30)")
    p.add_argument("--batch-size", type=_positive_int, default=256, help="minibatch size (default 256)")
    p.add_argument("--lr", type=_positive_float, default=3e-3, help="learning rate (default 3e-3)")
    p.add_argument(
        "--optimizer", choices=("adam", "sgd", "paper"), default="adam", help="adam (default), sgd, or the paper's rule"
    )
    p.add_argument("--schedule", choices=("constant", "cosine", "exponential"), default="cosine")
    p.add_argument("--scaling", choices=("standard", "range", "none"), default="standard", help="input scaling")
    p.add_argument("--ann2-samples", choices=("all", "turning"), default="all", help="ANN2's training samples")
    p.add_argument("--val-fraction", type=_share, default=0.2, help="episodes held out (default 0.2)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--eps-max", type=_positive_float, default=None, help="controller's eps_max (default from data)")
    p.add_argument("--plot", default=None, help="loss plot (default OUT with .loss.png)")
    p.add_argument("--curves", default=None, help="loss curves prefix for .json and .csv (default OUT stem + .loss)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_train)


def _stem(path: str) -> str:
    return path[:-4] if path.endswith(".npz") else path


def cmd_train(args) -> int:
    from jaxnav.learn._data import load_dataset
    from jaxnav.learn._netfile import save_mlp
    from jaxnav.learn._train import TrainConfig, history_rows, save_history, train_controller
    from jaxnav.viz._curves import plot_training_history

    plot_path = args.plot or _stem(args.out) + ".loss.png"
    curves = args.curves or _stem(args.out) + ".loss"
    if args.val_fraction <= 0:
        raise JaxnavError("--val-fraction: need a share in (0, 1)")
    _probe(args.out)
    _probe(plot_path, "--plot")
    _probe(curves + ".json", "--curves")
    ds, meta = load_dataset(args.data, with_meta=True)
    if ds.n < 2:
        raise JaxnavError(f"--data: {args.data} holds {ds.n} samples, too few to train on")
    info = meta.get("info", {})
    eps_max = args.eps_max if args.eps_max is not None else float(info.get("eps_max", math.pi / 2))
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
    _say(args, f"training on {ds.n:,} samples of {args.data} (encoding {args.encoding}, width {args.width})")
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
        data_info=info,
        config=dict(config.__dict__),
        width=args.width,
        width2=args.width2 or args.width,
        best_epoch=[int(rep.ann1.best_epoch[0]), int(rep.ann2.best_epoch[0])],
        val_metrics=rep.val_metrics,
        seconds=time.perf_counter() - t0,
        d_max=info.get("d_max"),
        **rep.train_stats,
    )
    save_mlp(args.out, rep.controller, info=train_info)
    m = rep.val_metrics
    if m:
        _say(
            args,
            f"held-out: direction accuracy {100 * m['direction_accuracy']:.2f} %, "
            f"angle error {m['angle_mae_deg']:.2f} deg (turning samples {m['angle_mae_turning_deg']:.2f} deg)",
        )
    _say(args, f"saved {args.out}; loss curves {curves}.json/.csv, plot {plot_path}")
    print(json.dumps({"out": args.out, **{k: m.get(k) for k in ("direction_accuracy", "angle_mae_deg")}}))
    return 0


# --- record ---------------------------------------------------------------------------------


def _add_record(subparsers) -> None:
    p = subparsers.add_parser(
        "record",
        help="steer the robot with a slider and record the demonstrations (the paper's Fig. 6)",
        description="Opens an interactive window: a timer moves the robot at low speed and the slider sets the "
        "turn eps (slider right = turn right = eps < 0). Samples are saved in the `jaxnav teach` format.",
    )
    p.add_argument("--out", required=True, help="dataset file (.npz)")
    p.add_argument("--n-workspaces", type=_positive_int, default=10, help="workspaces to drive (default 10)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--eps-max", type=_positive_float, default=math.pi / 2, help="slider's full deflection, rad")
    p.add_argument("--step-dt", type=_positive_float, default=None, help="simulated s per tick (default dt/2)")
    p.add_argument("--interval-ms", type=_positive_int, default=50, help="ms between ticks (default 50)")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes that failed")
    _add_sim(p)
    p.set_defaults(func=cmd_record)


def cmd_record(args) -> int:
    import matplotlib

    from jaxnav.learn._record import NONINTERACTIVE_BACKENDS, SliderRecorder
    from jaxnav.sim._workspace import sample_workspaces

    _probe(args.out)
    backend = matplotlib.get_backend().lower()
    if backend in NONINTERACTIVE_BACKENDS:
        raise JaxnavError(
            f"record: needs an interactive matplotlib backend and a display, got {backend!r} "
            "(set MPLBACKEND, e.g. TkAgg or QtAgg)"
        )
    cfg = _sim_config(args)
    ws = sample_workspaces(jax.random.key(args.seed), args.n_workspaces, _ws_config(args))
    rec = SliderRecorder(
        ws,
        cfg,
        out=args.out,
        eps_max=args.eps_max,
        dt=args.step_dt,
        interval_ms=args.interval_ms,
        keep_failed=args.keep_failed,
    )
    rec.show()
    ds = rec.dataset()
    print(f"jaxnav: recorded {ds.n:,} samples ({rec.summary_text()}) -> {args.out}", file=sys.stderr)
    return 0


def add_parsers(subparsers) -> None:
    """Registers `teach`, `train` and `record` on an argparse subparsers object."""
    _add_teach(subparsers)
    _add_train(subparsers)
    _add_record(subparsers)


__all__ = ["add_parsers", "cmd_record", "cmd_teach", "cmd_train", "load_mlp_controller"]
