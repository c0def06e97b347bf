"""Environment steps per second of `NavEnv` under `vmap` against `jaxnav.rollout`, in one run.

The same `--envs` default worlds (8 disks, walls seen) are simulated for `--steps`
steps in these ways, each compiled once and timed as the best of `--repeats` runs
(taken in turns, so that the shared machine's load changes affect all alike):

- `NavEnv.step` (the auto-resetting step, which resets only the environments whose
  episode ended) vmapped over the environments and scanned over the steps, a zero
  turn as the action, `EnvParams` passed as an argument;
- gymnax's own `Environment.step` on the same environment (the same outputs, bit for
  bit, with a reset computed for every environment at every step), the same way;
- `NavEnv.step_env` alone (no reset), the same way;
- `jaxnav.rollout` with `StraightController` (zero turn) and with `TeacherController`,
  no trajectory kept (`save_every = 0`).

Writes `experiments/results/env_speed.json`. Run: `nice -n 10 python experiments/env_speed.py`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from gymnax.environments.environment import Environment

import jaxnav
from jaxnav.env import NavEnv
from jaxnav.runs._io import write_json

RESULTS = Path(__file__).parent / "results"


def best_of(cases: dict, repeats: int) -> dict:
    """Best wall-clock seconds of each `name: (fn, args)`, the repeats taken in turns.

    Each function is compiled and run once first; then every repeat times each function
    once, so that a change of the machine's load affects all of them alike.
    """
    for fn, args in cases.values():
        jax.block_until_ready(fn(*args))  # compile and warm up
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(repeats):
        for name, (fn, args) in cases.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", type=int, default=4096)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=Path, default=RESULTS / "env_speed.json")
    a = p.parse_args(argv)
    b, n = a.envs, a.steps
    cfg = jaxnav.SimConfig(walls=True)
    ws = jaxnav.sample_workspaces(jax.random.key(0), b)
    env = NavEnv(ws, cfg)
    params = env.default_params
    keys = jax.random.split(jax.random.key(1), b)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    zeros = jnp.zeros((b, 1))

    def scan_step(step):
        @jax.jit
        def run(state, key, params):
            def body(s, k):
                out = jax.vmap(step, in_axes=(0, 0, 0, None))(jax.random.split(k, b), s, zeros, params)
                return out[1], out[2]

            return jax.lax.scan(body, state, jax.random.split(key, n))

        return run

    run_step = scan_step(env.step)
    run_gymnax_step = scan_step(lambda k, s, act, p: Environment.step(env, k, s, act, p))

    @jax.jit
    def run_step_env(state, key, params):
        def body(s, _):
            out = jax.vmap(env.step_env, in_axes=(None, 0, 0, None))(key, s, zeros, params)
            return out[1], out[2]

        return jax.lax.scan(body, state, None, n)

    @jax.jit
    def count_ended(state, key, params):
        def body(s, k):
            out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k, b), s, zeros, params)
            return out[1], out[3] | out[4]

        return jnp.sum(jax.lax.scan(body, state, jax.random.split(key, n))[1])

    ended = count_ended(state, jax.random.key(2), params)
    rcfg = cfg.replace(steps=n, save_every=0)
    args = (state, jax.random.key(2), params)
    cases = {
        "NavEnv.step (auto-reset)": (run_step, args),
        "gymnax Environment.step (reset everywhere)": (run_gymnax_step, args),
        "NavEnv.step_env (no reset)": (run_step_env, args),
        "rollout, StraightController": (lambda w, c: jaxnav.rollout(w, c, rcfg), (ws, jaxnav.StraightController())),
        "rollout, TeacherController": (lambda w, c: jaxnav.rollout(w, c, rcfg), (ws, jaxnav.TeacherController())),
    }
    results = {name: dict(seconds=sec, steps_per_s=b * n / sec) for name, sec in best_of(cases, a.repeats).items()}
    base = results["rollout, StraightController"]["steps_per_s"]
    no_reset = results["NavEnv.step_env (no reset)"]["steps_per_s"]
    for name, r in results.items():
        r["relative_to_rollout_straight"] = r["steps_per_s"] / base
        r["relative_to_step_env"] = r["steps_per_s"] / no_reset
        print(
            f"{name:44s} {r['steps_per_s'] / 1e6:7.2f} M steps/s  ({r['relative_to_rollout_straight']:.2f}x rollout, "
            f"{r['relative_to_step_env']:.2f}x step_env)"
        )
    print(f"episodes ended (and reset) in the auto-reset run: {int(ended):,} of {b * n:,} steps")
    write_json(
        a.out,
        dict(
            envs=b,
            steps=n,
            repeats=a.repeats,
            obstacles=int(ws.max_obstacles),
            walls=True,
            episodes_reset=int(ended),
            results=results,
            jax=jax.__version__,
            devices=[str(d) for d in jax.devices()],
            note="best of repeats on a shared 2-core CPU",
        ),
    )
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
