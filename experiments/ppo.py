"""PPO on `jaxnav.env.NavEnv`: model-free RL on the worlds that imitation and fine-tuning use.

PureJaxRL-style PPO in JAX and optax: the environment steps, the policy, GAE and the
clipped-surrogate updates of `--updates-per-call` updates are one jitted function,
vmapped over `--seeds` seeds (each seed its own `--envs` environments); the script
calls it until `--updates` updates are done or `--budget-min` minutes have passed,
printing a progress line after each call. `--stop-after N` stops after `N` updates
while the learning rate still decays over `--updates`: the committed run is
`--stop-after 960 --budget-min 0`, the same bits on any machine of the same set-up.
The JSON records the updates done and what stopped them (`stopped_by`: `updates`,
`stop_after` or `budget`).

- Environment: `NavEnv` with walls seen, the aware encoding `(R, sin delta, cos delta,
  d)`, target radius `--target-radius`, over `--pool-per-suite` *train*-split worlds of
  every suite (as `experiments/finetune_walls.py` fine-tunes), wrapped in gymnax's
  `LogWrapper`.
- Policy: a Gaussian whose mean is the paper's controller `eps = y1 * y2 * pi/2`
  (ANN1 tanh, ANN2 sigmoid, `--width` hidden units each, the architecture of the
  imitation and fine-tuned MLPs), a learned log standard deviation, and a separate
  critic (two tanh layers of 64). Truncated episodes are bootstrapped with the value
  of their final observation.
- Evaluation: the mean action as a `jaxnav.MLPController` (walls on) with
  `jaxnav.evaluate_suite` on the suites' *test* split, `--eval-n` worlds each, drawn
  with the key of `experiments/finetune_walls.py` (`fold_in(key(0), 4)`): the worlds of
  `experiments/results/suite_finetune_walls.*`. The improved teacher and the
  fine-tuned MLP run again on them, and their statuses are checked against that file,
  so the PPO row can sit beside the stored rows.

Writes `experiments/results/ppo_default.csv` (learning curve), `ppo_default.png`,
`ppo_default.json` (settings, compute, curve, evaluation), `ppo_suite.{md,csv,json,png}`
(the suite evaluation of PPO and the re-run controllers), `ppo_comparison.md` (every
controller on the same test worlds, with the compute each training used) and the
policy `mlp_aware_ppo.npz`.

Run: `nice -n 10 python experiments/ppo.py --stop-after 960 --budget-min 0` (11 to 20
minutes of training on 2 CPU cores, then the evaluation); `--quick` for a smoke test.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from gymnax.wrappers import LogWrapper
from matplotlib.figure import Figure

import jaxnav
from jaxnav.env import NavEnv, suite_pool
from jaxnav.learn import MLPController, Net, init_mlp, load_mlp, mlp_apply, save_mlp
from jaxnav.runs import SUITES, evaluate_suite
from jaxnav.runs._io import atomic_write, save_figure, write_csv, write_json
from jaxnav.runs._suites import decode_statuses

RESULTS = Path(__file__).parent / "results"
HALF_PI = math.pi / 2
# Feature scales of the aware encoding (R, sin delta, cos delta, d): the clearance in units
# of d_max, the distance to the target in units of 10.
SCALE = (2.0, 1.0, 1.0, 10.0)


def log(msg: str) -> None:
    print(f"[ppo {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


class Policy(NamedTuple):
    ann1: Net  # direction network, tanh / tanh
    ann2: Net  # magnitude network, sigmoid / sigmoid
    log_std: jax.Array  # [] log standard deviation of the turn, radians
    critic: list  # [(w, b)] tanh hidden layers, linear output


class Transition(NamedTuple):
    obs: jax.Array  # [E, F]
    action: jax.Array  # [E, 1]
    logp: jax.Array  # [E]
    value: jax.Array  # [E]
    reward: jax.Array  # [E]
    done: jax.Array  # [E]
    ended: jax.Array  # [E] an episode ended at this step (terminated or truncated)
    status: jax.Array  # [E] its status (jaxnav.Status) where ended
    ep_return: jax.Array  # [E] its return where ended
    ep_length: jax.Array  # [E] its length where ended


def init_policy(key, n_in: int, width: int, std: float) -> Policy:
    k1, k2, k3 = jax.random.split(key, 3)
    scale = jnp.asarray(SCALE[:n_in], jnp.float32)
    offset = jnp.zeros((n_in,), jnp.float32)
    l1 = init_mlp(k1, (n_in, width, 1))
    l1[-1] = (l1[-1][0] * 0.01, l1[-1][1])  # y1 ~ 0: the initial mean turn is about zero
    l2 = init_mlp(k2, (n_in, width, 1))
    critic = init_mlp(k3, (n_in, 64, 64, 1))
    return Policy(Net(l1, offset, scale), Net(l2, offset, scale), jnp.log(jnp.float32(std)), critic)


def mean_turn(pi: Policy, obs):
    """`[..., 1]` mean turn: the MLP controller's `clip(y1 * y2 * pi/2)` on raw features."""
    y1 = mlp_apply(pi.ann1.layers, (obs - pi.ann1.offset) / pi.ann1.scale, "tanh", "tanh")
    y2 = mlp_apply(pi.ann2.layers, (obs - pi.ann2.offset) / pi.ann2.scale, "sigmoid", "sigmoid")
    return jnp.clip(y1 * y2 * HALF_PI, -HALF_PI, HALF_PI)


def value(pi: Policy, obs):
    x = jnp.clip(obs / jnp.asarray(SCALE[: obs.shape[-1]], obs.dtype), -10.0, 10.0)
    return mlp_apply(pi.critic, x, "tanh", "linear")[..., 0]


def log_prob(pi: Policy, obs, action):
    mu = mean_turn(pi, obs)
    z = (action - mu) / jnp.exp(pi.log_std)
    return jnp.sum(-0.5 * z * z - pi.log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def controller(pi: Policy) -> MLPController:
    """The policy's mean turn as a controller for `jaxnav.evaluate`."""
    return jaxnav.strong_leaves(MLPController(pi.ann1, pi.ann2, encoding="aware"))


def make_segment(env, a):
    """The jitted `(runner, params) -> (runner, metrics)`: `a.updates_per_call` PPO updates of one seed."""
    n_env, n_steps = a.envs, a.steps
    batch = n_env * n_steps
    mb = batch // a.minibatches

    def loss_fn(pi, tr, adv, target):
        logp = log_prob(pi, tr.obs, tr.action)
        ratio = jnp.exp(logp - tr.logp)
        adv_n = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = -jnp.minimum(ratio * adv_n, jnp.clip(ratio, 1 - a.clip, 1 + a.clip) * adv_n).mean()
        v = value(pi, tr.obs)
        v_clip = tr.value + jnp.clip(v - tr.value, -a.clip, a.clip)
        vf = 0.5 * jnp.maximum((v - target) ** 2, (v_clip - target) ** 2).mean()
        entropy = pi.log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e)
        return pg + a.vf_coef * vf - a.ent_coef * entropy, (pg, vf, entropy)

    def update(runner, params):
        pi, opt_state, env_state, obs, key = runner

        def env_step(carry, _):
            pi, env_state, obs, key = carry
            key, k_act, k_env = jax.random.split(key, 3)
            mu = mean_turn(pi, obs)
            action = mu + jnp.exp(pi.log_std) * jax.random.normal(k_act, mu.shape)
            logp = log_prob(pi, obs, action)
            v = value(pi, obs)
            keys = jax.random.split(k_env, n_env)
            obs2, env_state, reward, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                keys, env_state, action, params
            )
            # A truncated episode would have gone on: bootstrap from its last observation.
            boot = a.gamma * value(pi, info["final_observation"])
            reward = reward + jnp.where(trunc & ~term, boot, 0.0)
            ended = term | trunc
            tr = Transition(
                obs,
                action,
                logp,
                v,
                reward,
                ended.astype(jnp.float32),
                ended,
                info["status"],
                info["returned_episode_returns"],
                info["returned_episode_lengths"],
            )
            return (pi, env_state, obs2, key), tr

        (pi, env_state, obs, key), traj = jax.lax.scan(env_step, (pi, env_state, obs, key), None, n_steps)
        last_v = value(pi, obs)

        def gae(carry, tr):
            adv, next_v = carry
            delta = tr.reward + a.gamma * next_v * (1 - tr.done) - tr.value
            adv = delta + a.gamma * a.gae_lambda * (1 - tr.done) * adv
            return (adv, tr.value), adv

        _, adv = jax.lax.scan(gae, (jnp.zeros_like(last_v), last_v), traj, reverse=True)
        target = adv + traj.value

        def epoch(carry, _):
            pi, opt_state, key = carry
            key, k = jax.random.split(key)
            perm = jax.random.permutation(k, batch)
            flat = jax.tree.map(lambda x: x.reshape((batch,) + x.shape[2:])[perm], (traj, adv, target))
            mbs = jax.tree.map(lambda x: x.reshape((a.minibatches, mb) + x.shape[1:]), flat)

            def minibatch(carry, b):
                pi, opt_state = carry
                tr, ad, tg = b
                (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(pi, tr, ad, tg)
                upd, opt_state = opt.update(g, opt_state, pi)
                return (optax.apply_updates(pi, upd), opt_state), (loss, *aux)

            (pi, opt_state), losses = jax.lax.scan(minibatch, (pi, opt_state), mbs)
            return (pi, opt_state, key), losses

        (pi, opt_state, key), losses = jax.lax.scan(epoch, (pi, opt_state, key), None, a.epochs)
        ended = traj.ended
        n_end = ended.sum()

        def share(code):
            return jnp.where(ended & (traj.status == code), 1.0, 0.0).sum() / jnp.maximum(n_end, 1)

        metrics = dict(
            episodes=n_end,
            ep_return=jnp.where(ended, traj.ep_return, 0.0).sum() / jnp.maximum(n_end, 1),
            ep_length=jnp.where(ended, traj.ep_length, 0).sum() / jnp.maximum(n_end, 1),
            success=share(jaxnav.Status.REACHED),
            collision=share(jaxnav.Status.COLLIDED),
            out_of_bounds=share(jaxnav.Status.OUT_OF_BOUNDS),
            timeout=share(jaxnav.Status.TIMEOUT),
            reward=traj.reward.mean(),
            std=jnp.exp(pi.log_std),
            loss=losses[0].mean(),
            value_loss=losses[2].mean(),
        )
        return (pi, opt_state, env_state, obs, key), metrics

    total_updates = a.updates
    schedule = optax.linear_schedule(a.lr, a.lr * 0.1, total_updates * a.epochs * a.minibatches)
    opt = optax.chain(optax.clip_by_global_norm(a.max_grad_norm), optax.adam(schedule, eps=1e-5))

    def segment(runner, params):
        return jax.lax.scan(lambda r, _: update(r, params), runner, None, a.updates_per_call)

    def init(key, params):
        k_pi, k_env, key = jax.random.split(key, 3)
        pi = init_policy(k_pi, env.observation_space(params).shape[0], a.width, a.init_std)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_env, n_env), params)
        return (pi, opt.init(pi), env_state, obs, key)

    seg = jax.jit(jax.vmap(segment, in_axes=(0, None)))
    ini = jax.jit(jax.vmap(init, in_axes=(0, None)))
    return ini, seg


def curve_figure(rows: list, seeds: int) -> Figure:
    fig = Figure(figsize=(12, 4))
    axes = fig.subplots(1, 3)
    for s in range(seeds):
        r = [x for x in rows if x["seed"] == s]
        steps = np.array([x["env_steps"] for x in r]) / 1e6
        axes[0].plot(steps, [100 * x["success"] for x in r], label=f"seed {s}")
        axes[1].plot(steps, [100 * x["collision"] + 100 * x["out_of_bounds"] for x in r], label=f"seed {s}")
        axes[2].plot(steps, [x["ep_return"] for x in r], label=f"seed {s}")
    axes[0].set(ylabel="success, % of episodes ended", title="PPO on NavEnv (train split, walls on)")
    axes[1].set(ylabel="collision + exit, % of episodes ended", title="failures")
    axes[2].set(ylabel="episode return", title="return (progress + bonus - penalty)")
    for ax in axes:
        ax.set(xlabel="environment steps (millions, per seed)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--envs", type=int, default=256, help="environments per seed")
    p.add_argument("--steps", type=int, default=128, help="steps per environment and update")
    p.add_argument("--updates", type=int, default=2000, help="most updates (the learning-rate schedule's length)")
    p.add_argument("--updates-per-call", type=int, default=10)
    p.add_argument(
        "--budget-min", type=float, default=20.0, help="stop training after this many minutes (0: no time budget)"
    )
    p.add_argument(
        "--stop-after",
        type=int,
        default=0,
        help="stop after this many updates (a multiple of --updates-per-call; 0: run all --updates), "
        "keeping the learning-rate schedule of --updates",
    )
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--vf-coef", type=float, default=0.5)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--max-grad-norm", type=float, default=0.5)
    p.add_argument("--init-std", type=float, default=0.4, help="initial standard deviation of the turn, radians")
    p.add_argument("--width", type=int, default=16, help="hidden units of each of the two policy networks")
    p.add_argument("--target-radius", type=float, default=0.5, help="rT of the training episodes")
    p.add_argument("--pool-per-suite", type=int, default=2048)
    p.add_argument("--suites", default=",".join(SUITES))
    p.add_argument("--eval-n", type=int, default=10_000, help="test-split worlds per suite")
    p.add_argument("--reference", type=Path, default=RESULTS / "suite_finetune_walls.json")
    p.add_argument("--tuned", type=Path, default=RESULTS / "mlp_aware_finetuned.npz")
    p.add_argument("--policy", type=Path, help="skip training: evaluate this saved PPO policy")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="tiny sizes, a smoke test")
    p.add_argument("--out", type=Path, default=RESULTS / "ppo_default.json")
    a = p.parse_args(argv)
    if a.quick:
        a.seeds, a.envs, a.steps, a.updates, a.updates_per_call = 2, 16, 16, 4, 2
        a.epochs, a.minibatches, a.pool_per_suite, a.eval_n = 2, 2, 8, 64
    if a.budget_min < 0 or a.stop_after < 0 or a.stop_after % a.updates_per_call:
        p.error("--budget-min and --stop-after must be >= 0, --stop-after a multiple of --updates-per-call")
    suites = [s.strip() for s in a.suites.split(",") if s.strip()]
    out = a.out
    out.parent.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(a.seed)

    cfg = jaxnav.SimConfig(walls=True, target_radius=a.target_radius)
    pool = suite_pool(suites, jax.random.fold_in(key, 2), a.pool_per_suite, split="train")
    env = NavEnv(pool, cfg, encoding="aware")
    log(f"{env.name}: {env.n_worlds:,} train-split worlds of {len(suites)} suites, {pool.max_obstacles} slots")
    wrapped = LogWrapper(env)
    params = env.default_params
    rows, t_train, env_steps, n_updates, stopped_by = [], 0.0, 0, 0, None
    if a.policy is None:
        ini, seg = make_segment(wrapped, a)
        runner = ini(jax.random.split(jax.random.fold_in(key, 10), a.seeds), params)
        per_call = a.seeds * a.envs * a.steps * a.updates_per_call
        t0 = time.perf_counter()
        last_update = min(a.updates, a.stop_after) if a.stop_after else a.updates
        stopped_by = "updates" if last_update == a.updates else "stop_after"
        while n_updates < last_update:
            runner, m = seg(runner, params)
            m = jax.device_get(m)
            n_updates += a.updates_per_call
            env_steps += per_call
            wall = time.perf_counter() - t0
            for j in range(a.updates_per_call):
                for s in range(a.seeds):
                    u = n_updates - a.updates_per_call + j + 1
                    row = dict(seed=s, update=u, env_steps=u * a.envs * a.steps, wall_s=round(wall, 2))
                    row.update({k: float(v[s, j]) for k, v in m.items()})
                    rows.append(row)
            last = [r for r in rows[-a.seeds :]]
            log(
                f"update {n_updates:5d}  env steps {env_steps / 1e6:7.2f} M  {env_steps / wall / 1e3:6.1f} k/s  "
                + "  ".join(
                    f"seed {r['seed']}: success {100 * r['success']:5.1f} % collide {100 * r['collision']:4.1f} % "
                    f"return {r['ep_return']:6.3f} std {r['std']:.3f}"
                    for r in last
                )
            )
            if a.budget_min and wall > 60 * a.budget_min and n_updates < last_update:
                log(f"time budget of {a.budget_min:g} min reached")
                stopped_by = "budget"
                break
        t_train = time.perf_counter() - t0
        pis = runner[0]
        # The seed whose last 10 % of updates had the highest success on the train split.
        tail = [r for r in rows if r["update"] > 0.9 * n_updates]
        best = max(range(a.seeds), key=lambda s: np.mean([r["success"] for r in tail if r["seed"] == s]))
        pi = jax.tree.map(lambda x: x[best], pis)
        ctl = controller(pi)
        save_mlp(out.parent / "mlp_aware_ppo.npz", ctl, {"trained_by": "PPO, experiments/ppo.py", "seed": best})
        write_csv(out.with_suffix(".csv"), rows)
        save_figure(curve_figure(rows, a.seeds), out.with_suffix(".png"))
    else:
        ctl, _ = load_mlp(a.policy)
        best = None
    ctl = jaxnav.strong_leaves(ctl)

    # Evaluation on the worlds of suite_finetune_walls (same key, split, n and horizons).
    k_test = jax.random.fold_in(jax.random.key(0), 4)
    ref = json.loads(a.reference.read_text()) if a.reference.exists() else None
    tuned = jaxnav.strong_leaves(load_mlp(a.tuned)[0])
    entries = {
        "PPO": (ctl, True),
        "improved teacher": (jaxnav.TeacherController(target_aware=True), True),
        "MLP fine-tuned": (tuned, True),
    }
    log(f"evaluation: {len(entries)} controllers x {len(suites)} suites x {a.eval_n:,} test-split worlds")
    t2 = time.perf_counter()
    res = evaluate_suite(entries, suites=suites, n=a.eval_n, key=k_test, split="test", progress=True)
    t_eval = time.perf_counter() - t2
    same = {}
    if ref is not None and ref["rows"][0]["n"] == a.eval_n:
        for s in suites:
            for label in ("improved teacher", "MLP fine-tuned"):
                stored = decode_statuses(ref["statuses"][s][label])
                same[f"{s} / {label}"] = bool(np.array_equal(stored, res.statuses[s][label]))
        log(f"statuses equal to {a.reference.name}: {sum(same.values())} of {len(same)}")
    res.write(out.parent, stem="ppo_suite")

    compute = dict(
        ppo=dict(env_steps_per_seed=env_steps // max(a.seeds, 1), env_steps_total=env_steps, seconds=round(t_train, 1)),
    )
    ft_json = out.parent / "finetune_walls.json"
    if ft_json.exists():
        ft = json.loads(ft_json.read_text())
        compute["finetune"] = dict(env_steps=ft.get("env_steps_finetune"), seconds=ft["seconds"]["finetune"])
    table = comparison_table(res, ref, suites, compute, same)
    atomic_write(out.parent / "ppo_comparison.md", lambda f: f.write((table + "\n").encode()))
    write_json(
        out,
        {
            "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
            "env": dict(name=env.name, worlds=env.n_worlds, obstacle_slots=int(pool.max_obstacles), walls=True),
            "updates": n_updates,
            "stopped_by": stopped_by,
            "best_seed": best,
            "compute": compute,
            "seconds": dict(train=round(t_train, 1), evaluation=round(t_eval, 1)),
            "statuses_equal_reference": same,
            "rows": res.rows,
            "curve": out.with_suffix(".csv").name,
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
    )
    print(table)
    log(f"wrote {out} and its companions in {out.parent}")
    return 0


def comparison_table(res, ref, suites, compute, same) -> str:
    """Markdown: success with intervals of every controller per suite, new rows and stored rows."""
    rows = {(r["suite"], r["controller"]): r for r in (ref["rows"] if ref else [])}
    rows.update({(r["suite"], r["controller"]): r for r in res.rows})
    order = ["paper teacher", "improved teacher", "APF", "MLP imitation", "MLP imitation + walls", "MLP fine-tuned"]
    order += ["PPO"]
    lines = [
        "| suite | controller | walls | n | success % [95 % CI] | collision % | out of bounds % | timeout % |",
        "|---|---|---|--:|--:|--:|--:|--:|",
    ]
    for s in suites:
        for c in order:
            r = rows.get((s, c))
            if r is None:
                continue
            src = "" if (s, c) in {(x["suite"], x["controller"]) for x in res.rows} else " (stored)"
            lines.append(
                f"| {s} | {c}{src} | {'yes' if r['walls'] else 'no'} | {r['n']:,} | "
                f"{100 * r['success_rate']:.1f} [{100 * r['success_lo']:.1f}, {100 * r['success_hi']:.1f}] | "
                f"{100 * r['collision_rate']:.1f} | {100 * r['out_of_bounds_rate']:.1f} | "
                f"{100 * r['timeout_rate']:.1f} |"
            )
    lines += ["", "| training | environment steps | wall-clock s |", "|---|--:|--:|"]
    if "finetune" in compute:
        ft = compute["finetune"]
        lines.append(f"| MLP fine-tuned through rollouts | {ft['env_steps']:,} | {ft['seconds']:,} |")
    pp = compute["ppo"]
    lines.append(f"| PPO (per seed; all seeds together) | {pp['env_steps_per_seed']:,} | {pp['seconds']:,} |")
    if same:
        lines += ["", f"Re-run rows with statuses identical to the stored ones: {sum(same.values())} of {len(same)}."]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
