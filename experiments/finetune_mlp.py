"""Study: does gradient fine-tuning through rollouts lower the imitation MLP's collisions?

1. Trains the imitation-only MLP the way `jaxnav reproduce` does (teacher
   demonstrations on `--n-teach` workspaces, relative encoding, width 32), or
   loads one with `--params`.
2. Evaluates it on held-out workspaces (`--eval-n`, keys never used in training)
   with 8 and with 16 obstacles.
3. Fine-tunes it with `jaxnav.finetune` on fresh random workspaces with 8 to 16
   obstacles (truncated backpropagation, gradient clipping, `jax.checkpoint`),
   keeping the iterate with the fewest collisions on `--val-n` validation
   workspaces (8 to 16 obstacles, a key of their own; `--val-split per-count`:
   one set with 8 and one with 16) among those whose validation success is not
   below the starting controller's.
4. Evaluates the tuned controller on the same held-out workspaces.

Writes `experiments/results/finetune_mlp.json` (before/after summaries, settings,
the learning curve) and `finetune_mlp.png` (learning curve and before/after bars).

Run: `python experiments/finetune_mlp.py` (about 10-20 minutes on 2 CPU cores);
`--quick` for a smoke test.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import jax
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import jaxnav  # noqa: E402
from jaxnav.learn import _data as data  # noqa: E402
from jaxnav.learn._finetune import TUNE_CHOICES, FinetuneConfig, finetune, hard_workspaces, tune_mask  # noqa: E402
from jaxnav.learn._netfile import load_mlp, save_mlp  # noqa: E402
from jaxnav.runs._distributed import set_cpu_devices  # noqa: E402
from jaxnav.runs._io import write_json  # noqa: E402

KEYS = (
    "success_rate",
    "success_ci95",
    "collision_rate",
    "collision_ci95",
    "out_of_bounds_rate",
    "timeout_rate",
    "time_ratio_median",
    "path_length_ratio_median",
    "min_clearance_median",
    "max_turn_over_half_pi",
)


def log(msg: str) -> None:
    print(f"[finetune_mlp {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _paired(before, after) -> dict:
    """How the same held-out episodes changed status: the nonzero `from->to` counts and
    an exact two-sided sign test (McNemar) on success and on collision."""
    s0, s1 = np.asarray(before.episodes.status), np.asarray(after.episodes.status)
    names = {int(s): s.name.lower() for s in jaxnav.Status}
    moves = {}
    for a in np.unique(np.concatenate([s0, s1])):
        for b in np.unique(s1[s0 == a]):
            n = int(np.sum((s0 == a) & (s1 == b)))
            if a != b and n:
                moves[f"{names[int(a)]}->{names[int(b)]}"] = n

    def sign_test(flag):
        gained, lost = int(np.sum(~flag(s0) & flag(s1))), int(np.sum(flag(s0) & ~flag(s1)))
        m = gained + lost
        tail = sum(math.comb(m, i) for i in range(min(gained, lost) + 1)) / 2.0**m if m else 1.0
        return dict(gained=gained, lost=lost, p_two_sided=min(1.0, 2 * tail))

    reached, collided = int(jaxnav.Status.REACHED), int(jaxnav.Status.COLLIDED)
    return dict(
        changed=int(np.sum(s0 != s1)),
        moves=moves,
        success=sign_test(lambda s: s == reached),
        collision=sign_test(lambda s: s == collided),
    )


def _summary(res) -> dict:
    """The summary fields, with the largest turn of any step of any episode over pi/2
    (Theorem 1 needs it <= 1; a tuned eps_max above pi/2 makes it worth checking)."""
    return dict(res.to_dict(), max_turn_over_half_pi=float(np.max(res.episodes.max_abs_eps)) / (math.pi / 2))


def held_out(key, n: int, n_obstacles: int, cfg: jaxnav.SimConfig):
    wcfg = jaxnav.WorkspaceConfig(n_obstacles=(n_obstacles, n_obstacles))
    ws = jaxnav.sample_workspaces(key, n, wcfg)
    return ws, cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, 2.0, multiple=64), save_every=0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", type=Path, help="start from this MLP file instead of training one")
    p.add_argument("--n-teach", type=int, default=1024)
    p.add_argument("--eval-n", type=int, default=10_000)
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--w-clearance", type=float, default=FinetuneConfig.w_clearance)
    p.add_argument("--margin", type=float, default=FinetuneConfig.margin)
    p.add_argument("--softness", type=float, default=FinetuneConfig.softness)
    p.add_argument("--w-time", type=float, default=FinetuneConfig.w_time)
    p.add_argument("--w-progress", type=float, default=FinetuneConfig.w_progress)
    p.add_argument("--barrier", choices=("mean", "min"), default=FinetuneConfig.barrier)
    p.add_argument("--w-anchor", type=float, default=FinetuneConfig.w_anchor)
    p.add_argument(
        "--anchor-to",
        choices=("start", "teacher"),
        default="start",
        help="the anchor term's reference: the starting MLP, or the teacher (on-policy imitation)",
    )
    p.add_argument(
        "--pool-n",
        type=int,
        default=0,
        help="mine this many random training workspaces for the starting controller's collisions and "
        "near misses (min clearance < --pool-clearance within the training horizon); 0: no pool",
    )
    p.add_argument("--pool-clearance", type=float, default=0.1)
    p.add_argument(
        "--tune",
        choices=TUNE_CHOICES,
        default="weights",
        help="what to tune (jaxnav.learn._finetune.tune_mask): both networks' weights, the turn scale eps_max, "
        "both, or the output layers of both networks",
    )
    p.add_argument("--pool-fraction", type=float, default=0.5, help="share of each batch from the pool")
    p.add_argument("--val-n", type=int, default=4096, help="validation workspaces for model selection (0: none)")
    p.add_argument("--val-every", type=int, default=10)
    p.add_argument(
        "--val-split",
        choices=("mixed", "per-count"),
        default="mixed",
        help="one validation set with 8 to 16 obstacles, or one with 8 and one with 16",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="tiny sizes, a smoke test")
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "finetune_mlp.json")
    a = p.parse_args(argv)
    set_cpu_devices()  # evaluations split over one XLA CPU device per core
    if a.quick:
        a.n_teach, a.eval_n, a.iterations, a.batch, a.steps, a.window, a.val_n = 64, 500, 5, 16, 200, 50, 256

    cfg = jaxnav.SimConfig()
    key = jax.random.key(a.seed)
    k_teach, k_tune, k_eval8, k_eval16, k_val = (jax.random.fold_in(key, i) for i in range(5))
    t0 = time.perf_counter()
    if a.params:
        ctl, _ = load_mlp(a.params)
        source = str(a.params)
    else:
        log(f"teacher demonstrations on {a.n_teach} workspaces, training ANN1 + ANN2 (relative, width 32)")
        ds = data.teacher_demonstrations(k_teach, a.n_teach, cfg=cfg)
        tr, val = data.split(ds, 0.2, key=k_teach)
        ctl = jaxnav.train_controller(
            tr,
            width=32,
            encoding="relative",
            config=jaxnav.TrainConfig(epochs=20, batch_size=256, seed=a.seed),
            val=val,
        ).controller
        source = f"trained here: {a.n_teach} teacher workspaces, relative encoding, width 32, 20 epochs"
    # Strongly typed leaves, so the tuned controller reuses the evaluation's compilation.
    ctl = jaxnav.strong_leaves(ctl)

    sets = {k: held_out(kk, a.eval_n, k, cfg) for k, kk in ((8, k_eval8), (16, k_eval16))}
    before, runs, paired = {}, {}, {}
    for k, (ws, ecfg) in sets.items():
        runs[k] = jaxnav.evaluate(ws, ctl, ecfg)
        before[k] = _summary(runs[k])
        log(
            f"before, {k} obstacles: success {before[k]['success_rate']:.4f}, "
            f"collision {before[k]['collision_rate']:.4f}"
        )

    fc = FinetuneConfig(
        iterations=a.iterations,
        batch=a.batch,
        steps=a.steps,
        window=a.window,
        lr=a.lr,
        w_clearance=a.w_clearance,
        margin=a.margin,
        softness=a.softness,
        w_time=a.w_time,
        w_progress=a.w_progress,
        barrier=a.barrier,
        w_anchor=a.w_anchor,
    )
    train_ws = jaxnav.WorkspaceConfig(n_obstacles=(8, 16))
    log(f"fine-tuning: {fc.iterations} iterations x {fc.batch} workspaces (8-16 obstacles) x {fc.steps} steps")
    t_tune = time.perf_counter()
    val = None
    if a.val_n and a.val_split == "mixed":  # model selection on workspaces apart from both held-out sets
        vws = jaxnav.sample_workspaces(k_val, a.val_n, train_ws)
        val = [(vws, cfg.replace(steps=jaxnav.horizon_steps(vws, cfg, 2.0, multiple=64), save_every=0))]
    elif a.val_n:
        val = [held_out(jax.random.fold_in(k_val, k), a.val_n, k, cfg) for k in sets]
    pool, pool_info = None, None
    if a.pool_n:
        mined = jaxnav.sample_workspaces(jax.random.fold_in(key, 5), a.pool_n, train_ws)
        pool, s_ = hard_workspaces(ctl, mined, cfg.replace(steps=fc.steps, save_every=0), clearance=a.pool_clearance)
        pool_info = dict(
            mined=a.pool_n,
            kept=int(pool.batch_size),
            clearance=a.pool_clearance,
            fraction=a.pool_fraction,
            collision_rate_of_start=s_.collision_rate,
        )
        log(f"pool: {pool.batch_size} of {a.pool_n} mined workspaces (collisions {100 * s_.collision_rate:.2f} %)")
    tuned, history = finetune(
        ctl,
        k_tune,
        cfg=cfg,
        ws_config=train_ws,
        fc=fc,
        val=val,
        val_every=a.val_every,
        pool=pool,
        pool_fraction=a.pool_fraction,
        trainable=tune_mask(a.tune),
        reference=jaxnav.TeacherController() if a.anchor_to == "teacher" else None,
    )
    tune_s = time.perf_counter() - t_tune

    after = {}
    for k, (ws, ecfg) in sets.items():
        res = jaxnav.evaluate(ws, tuned, ecfg)
        after[k], paired[k] = _summary(res), _paired(runs[k], res)
        log(f"after, {k} obstacles: success {after[k]['success_rate']:.4f}, collision {after[k]['collision_rate']:.4f}")

    rows = {
        str(k): {
            "before": {f: before[k][f] for f in KEYS},
            "after": {f: after[k][f] for f in KEYS},
            "paired": paired[k],
            "steps": sets[k][1].steps,
        }
        for k in sets
    }
    out = a.out
    out.parent.mkdir(parents=True, exist_ok=True)
    save_mlp(out.with_suffix(".npz"), tuned, {"finetuned_from": source})
    write_json(
        out,
        {
            "source": source,
            "seed": a.seed,
            "eval_n": a.eval_n,
            "finetune": dataclasses.asdict(fc),
            "train_obstacles": [8, 16],
            "val_n": a.val_n,
            "val_every": a.val_every,
            "val_split": a.val_split,
            "pool": pool_info,
            "tune": a.tune,
            "anchor_to": a.anchor_to,
            "tune_seconds": round(tune_s, 1),
            "total_seconds": round(time.perf_counter() - t0, 1),
            "results": rows,
            "history": history,
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
        },
    )
    _plot(history, before, after, out.with_suffix(".png"))
    for k in sets:
        b, f = before[k], after[k]
        print(
            f"{k:>2} obstacles: success {100 * b['success_rate']:.2f}% -> {100 * f['success_rate']:.2f}%, "
            f"collision {100 * b['collision_rate']:.2f}% -> {100 * f['collision_rate']:.2f}%"
        )
    log(f"wrote {out} and {out.with_suffix('.png')}")
    return 0


def _plot(history, before, after, path) -> None:
    scale = np.asarray(history.get("eps_max", [0.0])) / (math.pi / 2)
    moved = scale.size > 1 and np.ptp(scale) > 0
    fig, axes = plt.subplots(1, 3 if moved else 2, figsize=(16 if moved else 11, 4))
    ax0, ax1 = axes[0], axes[-1]
    ax0.plot(range(1, len(history["loss"]) + 1), history["loss"])
    ax0.set(xlabel="iteration", ylabel="loss", title="fine-tuning loss")
    ax0.grid(alpha=0.3)
    if moved:
        axes[1].plot(range(1, scale.size + 1), scale)
        axes[1].set(xlabel="iteration", ylabel="eps_max / (pi/2)", title="turn scale")
        axes[1].grid(alpha=0.3)
    if history.get("val_iteration"):
        axv = ax0.twinx()
        coll = [100 * sum(c) / len(c) for c in history["val_collision"]]
        axv.plot(history["val_iteration"], coll, "o-", color="tab:red", ms=3)
        axv.axvline(history["best_iteration"], color="tab:red", ls=":", lw=1)
        axv.set_ylabel("validation collision rate, % (dotted: selected)", color="tab:red")
    labels, x = [], 0
    for k in before:
        for name, s, color in (("before", before[k], "tab:gray"), ("after", after[k], "tab:blue")):
            lo, hi = s["collision_ci95"]
            rate = 100 * s["collision_rate"]
            ax1.bar(x, rate, color=color, yerr=[[rate - 100 * lo], [100 * hi - rate]], capsize=4)
            labels.append(f"{k} obs.\n{name}")
            x += 1
        x += 0.5
    ticks = [i + 0.5 * (i // 2) for i in range(len(labels))]
    ax1.set_xticks(ticks, labels)
    ax1.set(ylabel="collision rate, % (95 % CI)", title="held-out collisions")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
