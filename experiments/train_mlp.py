"""Study: learning the teacher with the paper's two networks, and how well the result drives.

What it measures (written to a JSON file, default experiments/results/train_mlp.json):

1. Teacher data: time and size of the demonstrations (the paper's preset of ten
   workspaces and the larger sets used below), class counts before and after balancing.
2. For each variant (encoding, hidden width, number of training workspaces,
   optional DAgger rounds): ANN1's direction accuracy and ANN2's angle error on a
   held-out set of demonstrations from workspaces never used in training, both
   on the balanced held-out set and on the raw (natural) distribution.
3. Closed loop on 10,000 freshly sampled workspaces (8 obstacles, 30 x 25,
   default SimConfig, horizon 1.5 x the slowest obstacle-free t*): success,
   collision, out-of-bounds and timeout rates and the median time ratio of every
   variant, beside the teacher and APF on the same workspaces, and the share of
   the teacher's success rate each variant reaches (the target is >= 97 %).
4. The cost of a 32-network sweep (widths x learning rates x seeds, vmapped, one
   compilation) against 32 single trainings with the same settings.
5. ANN1 trained with the paper's own per-sample rule, for comparison with Adam.

Run: `python experiments/train_mlp.py` (about 15-25 minutes on 2 CPU cores);
`--quick` shrinks everything for a smoke test.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time

import jax
import numpy as np

import jaxnav
from jaxnav._files import atomic_write_text
from jaxnav.learn._data import balance, concat, label_stats, teacher_demonstrations
from jaxnav.learn._netfile import save_mlp
from jaxnav.learn._train import (
    ANN1_ACTIVATIONS,
    TrainConfig,
    evaluate_networks,
    grid,
    train_controller,
    train_networks,
)
from jaxnav.sim._metrics import EPISODE_FIELDS

SUMMARY_KEYS = (
    "success_rate",
    "success_ci95",
    "collision_rate",
    "out_of_bounds_rate",
    "timeout_rate",
    "numerical_rate",
    "time_ratio_median",
    "path_length_ratio_median",
    "min_clearance_min",
)


def log(msg: str) -> None:
    print(f"[train_mlp {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def clean(v):
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def closed_loop(ws, ctl, cfg) -> dict:
    t = time.perf_counter()
    s = jaxnav.evaluate(ws, ctl, cfg).to_dict()
    out = {k: s[k] for k in SUMMARY_KEYS}
    out["seconds"] = time.perf_counter() - t
    return out


def closed_loop_by_rollout(ws, ctl, cfg, chunk: int = 2000) -> dict:
    """The same figures through `jaxnav.rollout` (fixed-length scan, no early stop) and
    `jaxnav.summarize`: slower, but another compiled program than `evaluate`'s."""
    t = time.perf_counter()
    parts = []
    for lo in range(0, ws.batch_size, chunk):
        out = jaxnav.rollout(ws[lo : lo + chunk], ctl, cfg.replace(save_every=0))
        parts.append({k: np.asarray(getattr(out, k)) for k in EPISODE_FIELDS})
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    s = jaxnav.summarize(jaxnav.Episodes.from_arrays(arrays, float(cfg.target_radius))).to_dict()
    out = {k: s[k] for k in SUMMARY_KEYS}
    out["seconds"] = time.perf_counter() - t
    return out


def baseline_in_subprocess(name: str, n_eval: int, eval_seed: int) -> dict:
    """A baseline's closed-loop figures from a child process, so that a crash there
    (e.g. in a compiler) is recorded instead of ending the study. If `evaluate`
    crashes, the child retries through `rollout`."""
    errors = []
    for path in ("evaluate", "rollout"):
        cmd = [sys.executable, os.path.abspath(__file__), "--baseline", name, "--baseline-path", path]
        cmd += ["--n-eval", str(n_eval), "--eval-seed", str(eval_seed)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode == 0:
            return dict(json.loads(r.stdout.strip().splitlines()[-1]), path=path, errors=errors)
        errors.append(dict(path=path, error=f"exit status {r.returncode}", stderr_tail=r.stderr[-600:]))
    return dict(error="every path failed", errors=errors)


def eval_setup(n_eval: int, eval_seed: int):
    ws = jaxnav.sample_workspaces(jax.random.key(eval_seed), n_eval, jaxnav.WorkspaceConfig())
    cfg = jaxnav.SimConfig()
    return ws, cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, 1.5))


def timed_demos(key, n_ws, **kw):
    t = time.perf_counter()
    ds = teacher_demonstrations(key, n_ws, **kw)
    return ds, time.perf_counter() - t


def sweep_cost(x, y, xv, yv, epochs: int) -> dict:
    """32 networks in one vmapped sweep against 32 single trainings with the same settings."""
    widths, lrs, seeds = grid([8, 16, 32, 64], [1e-3, 3e-3], [0, 1, 2, 3])
    cfg = TrainConfig(epochs=epochs, batch_size=256, schedule="cosine")
    t = time.perf_counter()
    sweep = train_networks(x, y, xv, yv, widths=widths, lrs=lrs, seeds=seeds, config=cfg)
    t_sweep = time.perf_counter() - t
    t = time.perf_counter()
    singles = []
    for w, lr, s in zip(widths, lrs, seeds):
        singles.append(train_networks(x, y, xv, yv, widths=w, lrs=lr, seeds=s, config=cfg))
    t_single = time.perf_counter() - t
    # Steady state: epochs after the first (compilation happens in the first).
    steady_sweep = float(sweep.history["seconds"][-1] - sweep.history["seconds"][0])
    steady_single = float(sum(r.history["seconds"][-1] - r.history["seconds"][0] for r in singles))
    agree = [
        abs(float(sweep.history["val_loss"][-1][i]) - float(singles[i].history["val_loss"][-1][0])) for i in range(32)
    ]
    best = int(np.nanargmin(sweep.history["val_loss"][-1]))
    return dict(
        networks=32,
        grid=dict(widths=[8, 16, 32, 64], lrs=[1e-3, 3e-3], seeds=[0, 1, 2, 3]),
        epochs=epochs,
        train_samples=int(x.shape[0]),
        sweep_seconds=t_sweep,
        singles_seconds=t_single,
        ratio=t_sweep / t_single,
        steady_sweep_seconds=steady_sweep,
        steady_singles_seconds=steady_single,
        steady_ratio=steady_sweep / steady_single if epochs > 1 else None,
        max_val_loss_difference_sweep_vs_single=max(agree),
        best=dict(
            width=int(widths[best]),
            lr=float(lrs[best]),
            seed=int(seeds[best]),
            val_accuracy=float(sweep.history["val_metric"][-1][best]),
        ),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "train_mlp.json"))
    ap.add_argument("--nets-dir", default=None, help="also save every trained controller here")
    ap.add_argument("--n-eval", type=int, default=10000)
    ap.add_argument("--eval-seed", type=int, default=20240611)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test")
    ap.add_argument("--baseline", choices=("teacher", "apf"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--baseline-path", choices=("evaluate", "rollout"), default="evaluate", help=argparse.SUPPRESS)
    ap.add_argument(
        "--only-sweep",
        type=int,
        default=None,
        metavar="EPOCHS",
        help="only rerun the sweep-cost measurement with EPOCHS epochs; adds it to --out as sweep_<EPOCHS>_epochs",
    )
    args = ap.parse_args(argv)
    if args.only_sweep:
        with open(args.out) as f:
            results = json.load(f)
        demos = teacher_demonstrations(jax.random.key(1), 1024)
        held = balance(teacher_demonstrations(jax.random.key(77), 512, no_turn_share=None), 0.5, jax.random.key(78))
        sub = demos.take(np.arange(min(demos.n, 100000)))
        x = sub.inputs("paper")
        off, sc = x.mean(0), x.std(0)
        n_val = min(held.n, 20000)
        xv = (held.inputs("paper")[:n_val] - off) / sc
        res = sweep_cost((x - off) / sc, sub.direction, xv, held.direction[:n_val], epochs=args.only_sweep)
        log(f"sweep: {res}")
        results[f"sweep_{args.only_sweep}_epochs"] = res
        atomic_write_text(args.out, json.dumps(clean(results), indent=1))
        return 0
    if args.baseline:  # child process of baseline_in_subprocess
        ws, cfg = eval_setup(args.n_eval, args.eval_seed)
        ctl = jaxnav.TeacherController() if args.baseline == "teacher" else jaxnav.APFController()
        run = closed_loop if args.baseline_path == "evaluate" else closed_loop_by_rollout
        print(json.dumps(clean(run(ws, ctl, cfg))))
        return 0
    q = args.quick
    n_eval = 200 if q else args.n_eval
    epochs = 2 if q else args.epochs
    small_ws, large_ws = (64, 128) if q else (1024, 4096)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    if args.nets_dir:
        os.makedirs(args.nets_dir, exist_ok=True)
    t_start = time.perf_counter()
    results: dict = dict(
        platform=dict(python=platform.python_version(), jax=jax.__version__, jaxnav=jaxnav.__version__,
                      devices=[str(d) for d in jax.devices()], cpu_count=os.cpu_count()),
        settings=dict(n_eval=n_eval, eval_seed=args.eval_seed, epochs=epochs, quick=q),
    )  # fmt: skip

    def write():
        results["total_seconds"] = time.perf_counter() - t_start
        atomic_write_text(args.out, json.dumps(clean(results), indent=1))

    # --- evaluation workspaces and baselines ----------------------------------------------
    ws_eval, cfg = eval_setup(n_eval, args.eval_seed)
    results["settings"]["eval_steps"] = cfg.steps
    log(f"evaluation: {n_eval} workspaces, {cfg.steps} steps")
    baselines = {}
    for name in ("teacher", "apf"):
        baselines[name] = baseline_in_subprocess(name, n_eval, args.eval_seed)
        log(f"{name}: {baselines[name]}")
    if "error" in baselines["teacher"]:
        baselines["teacher"] = closed_loop(ws_eval, jaxnav.TeacherController(), cfg)
    results["baselines"] = baselines
    teacher_success = baselines["teacher"]["success_rate"]
    write()

    # --- data -------------------------------------------------------------------------------
    # Training workspaces come from keys 0.., the held-out set from key 77, the
    # evaluation set from --eval-seed: three disjoint random streams.
    data = {}
    paper_ds, t_paper = timed_demos(jax.random.key(0), 10)
    data["paper_preset"] = dict(n_workspaces=10, seconds=t_paper, **label_stats(paper_ds))
    raw_small, t_raw = timed_demos(jax.random.key(1), small_ws, no_turn_share=None)
    raw_small, t_raw = timed_demos(jax.random.key(1), small_ws, no_turn_share=None)  # compiled: the cost alone
    data["raw_rate"] = dict(
        n_workspaces=small_ws, samples=raw_small.n, seconds=t_raw, samples_per_s=raw_small.n / t_raw
    )
    demos = {small_ws: balance(raw_small, 0.5, jax.random.key(11)), "raw_small": raw_small}
    demos[large_ws], t_large = timed_demos(jax.random.key(2), large_ws)
    data["large"] = dict(n_workspaces=large_ws, seconds=t_large, **label_stats(demos[large_ws]))
    data["small"] = dict(n_workspaces=small_ws, **label_stats(demos[small_ws]))
    held_raw, _ = timed_demos(jax.random.key(77), 64 if q else 512, no_turn_share=None)
    held = balance(held_raw, 0.5, jax.random.key(78))
    data["held_out"] = dict(balanced=label_stats(held), raw=label_stats(held_raw))
    results["data"] = data
    log(f"data: {json.dumps(clean(data))}")
    write()

    # --- variants ------------------------------------------------------------------------------
    variants = [
        # The paper's ten workspaces give a few thousand samples: train for as many steps as the others.
        dict(name="paper_preset_w32", encoding="paper", width=32, data="paper", dagger=0, epochs=15 * epochs),
        dict(name="relative_preset_w32", encoding="relative", width=32, data="paper", dagger=0, epochs=15 * epochs),
        dict(name="paper_w32_1k", encoding="paper", width=32, data=small_ws, dagger=0),
        # Class balance ablation: the same workspaces, every raw sample kept (mostly no-turn).
        dict(name="paper_w32_1k_unbalanced", encoding="paper", width=32, data="raw_small", dagger=0),
        dict(name="paper_w32_1k_dagger1", encoding="paper", width=32, data=small_ws, dagger=1),
        dict(name="relative_w32_1k", encoding="relative", width=32, data=small_ws, dagger=0),
        dict(name="paper_w64_4k", encoding="paper", width=64, data=large_ws, dagger=0),
        dict(name="relative_w64_4k", encoding="relative", width=64, data=large_ws, dagger=0),
        dict(name="paper_w64_4k_dagger1", encoding="paper", width=64, data=large_ws, dagger=1),
    ]
    results["variants"] = {}
    tcfg = TrainConfig(epochs=epochs)
    controllers = {}
    for v in variants:
        ds = paper_ds if v["data"] == "paper" else demos[v["data"]]
        n_ws = {"paper": 10, "raw_small": small_ws}.get(v["data"], v["data"])
        rounds = []
        for r in range(v["dagger"] + 1):
            t = time.perf_counter()
            vcfg = tcfg.replace(epochs=v.get("epochs", epochs))
            rep = train_controller(ds, width=v["width"], encoding=v["encoding"], config=vcfg)
            t_train = time.perf_counter() - t
            if r < v["dagger"]:
                # DAgger: the states the learned controller visits, labelled by the teacher.
                extra, _ = timed_demos(jax.random.key(1000 + r), n_ws, behaviour=rep.controller)
                extra = extra._replace(episode=extra.episode + (r + 1) * 10**7)
                ds = concat([ds, extra])
                rounds.append(dict(round=r, train_seconds=t_train, added_samples=extra.n))
        ctl = rep.controller
        controllers[v["name"]] = ctl
        if args.nets_dir:
            save_mlp(os.path.join(args.nets_dir, v["name"] + ".npz"), ctl, info=dict(variant=v))
        entry = dict(
            variant=v,
            train_samples=rep.train_stats["n_train"],
            train_seconds=t_train,
            dagger_rounds=rounds,
            best_epoch=[int(rep.ann1.best_epoch[0]), int(rep.ann2.best_epoch[0])],
            validation=rep.val_metrics,
            held_out=evaluate_networks(ctl, held),
            held_out_raw=evaluate_networks(ctl, held_raw),
            closed_loop=closed_loop(ws_eval, ctl, cfg),
        )
        entry["share_of_teacher_success"] = entry["closed_loop"]["success_rate"] / teacher_success
        entry["meets_97pct"] = entry["share_of_teacher_success"] >= 0.97
        results["variants"][v["name"]] = entry
        log(
            f"{v['name']}: held-out accuracy {entry['held_out']['direction_accuracy']:.4f}, angle error "
            f"{entry['held_out']['angle_mae_deg']:.2f} deg; success {entry['closed_loop']['success_rate']:.4f} "
            f"({100 * entry['share_of_teacher_success']:.1f} % of the teacher), "
            f"collisions {entry['closed_loop']['collision_rate']:.4f}"
        )
        write()

    # Rounded y1 (the evaluation option) for the best paper-encoding variant.
    paper_names = [n for n in results["variants"] if n.startswith("paper_w")]
    best = max(paper_names, key=lambda n: results["variants"][n]["closed_loop"]["success_rate"])
    rounded = closed_loop(ws_eval, controllers[best].replace(round_direction=True), cfg)
    results["rounded_y1"] = dict(
        of=best, closed_loop=rounded, share_of_teacher_success=rounded["success_rate"] / teacher_success
    )
    log(f"rounded y1 ({best}): {rounded}")
    write()

    # --- sweep cost ---------------------------------------------------------------------------
    sub = demos[small_ws].take(np.arange(min(demos[small_ws].n, 20000 if q else 100000)))
    x = sub.inputs("paper")
    off, sc = x.mean(0), x.std(0)
    xs = (x - off) / sc
    n_val = min(held.n, 20000)  # the same validation set for the sweep and the singles
    xv = (held.inputs("paper")[:n_val] - off) / sc
    yv = held.direction[:n_val]
    results["sweep"] = sweep_cost(xs, sub.direction, xv, yv, epochs=2 if q else 3)
    log(f"sweep: {results['sweep']}")
    write()

    # --- the paper's per-sample rule for ANN1 ----------------------------------------------
    t = time.perf_counter()
    rule = TrainConfig(epochs=2 if q else 5, optimizer="paper", lr=0.01, schedule="constant")
    pr = train_networks(xs, sub.direction, xv, yv, widths=32, activations=ANN1_ACTIVATIONS, config=rule)
    t_paper_rule = time.perf_counter() - t
    ad = train_networks(xs, sub.direction, xv, yv, widths=32, activations=ANN1_ACTIVATIONS,
                        config=TrainConfig(epochs=2 if q else 5))  # fmt: skip
    results["paper_rule_ann1"] = dict(
        train_samples=int(xs.shape[0]),
        width=32,
        paper_rule=dict(lr=0.01, epochs=len(pr.history["epoch"]), seconds=t_paper_rule,
                        held_out_accuracy=float(pr.history["val_metric"][int(pr.best_epoch[0]) - 1][0])),
        adam=dict(lr=TrainConfig().lr, epochs=len(ad.history["epoch"]), seconds=ad.seconds,
                  held_out_accuracy=float(ad.history["val_metric"][int(ad.best_epoch[0]) - 1][0])),
    )  # fmt: skip
    log(f"paper rule: {results['paper_rule_ann1']}")
    write()
    log(f"done in {time.perf_counter() - t_start:.0f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
