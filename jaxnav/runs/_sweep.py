"""Hyperparameter sweeps that compile once and resume after a crash (figures: `jaxnav.viz`).

Every swept value is a traced leaf (of `SimConfig`, of the controller) or changes
only the workspaces' contents; obstacle counts are padded to the largest one
with the mask and all configurations share one step count. So a sweep compiles
once per controller type (and MLP shape), however many configurations it has.
Workspaces are common random numbers: the same key for every configuration with
the same obstacle settings.
"""

from __future__ import annotations

import dataclasses
import itertools
import sys
import time
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._checks import check_count
from jaxnav._errors import JaxnavError
from jaxnav.runs._evaluate import evaluate, evaluation_kernel
from jaxnav.runs._io import ResultsDir, read_json, run_info, write_csv, write_json
from jaxnav.runs._resume import evaluate_resumable, fingerprint
from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._options import KernelOptions, check_options
from jaxnav.sim._workspace import WorkspaceConfig, pad_obstacles, sample_workspaces

SIM_KEYS = ("v0", "d_max", "dt", "robot_radius", "target_radius")
WS_KEYS = ("n_obstacles", "radius_range")


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Rows (one dict per configuration: its values and every summary field), and facts."""

    rows: list
    steps: int
    compilations: int
    seconds: float


def expand_grid(grid: Mapping[str, Sequence]) -> list[dict]:
    """Cartesian product of a grid, in key order (the last key varies fastest)."""
    for k, values in grid.items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or len(values) == 0:
            raise JaxnavError(f"grid[{k!r}]: need a non-empty list of values, got {values!r}")
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def _ws_config(base: WorkspaceConfig, point: dict) -> WorkspaceConfig:
    changes = {}
    if "n_obstacles" in point:
        k = point["n_obstacles"]
        changes["n_obstacles"] = tuple(k) if isinstance(k, (tuple, list)) else (int(k), int(k))
    if "radius_range" in point:
        changes["radius_range"] = tuple(float(r) for r in point["radius_range"])
    return dataclasses.replace(base, **changes)


def _axis_value(v) -> str:
    if isinstance(v, (tuple, list)):
        return ":".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def check_grid(
    grid: Mapping[str, Sequence], ws_config: WorkspaceConfig | None = None, *, names: Mapping[str, str] | None = None
) -> None:
    """Refuses, before any work, an obstacle setting of `grid` that cannot be drawn.

    Every combination of the grid's `n_obstacles` and `radius_range` values (or the
    base config alone, where neither is swept) must pass `WorkspaceConfig.check`,
    so that a sweep fails at once instead of after the configurations before it.

    Args:
        grid: as for `sweep`.
        ws_config: the base `WorkspaceConfig` (default `WorkspaceConfig()`).
        names: how the message names the two axes, e.g. `{"n_obstacles": "--obstacles"}`
            (default their grid keys).

    Raises:
        JaxnavError: `"<axis> <value> with <axis> <value>: <reason>"`, or
            `"workspaces: <reason>"` when neither axis is swept.
    """
    ws_config = ws_config or WorkspaceConfig()
    names = {"n_obstacles": "n_obstacles", "radius_range": "radius_range", **(names or {})}
    for k in grid.get("n_obstacles", [None]):
        for rr in grid.get("radius_range", [None]):
            point = {key: v for key, v in (("n_obstacles", k), ("radius_range", rr)) if v is not None}
            try:
                _ws_config(ws_config, point).check()
            except JaxnavError as e:
                which = " with ".join(f"{names[key]} {_axis_value(v)}" for key, v in point.items())
                raise JaxnavError(f"{which or 'workspaces'}: {e}") from None


def _controller(controllers: Mapping, point: dict):
    name = point["controller"]
    if name not in controllers:
        raise JaxnavError(f"controller: {name!r} is not one of {sorted(controllers)}")
    ctl = controllers[name]
    params = {k: v for k, v in point.items() if k not in SIM_KEYS + WS_KEYS + ("controller",)}
    fields = {f.name for f in dataclasses.fields(ctl)} if dataclasses.is_dataclass(ctl) else set()
    for k in params:
        if k not in fields:
            raise JaxnavError(f"grid[{k!r}]: controller {name!r} has no parameter {k!r} (it has {sorted(fields)})")
    # Arrays of the leaf's own dtype (not Python floats) so every configuration hits one compilation.
    return dataclasses.replace(
        ctl, **{k: jnp.asarray(v, dtype=jnp.asarray(getattr(ctl, k)).dtype) for k, v in params.items()}
    )


def _flat(row: dict) -> dict:
    """CSV-ready: intervals split into `_lo` / `_hi` columns, tuples as 'a:b'."""
    out = {}
    for k, v in row.items():
        if k.endswith("_ci95") and isinstance(v, (list, tuple)):
            out[k + "_lo"], out[k + "_hi"] = v
        elif isinstance(v, (list, tuple)):
            out[k] = ":".join(str(x) for x in v)
        else:
            out[k] = v
    return out


def sweep(
    grid: Mapping[str, Sequence],
    controllers: Mapping[str, object],
    *,
    n: int,
    key: jax.Array,
    cfg: SimConfig | None = None,
    ws_config: WorkspaceConfig | None = None,
    robot=None,
    steps: int | None = None,
    horizon_factor: float = 2.0,
    chunk_size: int = 4096,
    out_dir=None,
    progress: bool = True,
    options: KernelOptions | None = None,
) -> SweepResult:
    """Evaluates every configuration of a grid on `n` sampled workspaces each.

    Args:
        grid: lists of values keyed by `SimConfig` fields (`v0`, `d_max`, `dt`,
            `robot_radius`, `target_radius`), controller fields (e.g. `eps_max`,
            `eta`), `n_obstacles` (ints, or `(min, max)`), `radius_range`
            (`(min, max)` pairs) and `controller` (names in `controllers`; default all).
        controllers: name -> controller, e.g. `{"teacher": TeacherController()}`.
        n: episodes per configuration.
        key: sampling key, shared by all configurations (common random numbers).
        cfg: base `SimConfig`; ws_config: base `WorkspaceConfig`; robot: as for `rollout`.
        steps: one step count for all configurations; default sized by
            `horizon_steps(..., horizon_factor)` for the slowest configuration.
        chunk_size: episodes per compiled call.
        out_dir: if given, each configuration's chunks and summary are kept there
            and a rerun skips what is finished; `sweep.csv` (rewritten after every
            configuration, in the stage) and `sweep.json` are published as one unit
            at the end (`ResultsDir`, which also refuses a second writer at once). A
            `ResultsDir` is written into and left for its owner to publish (the
            CLI adds its figures).
        progress: print a line per configuration and per chunk to stderr.
        options: `KernelOptions` of the evaluation kernel (default `KernelOptions()`).

    Returns:
        A `SweepResult`; `compilations` counts the new compilations of the
        evaluation kernel during the sweep.

    Raises:
        JaxnavError: before any configuration runs, for a grid value that makes an
            invalid controller, `SimConfig` or `WorkspaceConfig` (`check_grid`).
    """
    if out_dir is not None and not isinstance(out_dir, ResultsDir):
        with ResultsDir(out_dir, flag="out_dir") as results:
            kwargs = dict(cfg=cfg, ws_config=ws_config, robot=robot, steps=steps, horizon_factor=horizon_factor)
            kwargs.update(chunk_size=chunk_size, progress=progress, options=options)
            result = sweep(grid, controllers, n=n, key=key, out_dir=results, **kwargs)
            results.publish()
            return result
    cfg = cfg or SimConfig()
    ws_config = ws_config or WorkspaceConfig()
    options = check_options(options)
    grid = dict(grid)
    grid.setdefault("controller", list(controllers))
    unknown = [k for k in grid.get("controller") if k not in controllers]
    if unknown:
        raise JaxnavError(f"controller: {unknown} not among {sorted(controllers)}")
    points = expand_grid(grid)
    n = check_count(n, "n")
    check_grid(grid, ws_config)
    # Every configuration's controller and settings are built, and so checked, before any work.
    ctls = [_controller(controllers, p) for p in points]
    sims = [cfg.replace(save_every=0, **{k: float(p[k]) for k in SIM_KEYS if k in p}) for p in points]
    for c in sims:
        c.validate()
    t0 = time.perf_counter()

    # Workspaces per obstacle setting, padded to one K.
    ws_cfgs = {}
    for p in points:
        c = _ws_config(ws_config, p)
        ws_cfgs.setdefault((c.n_obstacles, c.radius_range), c)
    k_pad = max(max(c.n_obstacles[1], 1) for c in ws_cfgs.values())
    workspaces = {k: pad_obstacles(sample_workspaces(key, n, c, robot=robot), k_pad) for k, c in ws_cfgs.items()}

    if steps is None:
        steps = max(
            horizon_steps(workspaces[_wkey(ws_config, p)], c, horizon_factor, multiple=64) for p, c in zip(points, sims)
        )
    out = out_dir.path if out_dir is not None else None  # the chunks and rows of finished configurations
    kernel = evaluation_kernel(options)
    rows, cache0 = [], kernel._cache_size()
    for i, (p, ctl, sim) in enumerate(zip(points, ctls, sims)):
        cfg_i = sim.replace(steps=int(steps))
        ws = workspaces[_wkey(ws_config, p)]
        label = ", ".join(f"{k}={v}" for k, v in p.items())
        row_file = None
        if out is not None:
            fp = fingerprint(tuple(ws), ctl, cfg_i, robot, chunk_size)
            row_file = out / "configs" / f"{i:04d}_{fp}.json"
            if row_file.exists():
                rows.append(read_json(row_file))
                if progress:
                    print(f"sweep: [{i + 1}/{len(points)}] {label}: done earlier, skipped", file=sys.stderr)
                continue
        if progress:
            print(f"sweep: [{i + 1}/{len(points)}] {label}", file=sys.stderr, flush=True)
        chunk_progress = _ChunkProgress() if progress else None
        if out is not None:
            s = evaluate_resumable(
                ws,
                ctl,
                cfg_i,
                robot,
                run_dir=out / "runs" / f"{i:04d}",
                chunk_size=chunk_size,
                progress=chunk_progress,
                options=options,
            )
        else:
            s = evaluate(ws, ctl, cfg_i, robot, chunk_size=chunk_size, progress=chunk_progress, options=options)
        row = {**{k: _plain(v) for k, v in p.items()}, "steps": int(steps), **s.to_dict()}
        rows.append(row)
        if out is not None:
            row_file.parent.mkdir(exist_ok=True)
            write_json(row_file, row)
            write_csv(out_dir.stage / "sweep.csv", [_flat(r) for r in rows])
        if progress:
            print(
                f"sweep:     success {100 * s.success_rate:.1f}% [{100 * s.success_ci95[0]:.1f}, "
                f"{100 * s.success_ci95[1]:.1f}], collision {100 * s.collision_rate:.1f}%",
                file=sys.stderr,
                flush=True,
            )
    result = SweepResult(
        rows=rows, steps=int(steps), compilations=kernel._cache_size() - cache0, seconds=time.perf_counter() - t0
    )
    if out is not None:
        write_csv(out_dir.stage / "sweep.csv", [_flat(r) for r in rows])
        record = {"steps": result.steps, "compilations": result.compilations, "configurations": len(rows)}
        write_json(out_dir.stage / "sweep.json", {**record, "rows": rows, "versions": run_info()})
    return result


def _wkey(base: WorkspaceConfig, p: dict):
    c = _ws_config(base, p)
    return (c.n_obstacles, c.radius_range)


def _plain(v):
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.generic,)):
        return v.item()
    return v


class _ChunkProgress:
    def __init__(self):
        self.t0 = time.perf_counter()

    def __call__(self, done, total):
        dt = time.perf_counter() - self.t0
        print(f"sweep:     {done:,}/{total:,} episodes, {dt:.1f} s", file=sys.stderr, flush=True)
