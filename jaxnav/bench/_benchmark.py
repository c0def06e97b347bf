"""Throughput benchmark of the simulator against a vectorised NumPy implementation.

`run_benchmark()` measures robot-steps per second (episodes x RK4 steps per
second of wall time) of the jitted rollout for the teacher, the potential field,
the MLP controller (if `jaxnav.learn` is importable) and the RP arm, and of a
plain NumPy implementation of the same RK4 teacher step (`numpy_teacher_run`:
vectorised over the batch and the obstacles, float32, no Python loop over
workspaces), on the same workspaces in the same process. Variants are run in
alternating order, repeat after repeat, so that a noisy machine affects all of
them alike; every ratio is computed per repeat and reported as median, min and
max. Compilation is timed separately (`lower` + `compile`) and never counted in
run time. It also measures how the rate scales with the batch size, the
obstacle count and the number of steps, and the time and memory of
reverse-mode gradients through long rollouts with and without
rematerialisation. Results go to a JSON file and a PNG plot, both written
atomically.

`main(preset, ...)` runs it and prints the table: the body of `jaxnav benchmark`
(and of `python experiments/benchmark.py`), whose options are parsed in `jaxnav.cli`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import platform
import resource
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from jaxnav._files import save_figure

# NumPy implementation ----------------------------------------------------------------


def numpy_teacher_run(ws, cfg, steps: int, eps_max: float = math.pi / 2, dtype=np.float32) -> dict:
    """The teacher rollout as a user would write it in NumPy (the benchmark's baseline).

    Vectorised over the batch and the obstacles: `[B]` and `[B, K]` arrays, one
    `argmin` over obstacles, `np.sin`/`np.cos` for the turn, RK4 with the last
    derivative reused as the first stage (four field evaluations per step), and
    per step the same status checks, freezing and metrics as `jaxnav.rollout`
    (reached, collided, out of bounds, non-finite; entry time, path length,
    minimum clearance, largest turn, largest rise of `L`).

    Args:
        ws: a `Workspace` (or its six arrays), batch first.
        cfg: a `SimConfig` (dt, v0, d_max, robot_radius, target_radius).
        steps: RK4 steps to run (every episode runs all of them, frozen once ended).
        eps_max: the teacher's largest turn.
        dtype: float dtype of the computation.

    Returns:
        A dict of `[B]` NumPy arrays: status, time, path_length, min_clearance,
        final_distance, max_abs_eps, max_lyapunov_rise, positions (`[B, 2]`, final).
    """
    start, target, centers, radii, mask, size = (np.asarray(a) for a in ws)
    f = np.dtype(dtype).type
    dt, v0, d_max = f(cfg.dt), f(abs(cfg.v0)), f(cfg.d_max)
    rt, rT, em = f(cfg.robot_radius), f(cfg.target_radius), f(eps_max)
    cx = np.ascontiguousarray(centers[..., 0], dtype)
    cy = np.ascontiguousarray(centers[..., 1], dtype)
    inflated = (radii + rt).astype(dtype)
    mask = mask.astype(bool)
    tx, ty = target[:, 0].astype(dtype), target[:, 1].astype(dtype)
    width, height = size[:, 0].astype(dtype), size[:, 1].astype(dtype)
    b = start.shape[0]
    rows = np.arange(b)
    d0 = np.sqrt((tx - start[:, 0]) ** 2 + (ty - start[:, 1]) ** 2).astype(dtype)
    speed = v0 / (d0 * d0)

    def field(x, y):
        dx, dy = tx - x, ty - y
        d = np.sqrt(dx * dx + dy * dy)
        ux, uy = dx / d, dy / d
        ox, oy = cx - x[:, None], cy - y[:, None]
        dist = np.sqrt(ox * ox + oy * oy)
        clear = np.where(mask, dist - inflated, np.inf)
        k = np.argmin(clear, axis=1)
        R = clear[rows, k]
        wk = dist[rows, k]
        wx, wy = ox[rows, k] / wk, oy[rows, k] / wk
        cos_d = ux * wx + uy * wy
        sin_d = uy * wx - ux * wy
        turn = (R < d_max) & (cos_d > 0)
        eps = np.where(turn, np.where(sin_d >= 0, cos_d, -cos_d), f(0)) * em
        v = speed * d * d
        c, s = np.cos(eps), np.sin(eps)
        return v * (ux * c - uy * s), v * (uy * c + ux * s), d, R, eps

    x, y = start[:, 0].astype(dtype), start[:, 1].astype(dtype)
    kx, ky, d, R, eps = field(x, y)
    status = np.full(b, 4, np.int32)  # TIMEOUT: running
    t_end = np.zeros(b, dtype)
    path = np.zeros(b, dtype)
    min_clear = R.copy()
    max_eps = np.abs(eps)
    max_rise = np.full(b, -np.inf, dtype)
    h = dt / f(2)
    for i in range(steps):
        k2x, k2y, *_ = field(x + h * kx, y + h * ky)
        k3x, k3y, *_ = field(x + h * k2x, y + h * k2y)
        k4x, k4y, *_ = field(x + dt * k3x, y + dt * k3y)
        x1 = x + dt / f(6) * (kx + f(2) * k2x + f(2) * k3x + k4x)
        y1 = y + dt / f(6) * (ky + f(2) * k2y + f(2) * k3y + k4y)
        k1x, k1y, d1, R1, eps1 = field(x1, y1)
        running = status == 4
        new = np.where(d1 <= rT, 0, 4)
        oob = (x1 - rt < 0) | (y1 - rt < 0) | (x1 + rt > width) | (y1 + rt > height)
        new = np.where(oob, 2, new)
        new = np.where(R1 < 0, 1, new)
        finite = np.isfinite(x1) & np.isfinite(y1) & np.isfinite(k1x) & np.isfinite(k1y) & np.isfinite(R1)
        new = np.where(finite, new, 5)
        adv = running & finite
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(new == 0, (d - rT) / (d - d1), f(1))
        frac = np.clip(np.where(np.isfinite(frac), frac, f(1)), 0, 1).astype(dtype)
        seg = np.sqrt((x1 - x) ** 2 + (y1 - y) ** 2)
        rise = (d1 / d0) ** 4 - (d / d0) ** 4
        t_end = np.where(running & (new != 4), f(i) * dt + frac * dt, t_end)
        path = np.where(adv, path + frac * seg, path)
        min_clear = np.where(adv, np.minimum(min_clear, R1), min_clear)
        max_eps = np.where(running, np.maximum(max_eps, np.abs(eps)), max_eps)
        max_rise = np.where(adv, np.maximum(max_rise, rise), max_rise)
        status = np.where(running, new, status).astype(np.int32)
        x, y = np.where(adv, x1, x), np.where(adv, y1, y)
        kx, ky = np.where(adv, k1x, kx), np.where(adv, k1y, ky)
        d, eps = np.where(adv, d1, d), np.where(adv, eps1, eps)
    t_end = np.where(status == 4, f(steps) * dt, t_end)
    return dict(
        status=status,
        time=t_end,
        path_length=path,
        min_clearance=min_clear,
        final_distance=d,
        max_abs_eps=max_eps,
        max_lyapunov_rise=max_rise,
        positions=np.stack([x, y], -1),
    )


# Timing helpers ----------------------------------------------------------------------


def _block(x):
    import jax

    return jax.block_until_ready(x)


def _cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _alternate(fns: dict, repeats: int) -> dict:
    """Runs every callable once per repeat, in alternating order; wall and CPU seconds."""
    names = list(fns)
    out = {n: dict(wall=[], cpu=[]) for n in names}
    for r in range(repeats):
        for n in names if r % 2 == 0 else names[::-1]:
            c0, t0 = _cpu_seconds(), time.perf_counter()
            _block(fns[n]())
            out[n]["wall"].append(time.perf_counter() - t0)
            out[n]["cpu"].append(_cpu_seconds() - c0)
    return out


def _stats(values) -> dict:
    v = np.asarray(values, float)
    return dict(
        median=float(np.median(v)),
        min=float(v.min()),
        max=float(v.max()),
        q25=float(np.percentile(v, 25)),
        q75=float(np.percentile(v, 75)),
    )


def _summarise(times: dict, work: dict, reference: str | None) -> dict:
    """Robot-steps/s per variant and, per repeat, the ratio to the reference."""
    res = {}
    for n, t in times.items():
        rate = [work[n] / w for w in t["wall"]]
        entry = dict(
            robot_steps=work[n],
            wall_s=_stats(t["wall"]),
            cpu_s=_stats(t["cpu"]),
            steps_per_s=_stats(rate),
            ns_per_robot_step=_stats([1e9 / r for r in rate]),
        )
        if reference is not None and n != reference:
            ref = [work[reference] / w for w in times[reference]["wall"]]
            entry["ratio_vs_" + reference] = _stats([a / b for a, b in zip(rate, ref)])
        res[n] = entry
    return res


# JAX variants ------------------------------------------------------------------------


def _mlp_controller(encoding: str, width: int = 10, seed: int = 0):
    """A randomly initialised MLP controller, or None if `jaxnav.learn` is not available."""
    try:
        import jax

        from jaxnav.learn._mlp import MLPController
        from jaxnav.learn._nn import init_mlp, make_net
    except ImportError:
        return None
    from jaxnav.learn._mlp import FEATURE_NAMES

    n_in = len(FEATURE_NAMES[encoding])
    k1, k2 = jax.random.split(jax.random.key(seed))
    return MLPController(
        ann1=make_net(init_mlp(k1, (n_in, width, 1))), ann2=make_net(init_mlp(k2, (n_in, width, 1))), encoding=encoding
    )


def _compiled(fun, *args, **static):
    """`(callable, trace_and_lower_s, compile_s)` of a jitted function."""
    t0 = time.perf_counter()
    lowered = fun.lower(*args, **static)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return (lambda: compiled(*args)), t1 - t0, t2 - t1


def _rollout_fn(ws, controller, cfg, robot=None, options=None):
    """The kernel `jaxnav.rollout` runs on these concrete arguments (default options unless given)."""
    from jaxnav.sim._integrate import rollout_kernel
    from jaxnav.sim._options import check_options
    from jaxnav.sim._robots import check_robot

    options = check_options(options)
    opts = options.for_call(ws.batch_size, nested=False)
    return _compiled(rollout_kernel(options), ws, controller, cfg, check_robot(robot), options=opts)


def _evaluate_kernel_fn(ws, controller, cfg, robot=None):
    """The kernel `jaxnav.evaluate` runs on one chunk of these workspaces (queued lanes, default options)."""
    from jaxnav.runs._evaluate import chunk_slots, evaluation_kernel, queue_horizon
    from jaxnav.sim._integrate import batch_devices
    from jaxnav.sim._options import DEFAULT_OPTIONS
    from jaxnav.sim._robots import check_robot

    opts = DEFAULT_OPTIONS.for_call(ws.batch_size, nested=False)
    kernel = evaluation_kernel(DEFAULT_OPTIONS)
    slots = chunk_slots(np.asarray(ws.start), np.asarray(ws.target), cfg, ws.batch_size // len(batch_devices()))
    kcfg, steps = queue_horizon(cfg)
    return _compiled(kernel, tuple(ws), controller, kcfg, check_robot(robot), steps, slots=slots, options=opts)


def _workspaces(n: int, k: int, seed: int = 0, robot=None):
    import jax

    from jaxnav.sim._workspace import WorkspaceConfig, sample_workspaces

    dense = k > 12
    wc = WorkspaceConfig(
        n_obstacles=(k, k),
        radius_range=(0.4, 1.2) if dense else (1.0, 2.5),
        obstacle_gap=0.2 if dense else 0.5,
        candidates=64 if dense else 32,
    )
    return sample_workspaces(jax.random.key(seed), n, wc, robot=robot)


# Sections ----------------------------------------------------------------------------


def _one_device(ws, controller, cfg):
    """The top-level rollout with the batch split over the local devices switched off."""
    from jaxnav.sim._options import KernelOptions

    return _rollout_fn(ws, controller, cfg, options=KernelOptions(devices=1))


def _main_table(batch, k, steps, np_steps, repeats, log) -> dict:
    import jax

    from jaxnav.runs._evaluate import evaluate_arrays
    from jaxnav.sim._config import SimConfig
    from jaxnav.sim._controllers import APFController, TeacherController
    from jaxnav.sim._robots import RPArm

    cfg = SimConfig(steps=steps, save_every=0)
    ws = _workspaces(batch, k)
    arm = RPArm()
    ws_arm = _workspaces(batch, k, seed=1, robot=arm)
    ws_np = [np.asarray(a) for a in ws]
    fns, compile_s, work = {}, {}, {}
    fns["numpy_teacher"] = lambda: numpy_teacher_run(ws_np, cfg, np_steps)
    work["numpy_teacher"] = batch * np_steps
    variants = [
        ("teacher_rollout", lambda: _rollout_fn(ws, TeacherController(), cfg)),
        ("teacher_evaluate_kernel", lambda: _evaluate_kernel_fn(ws, TeacherController(), cfg)),
        # The improved rules: the walls seen as obstacles and no turn for an obstacle beyond the target.
        (
            "teacher_aware_walls_rollout",
            lambda: _rollout_fn(ws, TeacherController(target_aware=True), cfg.replace(walls=True)),
        ),
        ("apf_rollout", lambda: _rollout_fn(ws, APFController(), cfg)),
        ("arm_teacher_rollout", lambda: _rollout_fn(ws_arm, TeacherController(), cfg, arm)),
    ]
    for enc in ("paper", "relative"):
        ctl = _mlp_controller(enc)
        if ctl is not None:
            variants.append((f"mlp10_{enc}_rollout", lambda ctl=ctl: _rollout_fn(ws, ctl, cfg)))
            if enc == "relative":  # the plain network formulas (`fast=False`): what the fast path brings
                plain = ctl.replace(fast=False)
                variants.append(("mlp10_relative_plain_rollout", lambda c=plain: _rollout_fn(ws, c, cfg)))
    aware = _mlp_controller("aware")
    if aware is not None:  # the fine-tuning study's encoding, with the walls it is tuned with
        variants.append(("mlp10_aware_walls_rollout", lambda: _rollout_fn(ws, aware, cfg.replace(walls=True))))
    if len(jax.local_devices()) > 1:  # what the batch split over the devices brings
        variants.append(("teacher_rollout_one_device", lambda: _one_device(ws, TeacherController(), cfg)))
    for name, make in variants:
        fn, lower_s, comp_s = make()
        _block(fn())  # first run (allocations, page faults) outside the timing
        fns[name], work[name] = fn, batch * steps
        compile_s[name] = dict(trace_lower_s=lower_s, compile_s=comp_s)
        log(f"  compiled {name}: trace+lower {lower_s:.1f} s, compile {comp_s:.1f} s")
    # evaluate() as shipped (host-side validation, chunking, transfers included).
    fns["teacher_evaluate"] = lambda: evaluate_arrays(ws, TeacherController(), cfg, chunk_size=batch)
    work["teacher_evaluate"] = batch * steps
    t0 = time.perf_counter()
    fns["teacher_evaluate"]()
    compile_s["teacher_evaluate"] = dict(first_call_s=time.perf_counter() - t0)
    times = _alternate(fns, repeats)
    table = _summarise(times, work, "numpy_teacher")
    for name, c in compile_s.items():
        table[name]["compile"] = c
    # What the improved rules cost, per alternating repeat against the same-shaped plain variant.
    for name, plain in (("teacher_aware_walls_rollout", "teacher_rollout"), ("mlp10_aware_walls_rollout", None)):
        if name in times and (plain or "mlp10_relative_rollout") in times:
            ref = plain or "mlp10_relative_rollout"
            table[name]["speed_vs_" + ref] = _stats([b / a for a, b in zip(times[name]["wall"], times[ref]["wall"])])
    # Same workspaces, same step: the NumPy and JAX teachers agree on the statuses.
    jax_status = np.asarray(fns["teacher_rollout"]()["status"])
    np_out = numpy_teacher_run(ws_np, cfg.replace(steps=steps), steps)
    table["numpy_teacher"]["status_agreement_with_jax"] = float(np.mean(np_out["status"] == jax_status))
    return table


def _public_table(batch, steps, np_steps, repeats, counts, log) -> list:
    """The public `jaxnav.rollout` and `jaxnav.evaluate` as a user calls them, against NumPy.

    One row per obstacle count: every controller through both entry points (host-side
    checks, chunking and transfers included; the first call, which compiles, is timed
    apart), alternating with `numpy_teacher_run` on the same workspaces.
    """
    import jaxnav
    from jaxnav.sim._config import SimConfig
    from jaxnav.sim._controllers import APFController, TeacherController

    cfg = SimConfig(steps=steps, save_every=0)
    controllers = {"teacher": TeacherController(), "apf": APFController()}
    mlp = _mlp_controller("relative")
    if mlp is not None:
        controllers["mlp10"] = mlp
    rows = []
    for k in counts:
        ws = _workspaces(batch, k)
        ws_np = [np.asarray(a) for a in ws]
        fns = {"numpy_teacher": lambda ws_np=ws_np: numpy_teacher_run(ws_np, cfg, np_steps)}
        work = {"numpy_teacher": batch * np_steps}
        first = {}
        for name, ctl in controllers.items():
            for entry, call in (("rollout", jaxnav.rollout), ("evaluate", jaxnav.evaluate_arrays)):
                fn = partial(call, ws, ctl, cfg)
                t0 = time.perf_counter()
                _block(fn())
                first[f"{name}_{entry}"] = time.perf_counter() - t0
                fns[f"{name}_{entry}"], work[f"{name}_{entry}"] = fn, batch * steps
        res = _summarise(_alternate(fns, repeats), work, "numpy_teacher")
        for name, sec in first.items():
            res[name]["first_call_s"] = sec
        rows.append(dict(obstacles=k, batch=batch, steps=steps, **res))
        log(
            f"  K={k}: "
            + ", ".join(f"{n} x{res[n]['ratio_vs_numpy_teacher']['median']:.1f}" for n in fns if n != "numpy_teacher")
        )
    return rows


def _monte_carlo(counts, repeats, log) -> list:
    """Episodes per second of `jaxnav.evaluate` on the default sampler, run to the episodes' ends.

    Queued in refilled lanes, longest first (the default), against the chunked driver
    in the given order (`length_aware=False`), alternating on the same workspaces.
    """
    import jax

    import jaxnav
    from jaxnav.sim._config import SimConfig, horizon_steps
    from jaxnav.sim._controllers import APFController, TeacherController

    rows = []
    for n in counts:
        ws = jaxnav.sample_workspaces(jax.random.key(0), n, jaxnav.WorkspaceConfig())
        cfg = SimConfig()
        cfg = cfg.replace(steps=horizon_steps(ws, cfg, 2.0, multiple=64), save_every=0)
        row = dict(episodes=n, steps=cfg.steps)
        for name, ctl in (("teacher", TeacherController()), ("apf", APFController())):
            fns = {
                f"{name}_queued": partial(jaxnav.evaluate_arrays, ws, ctl, cfg),
                f"{name}_chunked_given_order": partial(
                    jaxnav.evaluate_arrays, ws, ctl, cfg, chunk_size=8192, length_aware=False
                ),
            }
            for fn in fns.values():
                fn()  # compilation outside the timing
            times = _alternate(fns, repeats)
            for label, t in times.items():
                row[label] = dict(wall_s=_stats(t["wall"]), episodes_per_s=_stats([n / w for w in t["wall"]]))
            a, b = times[f"{name}_queued"]["wall"], times[f"{name}_chunked_given_order"]["wall"]
            row[f"{name}_speedup"] = _stats([y / x for x, y in zip(a, b)])
            log(
                f"  {name}, N={n:,}: {row[f'{name}_queued']['episodes_per_s']['median']:,.0f} episodes/s queued, "
                f"{row[f'{name}_chunked_given_order']['episodes_per_s']['median']:,.0f} chunked "
                f"(x{row[f'{name}_speedup']['median']:.2f})"
            )
        rows.append(row)
    return rows


def _scaling(kind, values, batch, k, steps, np_steps, repeats, log) -> list:
    from jaxnav.sim._config import SimConfig
    from jaxnav.sim._controllers import TeacherController

    rows = []
    for v in values:
        b, kk, s = batch, k, steps
        if kind == "batch":
            b = v
        elif kind == "obstacles":
            kk = v
        else:
            s = v
        cfg = SimConfig(steps=s, save_every=0)
        ws = _workspaces(b, kk)
        fn, lower_s, comp_s = _rollout_fn(ws, TeacherController(), cfg)
        _block(fn())
        fns = {"jax": fn}
        work = {"jax": b * s}
        if kind != "steps":
            ws_np = [np.asarray(a) for a in ws]
            fns["numpy"] = lambda ws_np=ws_np, cfg=cfg: numpy_teacher_run(ws_np, cfg, np_steps)
            work["numpy"] = b * np_steps
        res = _summarise(_alternate(fns, repeats), work, "numpy" if "numpy" in fns else None)
        row = dict(batch=b, obstacles=kk, steps=s, compile_s=comp_s, trace_lower_s=lower_s, **res)
        rows.append(row)
        ratio = res["jax"].get("ratio_vs_numpy")  # none for the step counts: NumPy's rate does not depend on them
        log(
            f"  {kind}={v}: {res['jax']['steps_per_s']['median'] / 1e6:.2f} M robot-steps/s"
            + (f" (x{ratio['median']:.1f} NumPy)" if ratio else "")
            + f", compile {comp_s:.1f} s"
        )
    return rows


def _gradients(batch, steps, repeats, log) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxnav.sim._config import SimConfig
    from jaxnav.sim._controllers import TeacherController
    from jaxnav.sim._integrate import COMPILER_OPTIONS, simulate
    from jaxnav.sim._options import DEFAULT_OPTIONS

    cfg = SimConfig(steps=steps, save_every=0)
    ws = tuple(_workspaces(batch, 8))
    ctl = TeacherController()

    def loss(v0, ws, remat):
        # As `rollout` inside a user's `grad`: a nested call, one step per loop iteration.
        opts = DEFAULT_OPTIONS.for_call(batch, nested=True)
        out = simulate(ws, ctl, cfg.replace(v0=v0), None, trajectory=True, remat=remat, options=opts)
        return jnp.mean(out["final_distance"]) + 0.01 * jnp.mean(out["path_length"])

    res = {}
    fwd = jax.jit(lambda v0, ws: loss(v0, ws, False), compiler_options=COMPILER_OPTIONS)
    fns = {}
    fn, _, comp = _compiled(fwd, jnp.float32(3.0), ws)
    fns["forward"] = fn
    res["forward"] = dict(compile_s=comp)
    for label, remat in (("grad_no_remat", False), ("grad_remat_sqrt_blocks", True), ("grad_remat_every_step", 1)):
        g = jax.jit(jax.grad(lambda v0, ws, remat=remat: loss(v0, ws, remat)), compiler_options=COMPILER_OPTIONS)
        lowered = g.lower(jnp.float32(3.0), ws)
        t0 = time.perf_counter()
        compiled = lowered.compile()
        comp = time.perf_counter() - t0
        mem = compiled.memory_analysis()
        temp = None if mem is None else int(getattr(mem, "temp_size_in_bytes", 0))
        rss0 = _rss_bytes()
        grad = compiled(jnp.float32(3.0), ws)
        _block(grad)
        fns[label] = lambda compiled=compiled: compiled(jnp.float32(3.0), ws)
        res[label] = dict(
            compile_s=comp, temp_bytes=temp, peak_rss_growth_bytes=max(0, _rss_bytes() - rss0), value=float(grad)
        )
        log(f"  {label}: compile {comp:.1f} s, XLA temp buffers {temp / 2**20 if temp else float('nan'):.0f} MiB")
    _block(fns["forward"]())
    times = _alternate(fns, repeats)
    for n, t in times.items():
        res[n]["wall_s"] = _stats(t["wall"])
    fwd_t = times["forward"]["wall"]
    for n in fns:
        if n != "forward":
            res[n]["ratio_to_forward"] = _stats([a / b for a, b in zip(times[n]["wall"], fwd_t)])
    res["batch"], res["steps"] = batch, steps
    return res


def _rss_bytes() -> int:
    """Peak resident set size of this process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r) * (1 if sys.platform == "darwin" else 1024)


def _ablations(batch, k, steps, repeats, log) -> dict:
    """The teacher rollout with one optimisation switched off at a time (`KernelOptions` fields)."""
    from jaxnav.sim._config import SimConfig
    from jaxnav.sim._controllers import TeacherController
    from jaxnav.sim._options import KernelOptions

    cfg = SimConfig(steps=steps, save_every=0)
    ws = _workspaces(batch, k)
    cases = [
        ("all_on", KernelOptions()),
        ("store_by_division", KernelOptions(store="divide")),
        ("no_store", KernelOptions(store="none")),
        ("no_complex_packing", KernelOptions(pack=False)),
        ("no_scalarized_controller", KernelOptions(scalarize=False)),
        ("vector_width_256", KernelOptions(vector_width=None)),
    ]
    fns = {}
    for name, options in cases:
        fn, _, comp = _rollout_fn(ws, TeacherController(), cfg, options=options)
        _block(fn())
        fns[name] = fn
        log(f"  compiled ablation {name} ({comp:.1f} s)")
    work = {n: batch * steps for n in fns}
    res = _summarise(_alternate(fns, repeats), work, "all_on")
    for n in res:
        if n != "all_on":
            r = res[n].pop("ratio_vs_all_on")
            res[n]["speedup_of_the_optimisation"] = dict((key, 1.0 / v if v else float("nan")) for key, v in r.items())
    return res


# Entry points ------------------------------------------------------------------------

PRESETS = {
    "quick": dict(
        batch=16384,
        obstacles=8,
        steps=200,
        numpy_steps=25,
        repeats=3,
        batch_sizes=(1024, 16384, 65536),
        obstacle_counts=(1, 8, 32),
        step_counts=(100, 400),
        grad_batch=1024,
        grad_steps=1000,
        grad_repeats=5,  # about 1.3 s each; single repeats of the remat ratio ranged 2.1x-6.1x between runs
        ablations=False,
        public_obstacles=(8, 32),
        monte_carlo_n=(10_000,),
    ),
    "full": dict(
        batch=16384,
        obstacles=8,
        steps=500,
        numpy_steps=60,
        repeats=7,
        batch_sizes=(1024, 4096, 16384, 65536),
        obstacle_counts=(1, 2, 4, 8, 16, 32),
        step_counts=(100, 300, 1000),
        grad_batch=1024,
        grad_steps=1000,
        grad_repeats=3,
        ablations=True,
        public_obstacles=(8, 32),
        monte_carlo_n=(10_000, 100_000),
    ),
}


def run_benchmark(
    preset: str = "quick",
    out: str | os.PathLike | None = None,
    plot: str | os.PathLike | None = None,
    log=None,
    **overrides,
) -> dict:
    """Runs the benchmark and returns its results (a JSON-ready dict).

    Args:
        preset: "quick" (about two minutes on the 2-core CPU) or "full".
        out: JSON file to write (atomically), or None.
        plot: PNG file to write (atomically), or None.
        log: `print`-like callable for progress, default stderr.
        **overrides: any preset field (batch, obstacles, steps, numpy_steps,
            repeats, batch_sizes, obstacle_counts, step_counts, grad_batch,
            grad_steps, grad_repeats, ablations, public_obstacles, monte_carlo_n).

    Returns:
        A dict with `meta`, `main` (per variant: robot-steps/s, ns per robot-step,
        ratio to NumPy, compile times), `public` (the public `rollout` and
        `evaluate` per controller and obstacle count, against NumPy),
        `monte_carlo` (episodes/s of `evaluate` to the episodes' ends), `scaling` (batch, obstacles, steps),
        `gradients` and, for the full preset, `ablations`.
    """
    import jax

    if preset not in PRESETS:
        raise ValueError(f"preset: expected one of {sorted(PRESETS)}, got {preset!r}")
    p = dict(PRESETS[preset])
    unknown = set(overrides) - set(p)
    if unknown:
        raise ValueError(f"unknown benchmark settings: {sorted(unknown)}")
    p.update(overrides)
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    t_start = time.perf_counter()
    from jaxnav._fast import fastmath as fastmath
    from jaxnav.sim._options import DEFAULT_OPTIONS

    meta = dict(
        preset=preset,
        settings={k: list(v) if isinstance(v, tuple) else v for k, v in p.items()},
        jax=jax.__version__,
        numpy=np.__version__,
        python=platform.python_version(),
        machine=platform.machine(),
        processor=_cpu_name(),
        cpu_count=os.cpu_count(),
        backend=jax.default_backend(),
        devices=[str(d) for d in jax.local_devices()],
        batch_split_over_devices=len(jax.local_devices()) > 1,
        dtype=str(jax.numpy.zeros(()).dtype),
        kernel_options=dataclasses.asdict(DEFAULT_OPTIONS),
        compiler_options=DEFAULT_OPTIONS.compiler_options(),
        fastmath_error_bounds=fastmath.max_error_table(),
        load_average=list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        note=(
            "robot-steps/s = episodes x RK4 steps / wall seconds; NumPy runs `numpy_steps` steps of the same "
            "batch (its rate does not depend on the horizon); ratios are per alternating repeat."
        ),
    )
    res = dict(meta=meta)
    log(f"main table: B={p['batch']}, K={p['obstacles']}, {p['steps']} steps ({p['numpy_steps']} for NumPy)")
    res["main"] = _main_table(p["batch"], p["obstacles"], p["steps"], p["numpy_steps"], p["repeats"], log)
    log(f"public entry points: B={p['batch']}, {p['steps']} steps, K in {list(p['public_obstacles'])}")
    res["public"] = _public_table(p["batch"], p["steps"], p["numpy_steps"], p["repeats"], p["public_obstacles"], log)
    log(f"Monte Carlo to the episodes' ends, default sampler, N in {list(p['monte_carlo_n'])}")
    res["monte_carlo"] = _monte_carlo(p["monte_carlo_n"], max(1, p["repeats"] // 2), log)
    scaling = {}
    for kind, values, label in (
        ("batch", p["batch_sizes"], "the batch size"),
        ("obstacles", p["obstacle_counts"], "the obstacle count"),
        ("steps", p["step_counts"], "the number of steps"),
    ):
        log(f"scaling with {label}")
        args = (p["batch"], p["obstacles"], p["steps"], p["numpy_steps"], max(1, p["repeats"] // 2), log)
        scaling[kind] = _scaling(kind, values, *args)
    res["scaling"] = scaling
    log(f"gradients: B={p['grad_batch']}, {p['grad_steps']} steps")
    res["gradients"] = _gradients(p["grad_batch"], p["grad_steps"], p["grad_repeats"], log)
    if p["ablations"]:
        log("ablations")
        res["ablations"] = _ablations(p["batch"], p["obstacles"], p["steps"], p["repeats"], log)
    meta["total_s"] = time.perf_counter() - t_start
    if out is not None:
        from jaxnav.runs._io import write_json

        write_json(out, res)
    if plot is not None:
        plot_results(res, plot)
    return res


def _cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor()


def table(res: dict) -> str:
    """A plain-text table of the main results."""
    rows = [f"{'variant':<30}{'M robot-steps/s':>16}{'ns/step':>9}{'x NumPy (median [min, max])':>32}{'compile s':>11}"]
    for name, e in res["main"].items():
        if not isinstance(e, dict) or "steps_per_s" not in e:
            continue
        r = e.get("ratio_vs_numpy_teacher")
        ratio = f"{r['median']:.1f} [{r['min']:.1f}, {r['max']:.1f}]" if r else "1"
        comp = e.get("compile", {}).get("compile_s")
        comp = f"{comp:.1f}" if comp is not None else "-"
        rows.append(
            f"{name:<30}{e['steps_per_s']['median'] / 1e6:>16.2f}{e['ns_per_robot_step']['median']:>9.1f}"
            f"{ratio:>32}{comp:>11}"
        )
    for row in res.get("public", []):
        rows.append("")
        rows.append(f"public entry points, K={row['obstacles']}, B={row['batch']}, {row['steps']} steps:")
        rows.append(f"  {'path':<22}{'M robot-steps/s':>16}{'x NumPy (median [min, max])':>32}{'first call s':>14}")
        for name, e in row.items():
            if not isinstance(e, dict) or "ratio_vs_numpy_teacher" not in e:
                continue
            r = e["ratio_vs_numpy_teacher"]
            ratio = f"{r['median']:.1f} [{r['min']:.1f}, {r['max']:.1f}]"
            rows.append(f"  {name:<22}{e['steps_per_s']['median'] / 1e6:>16.2f}{ratio:>32}{e['first_call_s']:>14.1f}")
    for row in res.get("monte_carlo", []):
        rows.append("")
        rows.append(f"Monte Carlo, default sampler, N={row['episodes']:,}, horizon {row['steps']} steps, episodes/s:")
        for name in ("teacher", "apf"):
            q, c = row[f"{name}_queued"]["episodes_per_s"], row[f"{name}_chunked_given_order"]["episodes_per_s"]
            sp = row[f"{name}_speedup"]
            rows.append(
                f"  {name:<8} queued {q['median']:>9,.0f}   chunked in the given order {c['median']:>9,.0f}"
                f"   x{sp['median']:.2f} [{sp['min']:.2f}, {sp['max']:.2f}]"
            )
    g = res.get("gradients")
    if g:
        rows.append("")
        rows.append(f"gradients, B={g['batch']}, {g['steps']} steps: forward {g['forward']['wall_s']['median']:.2f} s")
        for n in ("grad_no_remat", "grad_remat_sqrt_blocks", "grad_remat_every_step"):
            if n in g:
                t = g[n]
                mem = t["temp_bytes"] / 2**20 if t.get("temp_bytes") else float("nan")
                rows.append(
                    f"  {n:<24} {t['wall_s']['median']:.2f} s = x{t['ratio_to_forward']['median']:.2f} forward,"
                    f" XLA temp {mem:.0f} MiB"
                )
    return "\n".join(rows)


def plot_results(res: dict, path) -> Path:
    """Writes `jaxnav.viz.benchmark_figure(res)` as a PNG, atomically, at 110 dpi."""
    from jaxnav.viz._bench import benchmark_figure  # matplotlib loads on first use only

    return save_figure(benchmark_figure(res), path, dpi=110)


# The most XLA CPU devices --cpu-devices asks for: more than any CPU has cores, and
# each device is a thread pool of its own.
MAX_CPU_DEVICES = 1024


def main(
    preset: str = "quick",
    *,
    out: str | os.PathLike | None = "benchmark.json",
    plot: str | os.PathLike | None = "benchmark.png",
    cpu_devices: int | None = None,
    **overrides,
) -> int:
    """Runs the benchmark and prints its table: the body of `jaxnav benchmark`.

    Args:
        preset: "quick" or "full".
        out: JSON result file, or None.
        plot: PNG plot, or None.
        cpu_devices: XLA CPU devices to split the batch over (`set_cpu_devices`; it
            takes effect only before JAX starts); None: the devices a plain `import jaxnav`
            has (one CPU device unless JAX_NUM_CPU_DEVICES or XLA_FLAGS set more), so that
            the public rows are what a user's call gets.
        **overrides: preset fields, as for `run_benchmark`.

    Returns:
        0.
    """
    from jaxnav.runs import _distributed

    if cpu_devices is not None:
        _distributed.set_cpu_devices(cpu_devices)
    res = run_benchmark(preset, out=out, plot=plot, **overrides)
    print(table(res))
    return 0
