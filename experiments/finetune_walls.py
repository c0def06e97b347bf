"""Study: fine-tuning through rollouts learns what the paper's teacher never showed.

1. Imitation: an MLP with the "aware" encoding `(R, sin delta, cos delta, d)` learns
   the paper teacher's labels (walls off, Rules 1-4 as printed but for the turn
   sign) on `--n-teach` random default workspaces. Its labels know neither the
   walls nor the target-aware rule.
2. Fine-tuning: `jaxnav.finetune` with `SimConfig(walls=True)` on the suites'
   *train* split (every suite, padded to one obstacle count), no new labels: the
   loss is progress, time and a clearance barrier on disks and walls. Model
   selection on the suites' *val* split, by failures.
3. Evaluation on the suites' *test* split (`--eval-n` worlds each, never used
   above): paper teacher, improved teacher (target-aware, walls), APF, the
   imitation MLP with walls off (its own set-up) and on, the fine-tuned MLP (walls
   on), with Wilson intervals and exact paired sign tests.

Writes `experiments/results/finetune_walls.json` (settings, learning curve, the
suite table, sign tests), `finetune_walls.md` (the tables), `finetune_walls.png`
(learning curve and validation), `suite_finetune_walls.png` (the suite figure),
and the two networks `mlp_aware_imitation.npz` and `mlp_aware_finetuned.npz`.

Run: `python experiments/finetune_walls.py` (about 30-60 minutes on 2 CPU cores);
`--quick` for a smoke test.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

import jaxnav
from jaxnav.learn import _data as data
from jaxnav.learn._finetune import TUNE_CHOICES, FinetuneConfig, finetune, hard_workspaces, tune_mask
from jaxnav.learn._netfile import load_mlp, save_mlp
from jaxnav.runs._distributed import set_cpu_devices
from jaxnav.runs._io import atomic_write, save_figure, write_json
from jaxnav.runs._suites import SUITES, evaluate_suite, sample_suite

RESULTS = Path(__file__).parent / "results"


def log(msg: str) -> None:
    print(f"[finetune_walls {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def imitation_mlp(key, n_teach: int, width: int, epochs: int, seed: int):
    """ANN1 + ANN2 on the paper teacher's demonstrations, aware encoding, walls off."""
    cfg = jaxnav.SimConfig()
    ds = data.teacher_demonstrations(key, n_teach, cfg=cfg)
    tr, val = data.split(ds, 0.2, key=key)
    res = jaxnav.train_controller(
        tr,
        width=width,
        encoding="aware",
        config=jaxnav.TrainConfig(epochs=epochs, batch_size=256, seed=seed),
        val=val,
    )
    return res.controller, ds.n


def train_pool(key, per_suite: int, suites) -> jaxnav.Workspace:
    """`per_suite` train-split worlds of every suite, padded to one obstacle count, shuffled."""
    parts = [sample_suite(s, key, per_suite, split="train") for s in suites]
    k = max(p.max_obstacles for p in parts)
    parts = [jaxnav.pad_obstacles(p, k) for p in parts]
    pool = jaxnav.Workspace(*(jnp.concatenate(cols) for cols in zip(*parts)))
    order = np.asarray(jax.random.permutation(jax.random.fold_in(key, 1), pool.batch_size))
    return jaxnav.Workspace(*(np.asarray(a)[order] for a in pool))


def val_sets(key, n: int, suites, walls_cfg: jaxnav.SimConfig) -> list:
    out = []
    for s in suites:
        ws = sample_suite(s, key, n, split="val")
        cfg = SUITES[s].sim_config(walls_cfg)
        out.append((ws, cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, 2.0, multiple=64), save_every=0)))
    return out


def learning_figure(history: dict, suites) -> Figure:
    fig = Figure(figsize=(12, 4))
    a, b = fig.subplots(1, 2)
    it = np.arange(1, len(history["loss"]) + 1)
    a.plot(it, history["loss"], lw=1, color="tab:gray")
    k = max(3, len(it) // 20)
    if len(it) >= k:
        a.plot(it[k - 1 :], np.convolve(history["loss"], np.ones(k) / k, mode="valid"), lw=2, label=f"mean of {k}")
        a.legend()
    a.set(xlabel="iteration", ylabel="loss", title="fine-tuning loss (walls on, train split)")
    a.grid(alpha=0.3)
    if history.get("val_iteration"):
        fail = 100 * (1 - np.asarray(history["val_success"]))  # [V, S]
        for j, s in enumerate(suites):
            b.plot(history["val_iteration"], fail[:, j], "o-", ms=3, label=s)
        b.plot(history["val_iteration"], fail.mean(axis=1), "k-", lw=2, label="mean")
        b.axvline(history["best_iteration"], color="k", ls=":", lw=1, label="selected")
        b.set_yscale("symlog", linthresh=1.0)
        b.set(xlabel="iteration", ylabel="failures, % (val split)", title="validation failures per suite")
        b.legend(fontsize=7, ncol=2)
        b.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--start", type=Path, help="start from this imitation MLP instead of training one")
    p.add_argument("--tuned", type=Path, help="skip fine-tuning: evaluate this fine-tuned MLP")
    p.add_argument("--n-teach", type=int, default=1024)
    p.add_argument("--width", type=int, default=16)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--pool-per-suite", type=int, default=2048)
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=1200)
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--target-radius", type=float, default=0.5, help="rT of the training episodes")
    p.add_argument("--w-progress", type=float, default=FinetuneConfig.w_progress)
    p.add_argument("--w-time", type=float, default=FinetuneConfig.w_time)
    p.add_argument("--w-clearance", type=float, default=FinetuneConfig.w_clearance)
    p.add_argument("--barrier", choices=("mean", "min"), default=FinetuneConfig.barrier)
    p.add_argument(
        "--tune", choices=TUNE_CHOICES, default="weights", help="what to tune (jaxnav.learn._finetune.tune_mask)"
    )
    p.add_argument(
        "--hard-fraction",
        type=float,
        default=0.0,
        help="share of each batch from the pool's hard cases (worlds where the start collides or passes within "
        "--hard-clearance of a disk in the training horizon, walls on); the rest fresh default worlds",
    )
    p.add_argument("--hard-clearance", type=float, default=0.1)
    p.add_argument("--val-n", type=int, default=512, help="val-split worlds per suite for model selection")
    p.add_argument("--val-every", type=int, default=20)
    p.add_argument("--eval-n", type=int, default=10_000, help="test-split worlds per suite")
    p.add_argument("--suites", default=",".join(SUITES), help="comma-separated suite names (default all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="tiny sizes, a smoke test")
    p.add_argument("--out", type=Path, default=RESULTS / "finetune_walls.json")
    a = p.parse_args(argv)
    set_cpu_devices()
    if a.quick:
        a.n_teach, a.epochs, a.pool_per_suite, a.iterations, a.batch, a.steps = 64, 3, 32, 4, 8, 200
        a.window, a.val_n, a.val_every, a.eval_n = 50, 64, 2, 128
    suites = [s.strip() for s in a.suites.split(",") if s.strip()]
    out = a.out
    out.parent.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(a.seed)
    k_teach, k_tune, k_pool, k_val, k_test = (jax.random.fold_in(key, i) for i in range(5))
    t0 = time.perf_counter()

    if a.start:
        start, _ = load_mlp(a.start)
        n_samples = None
    else:
        log(f"imitation: paper-teacher demonstrations on {a.n_teach} workspaces, aware encoding, width {a.width}")
        start, n_samples = imitation_mlp(k_teach, a.n_teach, a.width, a.epochs, a.seed)
        save_mlp(out.parent / "mlp_aware_imitation.npz", start, {"trained_on": "paper teacher, walls off"})
    start = jaxnav.strong_leaves(start)
    t_imitation = time.perf_counter() - t0

    walls_cfg = jaxnav.SimConfig(walls=True)
    fc = FinetuneConfig(
        iterations=a.iterations,
        batch=a.batch,
        steps=a.steps,
        window=a.window,
        lr=a.lr,
        w_progress=a.w_progress,
        w_time=a.w_time,
        w_clearance=a.w_clearance,
        barrier=a.barrier,
    )
    history, t_tune, n_hard = {}, 0.0, None
    if a.tuned:
        tuned, _ = load_mlp(a.tuned)
    else:
        pool = train_pool(k_pool, a.pool_per_suite, suites)
        val = val_sets(k_val, a.val_n, suites, walls_cfg)
        train_cfg = walls_cfg.replace(target_radius=a.target_radius)
        wcfg = jaxnav.WorkspaceConfig(n_obstacles=(pool.max_obstacles, pool.max_obstacles))
        batch_pool, fraction = pool, 1.0
        if a.hard_fraction > 0:
            # Hard cases of the train split come through `finetune`'s pool, the rest of each
            # batch fresh from the default sampler with 8 to K obstacles.
            wcfg = jaxnav.WorkspaceConfig(n_obstacles=(8, pool.max_obstacles))
            hard, _ = hard_workspaces(start, pool, train_cfg.replace(steps=fc.steps), clearance=a.hard_clearance)
            n_hard = hard.batch_size
            log(f"hard cases: {n_hard:,} of {pool.batch_size:,} train-split worlds")
            batch_pool = hard
            fraction = a.hard_fraction
        log(
            f"fine-tuning: {fc.iterations} iterations x {fc.batch} train-split worlds ({pool.batch_size:,} in the "
            f"pool, {len(suites)} suites) x {fc.steps} steps, walls on, rT {a.target_radius:g}"
        )
        t1 = time.perf_counter()
        tuned, history = finetune(
            start,
            k_tune,
            cfg=train_cfg,
            ws_config=wcfg,
            fc=fc,
            val=val,
            val_every=a.val_every,
            pool=batch_pool,
            pool_fraction=fraction,
            trainable=tune_mask(a.tune),
            select="failures",
        )
        t_tune = time.perf_counter() - t1
        save_mlp(out.parent / "mlp_aware_finetuned.npz", tuned, {"finetuned_from": "mlp_aware_imitation.npz"})
        save_figure(learning_figure(history, suites), out.with_suffix(".png"))
    tuned = jaxnav.strong_leaves(tuned)

    entries = {
        "paper teacher": (jaxnav.TeacherController(), False),
        "improved teacher": (jaxnav.TeacherController(target_aware=True), True),
        "APF": (jaxnav.APFController(), False),
        "MLP imitation": (start, False),
        "MLP imitation + walls": (start, True),
        "MLP fine-tuned": (tuned, True),
    }
    log(f"evaluation: {len(entries)} controllers x {len(suites)} suites x {a.eval_n:,} test-split worlds")
    t2 = time.perf_counter()
    res = evaluate_suite(entries, suites=suites, n=a.eval_n, key=k_test, split="test", progress=True)
    t_eval = time.perf_counter() - t2
    pairs = [
        ("MLP imitation", "MLP fine-tuned"),
        ("MLP imitation + walls", "MLP fine-tuned"),
        ("paper teacher", "MLP fine-tuned"),
        ("improved teacher", "MLP fine-tuned"),
    ]
    tests = []
    for s in suites:
        rows = {r["controller"]: r for r in res.rows if r["suite"] == s}
        for x, y in pairs:
            t = res.sign_test(s, x, y)
            fx, fy = 1 - rows[x]["success_rate"], 1 - rows[y]["success_rate"]
            tests.append(
                dict(
                    suite=s,
                    a=x,
                    b=y,
                    failures_a=fx,
                    failures_b=fy,
                    failure_ratio=fy / fx if fx > 0 else None,
                    a_only=t.a_only,
                    b_only=t.b_only,
                    p_value=t.p_value,
                )
            )
    res.write(out.parent, stem="suite_finetune_walls")
    md = ["# Fine-tuning through rollouts with walls and the aware encoding", "", res.markdown(), ""]
    md += ["## Paired sign tests (failures of A and B, successes only A / only B)", ""]
    md += [
        "| suite | A | B | fail A % | fail B % | B/A | only A | only B | p |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for t in tests:
        ratio = "-" if t["failure_ratio"] is None else f"{t['failure_ratio']:.2f}"
        md.append(
            f"| {t['suite']} | {t['a']} | {t['b']} | {100 * t['failures_a']:.2f} | {100 * t['failures_b']:.2f} | "
            f"{ratio} | {t['a_only']} | {t['b_only']} | {t['p_value']:.2g} |"
        )
    atomic_write(out.with_suffix(".md"), lambda f: f.write(("\n".join(md) + "\n").encode()))
    write_json(
        out,
        {
            "seed": a.seed,
            "suites": suites,
            "imitation": dict(n_teach=a.n_teach, width=a.width, epochs=a.epochs, samples=n_samples),
            "finetune": dataclasses.asdict(fc),
            "train_target_radius": a.target_radius,
            "pool_per_suite": a.pool_per_suite,
            "tune": a.tune,
            "hard_fraction": a.hard_fraction,
            "hard_cases": n_hard,
            "val_n": a.val_n,
            "val_every": a.val_every,
            "eval_n": a.eval_n,
            "seconds": dict(
                imitation=round(t_imitation, 1),
                finetune=round(t_tune, 1),
                evaluation=round(t_eval, 1),
                total=round(time.perf_counter() - t0, 1),
            ),
            "env_steps_finetune": fc.iterations * fc.batch * fc.steps,
            "history": history,
            "rows": res.rows,
            "sign_tests": tests,
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
    )
    print("\n".join(md))
    log(f"wrote {out} and its companions in {out.parent}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
