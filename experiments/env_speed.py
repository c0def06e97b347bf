"""Environment steps per second of `NavEnv` under `vmap` against `jaxnav.rollout`, in one run.

The same `--envs` default worlds (8 disks, walls seen) are simulated for `--steps`
steps three ways, each compiled once and timed as the best of `--repeats` runs:

- `NavEnv.step` (gymnax's auto-resetting step) vmapped over the environments and
  scanned over the steps, a zero turn as the action, `EnvParams` passed as an argument;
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

import jaxnav
from jaxnav.env import NavEnv
from jaxnav.runs._io import write_json

RESULTS = Path(__file__).parent / "results"


def best_of(fn, args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile and warm up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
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

    @jax.jit
    def run_step(state, key, params):
        def body(s, k):
            out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k, b), s, zeros, params)
            return out[1], out[2]

        return jax.lax.scan(body, state, jax.random.split(key, n))

    @jax.jit
    def run_step_env(state, key, params):
        def body(s, _):
            out = jax.vmap(env.step_env, in_axes=(None, 0, 0, None))(key, s, zeros, params)
            return out[1], out[2]

        return jax.lax.scan(body, state, None, n)

    results = {}
    for name, fn in (("NavEnv.step (auto-reset)", run_step), ("NavEnv.step_env (no reset)", run_step_env)):
        sec = best_of(fn, (state, jax.random.key(2), params), a.repeats)
        results[name] = dict(seconds=sec, steps_per_s=b * n / sec)
    rcfg = cfg.replace(steps=n, save_every=0)
    for name, ctl in (("rollout, StraightController", jaxnav.StraightController()),
                      ("rollout, TeacherController", jaxnav.TeacherController())):  # fmt: skip
        sec = best_of(lambda w, c: jaxnav.rollout(w, c, rcfg), (ws, ctl), a.repeats)
        results[name] = dict(seconds=sec, steps_per_s=b * n / sec)
    base = results["rollout, StraightController"]["steps_per_s"]
    for name, r in results.items():
        r["relative_to_rollout_straight"] = r["steps_per_s"] / base
        print(f"{name:32s} {r['steps_per_s'] / 1e6:7.2f} M steps/s  ({r['relative_to_rollout_straight']:.2f}x)")
    write_json(
        a.out,
        dict(
            envs=b,
            steps=n,
            repeats=a.repeats,
            obstacles=int(ws.max_obstacles),
            walls=True,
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
