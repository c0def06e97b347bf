"""`jaxnav finetune`: gradient fine-tuning of a saved MLP controller through differentiable
rollouts, evaluated before and after on held-out workspaces."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import (
    EPISODE_BYTES,
    check_horizon_bound,
    check_sampling_memory,
    holds_outputs,
    horizon_message,
    info,
    make_robot,
    num,
    open_results,
    pct,
    scalar_fields,
    with_arm_hint,
)
from jaxnav.learn._finetune import TUNE_CHOICES, FinetuneConfig
from jaxnav.runs import _io as io
from jaxnav.runs._evaluate import evaluate
from jaxnav.sim._controllers import strong_leaves
from jaxnav.sim._metrics import RATE_FIELDS
from jaxnav.sim._robots import RPArm


def add_parser(subparsers) -> None:
    fc = FinetuneConfig()
    p = subparsers.add_parser(
        "finetune",
        help="fine-tune a saved MLP controller by gradient descent through differentiable rollouts",
        description="Loads an MLP controller (--params, from jaxnav train), tunes its network weights by\n"
        "Adam on a smooth loss of RK4 rollouts (progress to the target, time, a clearance barrier;\n"
        "truncated backpropagation in windows of --window steps) on fresh random workspaces every\n"
        "iteration, then evaluates the controller before and after on --eval-n held-out workspaces\n"
        "(drawn from a key different from training's). Writes, atomically:\n"
        "  DIR/finetuned.npz        the tuned controller (use with --controller mlp --params)\n"
        "  DIR/history.json, .csv   loss and gradient norm per iteration\n"
        "  DIR/learning_curve.png   the learning curve\n"
        "  DIR/finetune.json        the summaries before and after, settings and versions\n"
        "and prints the two summaries side by side.",
        epilog="example:\n  jaxnav finetune --params net.npz --iterations 150 --batch 128 --steps 800 --window 100 "
        "--out runs/ft",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--params", type=Path, required=True, metavar="FILE", help="the MLP controller to start from")
    g = p.add_argument_group("training")
    g.add_argument(
        "--iterations",
        type=opt.int_at_least(1),
        default=fc.iterations,
        metavar="N",
        help=f"optimiser steps (default {fc.iterations})",
    )
    g.add_argument(
        "--batch",
        type=opt.int_at_least(1),
        default=fc.batch,
        metavar="B",
        help=f"fresh random workspaces per step (default {fc.batch})",
    )
    g.add_argument(
        "--steps",
        type=opt.step_count,
        default=fc.steps,
        metavar="T",
        help=f"RK4 steps of each training episode (default {fc.steps})",
    )
    g.add_argument(
        "--window",
        type=opt.int_at_least(1),
        default=fc.window,
        metavar="W",
        help=f"truncated-backpropagation window, steps (default {fc.window})",
    )
    g.add_argument(
        "--lr", type=opt.positive, default=fc.lr, metavar="LR", help=f"Adam learning rate (default {fc.lr:g})"
    )
    g.add_argument(
        "--clip-norm",
        type=opt.positive,
        default=fc.clip_norm,
        metavar="C",
        help=f"global gradient-norm clip (default {fc.clip_norm:g})",
    )
    g.add_argument(
        "--w-anchor",
        type=opt.non_negative,
        default=fc.w_anchor,
        metavar="W",
        help="weight of the anchor term, the squared turn-angle change from the starting controller "
        f"along the trajectory (default {fc.w_anchor:g}: off)",
    )
    g.add_argument(
        "--tune",
        choices=TUNE_CHOICES,
        default="weights",
        help="what to tune: both networks' weights and biases (default), the turn scale eps_max alone "
        "(the imitation MLP's saturated outputs keep its largest turn below pi/2), both, or the "
        "output layers of both networks",
    )
    opt.add_workspace_options(g)
    g.add_argument(
        "--seed",
        type=opt.seed,
        default=0,
        metavar="S",
        help="random seed: training and held-out workspaces come from split(key(S)) (default 0)",
    )
    g.add_argument(
        "--val-n",
        type=opt.int_at_least(0),
        default=0,
        metavar="N",
        help="keep the iterate with the fewest collisions on N validation workspaces among those whose "
        "validation success did not drop (default 0: keep the last iterate)",
    )
    g.add_argument(
        "--val-every",
        type=opt.int_at_least(1),
        default=10,
        metavar="K",
        help="iterations between validations (default 10)",
    )
    g.add_argument(
        "--pool-n",
        type=opt.int_at_least(0),
        default=0,
        metavar="N",
        help="draw N more training workspaces, keep those where the starting controller collides or "
        "passes within --pool-clearance (within --steps), and mix them into every batch (default 0: none)",
    )
    g.add_argument(
        "--pool-clearance", type=opt.non_negative, default=0.1, metavar="C", help="near-miss clearance (default 0.1)"
    )
    g.add_argument(
        "--pool-fraction",
        type=opt.non_negative,
        default=0.5,
        metavar="F",
        help="share of each batch taken from the pool, in [0, 1] (default 0.5)",
    )
    e = p.add_argument_group("held-out evaluation")
    e.add_argument(
        "--eval-n", type=opt.int_at_least(1), default=1000, metavar="N", help="held-out workspaces (default 1000)"
    )
    e.add_argument(
        "--eval-steps",
        type=opt.step_count,
        default=None,
        metavar="T",
        help="RK4 steps of the evaluation (default: sized from t*, see --horizon-factor)",
    )
    opt.add_chunk_option(e)
    opt.add_sim_options(p, steps=False)
    opt.add_robot_options(p)
    opt.add_out_option(p)
    opt.add_quiet_option(p)
    p.set_defaults(func=run)


def side_by_side(before: dict, after: dict, title: str = "") -> str:
    """Two summaries (`Summary.to_dict()`) in two columns, rates in percent."""
    lines = [title] if title else []
    lines.append(f"{'':<26}{'before':>12}{'after':>12}")
    for name, _ in RATE_FIELDS:
        key = f"{name}_rate"
        lines.append(f"{name + ' rate':<26}{pct(before[key]) + '%':>12}{pct(after[key]) + '%':>12}")
    for key in (
        "time_ratio_median",
        "path_length_ratio_median",
        "min_clearance_min",
        "min_clearance_median",
        "final_distance_median",
    ):
        lines.append(f"{key:<26}{num(before[key]):>12}{num(after[key]):>12}")
    key = "lyapunov_monotone_rate"
    lines.append(f"{key:<26}{pct(before[key]) + '%':>12}{pct(after[key]) + '%':>12}")
    return "\n".join(lines)


@holds_outputs
def run(args) -> int:
    """The `finetune` handler."""
    from jaxnav.learn._finetune import finetune, prepare_finetune, tune_mask
    from jaxnav.learn._netfile import load_mlp, save_mlp
    from jaxnav.viz import plot_finetune_history

    out_dir = args.out
    fc = FinetuneConfig(
        iterations=args.iterations,
        batch=args.batch,
        steps=args.steps,
        window=args.window,
        lr=args.lr,
        clip_norm=args.clip_norm,
        w_anchor=args.w_anchor,
    )
    fc.check()
    robot = make_robot(args.robot, r1=args.r1, r_max=args.r_max, base=args.base)
    cfg = opt.sim_config(args, steps=args.steps, save_every=0)
    wcfg = opt.workspace_config(args)
    check_horizon_bound(
        wcfg,
        cfg,
        steps=args.eval_steps,
        horizon_factor=args.horizon_factor,
    )
    n = args.eval_n + args.val_n + args.pool_n + fc.batch
    check_sampling_memory(n, wcfg.n_obstacles[1], "--eval-n, --val-n, --pool-n and --batch", 2 * EPISODE_BYTES)
    ctl, meta = load_mlp(args.params)
    results = open_results(args, out_dir)
    ctl = strong_leaves(ctl)  # so that training and both evaluations compile once each
    try:
        setup = prepare_finetune(
            ctl,
            seed=args.seed,
            cfg=cfg,
            ws_config=wcfg,
            robot=robot,
            eval_n=args.eval_n,
            eval_steps=args.eval_steps,
            horizon_factor=args.horizon_factor,
            val_n=args.val_n,
            pool_n=args.pool_n,
            pool_clearance=args.pool_clearance,
        )
    except JaxnavError as e:
        raise with_arm_hint(e, robot) from None
    ws, eval_cfg, pool = setup.held_out, setup.eval_cfg, setup.pool
    if args.eval_steps is None:
        info(args.quiet, horizon_message(ws, eval_cfg, args.horizon_factor))
    progress = not args.quiet
    if args.pool_n:
        info(
            args.quiet,
            f"pool: {setup.pool_kept:,} of {args.pool_n:,} workspaces with a collision or a near miss "
            f"(collision rate {100 * setup.pool_summary.collision_rate:.2f} % within {cfg.steps} steps)",
        )
    info(args.quiet, f"evaluating {args.params} on {args.eval_n:,} held-out workspaces")
    before = evaluate(ws, ctl, eval_cfg, robot, chunk_size=args.chunk_size, progress=progress)
    t0 = time.perf_counter()
    tuned, history = finetune(
        ctl,
        setup.train_key,
        cfg=cfg,
        ws_config=wcfg,
        fc=fc,
        robot=robot if isinstance(robot, RPArm) else None,
        val=setup.val,
        val_every=args.val_every,
        pool=pool,
        pool_fraction=args.pool_fraction,
        trainable=tune_mask(args.tune),
        progress=progress,
    )
    train_s = time.perf_counter() - t0
    info(args.quiet, f"evaluating the tuned controller on the same {args.eval_n:,} held-out workspaces")
    after = evaluate(ws, tuned, eval_cfg, robot, chunk_size=args.chunk_size, progress=progress)

    settings = dict(
        command="finetune",
        argv=list(getattr(args, "argv", [])),
        params=str(args.params),
        finetune=dataclasses.asdict(fc),
        sim=dataclasses.asdict(cfg),
        eval_sim=dataclasses.asdict(eval_cfg),
        workspace=dataclasses.asdict(wcfg),
        robot=dict(name=args.robot, **scalar_fields(robot)),
        seed=args.seed,
        keys="training from split(key(seed))[0] folded with the iteration, held-out from split(key(seed))[1]",
        eval_n=args.eval_n,
        tune=args.tune,
        pool=dict(
            n=args.pool_n,
            kept=0 if pool is None else pool.batch_size,
            clearance=args.pool_clearance,
            fraction=args.pool_fraction,
        ),
        eval_steps_auto=args.eval_steps is None,
        train_s=round(train_s, 3),
        eps_max=dict(before=float(ctl.eps_max), after=float(tuned.eps_max)),
    )
    stage = results.stage
    info_record = dict(
        finetuned_from=str(args.params),
        source_info=meta.get("info", {}),
        finetune=dataclasses.asdict(fc),
        seed=args.seed,
        final_loss=history["loss"][-1],
        before=before.to_dict(),
        after=after.to_dict(),
    )
    save_mlp(stage / "finetuned.npz", tuned, info=info_record)
    its = list(range(1, len(history["loss"]) + 1))
    io.write_json(stage / "history.json", dict(iteration=its, **history))
    io.write_csv(
        stage / "history.csv",
        [
            dict(iteration=i, loss=l, grad_norm=g, seconds=t)
            for i, l, g, t in zip(its, history["loss"], history["grad_norm"], history["seconds"])
        ],
    )
    plot_finetune_history(history, stage / "learning_curve.png", title=f"fine-tuning {args.params.name}")
    record = dict(before=before.to_dict(), after=after.to_dict(), settings=settings, versions=io.run_info())
    io.write_json(stage / "finetune.json", record)
    results.publish()
    title = (
        f"{args.params.name} before and after {fc.iterations} iterations, on {args.eval_n:,} held-out "
        f"workspaces, {eval_cfg.steps:,} steps"
    )
    print(side_by_side(before.to_dict(), after.to_dict(), title))
    info(args.quiet, f"wrote {out_dir / 'finetuned.npz'}, finetune.json, history.json/.csv and learning_curve.png")
    return 0
