"""`jaxnav evaluate`: Monte Carlo evaluation of a controller on sampled workspaces.

Writes DIR/summary.json and DIR/episodes.npz and prints a table. `--resume` keeps
finished chunks (a rerun skips them), `--shares P` draws the episodes of a P-process
run, `--distributed` runs one process of a multi-process evaluation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import (
    EPISODE_BYTES,
    check_horizon_bound,
    check_params,
    check_sampling_memory,
    check_stream_disk,
    check_stream_memory,
    choose_steps,
    holds_outputs,
    info,
    make_controller,
    make_robot,
    open_results,
    scalar_fields,
    with_arm_hint,
)
from jaxnav.runs import _io as io
from jaxnav.sim._config import SimConfig
from jaxnav.sim._workspace import WorkspaceConfig


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="Monte Carlo evaluation on sampled workspaces",
        description="Samples N workspaces from jax.random.key(S), runs every episode to its end and writes\n"
        "DIR/summary.json (summary fields, settings, versions) and DIR/episodes.npz (per-episode\n"
        "arrays and the workspaces), published as one unit with DIR/run.json (their SHA-256 and the\n"
        "run id), then prints a table. A second run into DIR while one runs is refused.\n\n"
        "Scale-out:\n"
        "  --resume       keep every finished chunk in DIR/run; a rerun with the same arguments\n"
        "                 (after a crash, say) skips the finished chunks and gives the same files.\n"
        "  --shares P     draw the N episodes as P parts, part p from fold_in(key, p): exactly the\n"
        "                 episodes of a P-process --distributed run, in one process.\n"
        "  --distributed  run as one process of a multi-process evaluation: start one process per\n"
        "                 host (or per core group), all with the same arguments and --coordinator\n"
        "                 (HOST:PORT of process 0), --num-processes P, each its own --process-id.\n"
        "                 Each process draws and runs its share (N/P episodes), the per-episode\n"
        "                 results are gathered; every process prints the table, process 0 writes\n"
        "                 the files. Under SLURM and other launchers JAX detects, the three\n"
        "                 may be left out. The summary equals that of --shares P (take a\n"
        "                 --chunk-size that divides N/P, so that both compile the same shapes).",
        epilog="examples:\n  jaxnav evaluate --controller teacher --n 10000 --obstacles 4:10 --seed 0 --out runs/t\n"
        "  jaxnav evaluate --n 100000 --chunk-size 4096 --resume --out runs/big\n"
        "  jaxnav evaluate --n 4096 --distributed --coordinator 10.0.0.1:7777 --num-processes 2 "
        "--process-id 0 --out runs/d\n"
        "  jaxnav evaluate --controller mlp --params net.npz --n 1000 --out runs/mlp",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    opt.add_controller_options(p)
    opt.add_sampling_options(p, seed_default=0, n_default=1000)
    opt.add_sim_options(p)
    opt.add_robot_options(p)
    opt.add_chunk_option(p)
    g = p.add_argument_group("scale-out")
    g.add_argument("--resume", action="store_true", help="keep finished chunks in DIR/run; a rerun skips them")
    g.add_argument(
        "--shares",
        type=opt.int_at_least(1),
        default=1,
        metavar="P",
        help="sample the episodes of a P-process run (P must divide --n; default 1)",
    )
    g.add_argument("--distributed", action="store_true", help="one process of a multi-process evaluation")
    g.add_argument("--coordinator", type=opt.host_port, default=None, metavar="HOST:PORT", help="process 0's address")
    g.add_argument("--num-processes", type=opt.int_at_least(1), default=None, metavar="P", help="number of processes")
    g.add_argument("--process-id", type=opt.int_at_least(0), default=None, metavar="I", help="this process, 0..P-1")
    opt.add_out_option(p)
    opt.add_quiet_option(p)
    p.set_defaults(func=run)


def check_scale_out(
    n: int,
    *,
    shares: int,
    resume: bool,
    distributed: bool,
    coordinator: str | None,
    num_processes: int | None,
    process_id: int | None,
) -> None:
    """Rejects inconsistent scale-out flags, before anything (JAX included) is started."""
    dist = (coordinator, num_processes, process_id)
    if n % shares:
        raise JaxnavError(f"--shares: {shares} does not divide --n {n}")
    if not distributed:
        if any(v is not None for v in dist):
            raise JaxnavError("--coordinator, --num-processes and --process-id go with --distributed")
        return
    if resume:
        raise JaxnavError("--resume: not supported with --distributed")
    if shares != 1:
        raise JaxnavError("--shares: not with --distributed, whose processes draw their own shares")
    given = [v is not None for v in dist]
    if any(given) and not all(given):
        raise JaxnavError(
            "--distributed: give all of --coordinator, --num-processes and --process-id, or none of them "
            "(for a launcher that JAX detects)"
        )
    if all(given) and process_id >= num_processes:
        raise JaxnavError(f"--process-id: {process_id} is not below --num-processes {num_processes}")
    if num_processes and n % num_processes:
        raise JaxnavError(f"--n: {n} episodes do not split evenly over {num_processes} processes")


@holds_outputs
def run(args) -> int:
    """The `evaluate` handler."""
    check_scale_out(
        args.n,
        shares=args.shares,
        resume=args.resume,
        distributed=args.distributed,
        coordinator=args.coordinator,
        num_processes=args.num_processes,
        process_id=args.process_id,
    )
    check_params(args.params, [args.controller])
    out_dir = args.out
    cfg, wcfg = opt.sim_config(args, steps=args.steps or 1, save_every=0), opt.workspace_config(args)
    check_horizon_bound(
        wcfg,
        cfg,
        steps=args.steps,
        horizon_factor=args.horizon_factor,
    )
    k = wcfg.n_obstacles[1]
    if args.distributed:
        check_sampling_memory(args.n, k, f"--n {args.n:,}", per_episode=EPISODE_BYTES)
        from jaxnav.runs import _distributed as distributed

        # Before any other JAX call (loading --params included); process 0 writes the files
        # (None: the launcher decides).
        if args.process_id in (None, 0):
            io.probe_output(out_dir)
        distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    else:
        check_stream_memory(args.n, k, f"--n {args.n:,}")
    controller = make_controller(args.controller, eps_max=args.eps_max, params=args.params)
    robot = make_robot(args.robot, r1=args.r1, r_max=args.r_max, base=args.base)
    report = _Report.of(args)
    if args.distributed:  # process 0 holds the results folder; the others write nothing
        results = open_results(args, out_dir) if jax.process_index() == 0 else None
        return _run_distributed(args, report, controller, robot, cfg, wcfg, results)
    results = open_results(args, out_dir)  # the lock, before any sampling
    check_stream_disk(args.n, k, results.path, f"--n {args.n:,}")
    return _run_stream(args, report, controller, robot, cfg, wcfg, results)


# The chunk files and sampled workspaces of a run without --resume: kept while it runs (a
# rerun of a killed run resumes from them), removed once its files are published. Not a
# name that the results folder's clean-up removes (`_io.STAGE_PREFIX`, our `.tmp` files):
# only the half-written files of a killed run inside it are.
SCRATCH = ".jaxnav-stream"


def _run_stream(args, report, controller, robot, cfg: SimConfig, wcfg: WorkspaceConfig, results) -> int:
    """`evaluate` in one process: the workspaces and the results go to disk chunk by chunk (`StreamRun`).

    `results` is the held `io.ResultsDir` of `--out`: the streamed episodes.npz and
    summary.json are written into its stage and published with its run.json.
    """
    from jaxnav.runs._stream import StreamRun

    run_dir = results.path / ("run" if args.resume else SCRATCH)
    spec = _spec(args, controller, robot, cfg, wcfg)
    try:
        stream = StreamRun(
            run_dir,
            jax.random.key(args.seed),
            args.n,
            wcfg,
            robot,
            shares=args.shares,
            spec=spec,
            replace=not args.resume,
        )
    except JaxnavError as e:
        raise with_arm_hint(e, robot) from None
    cfg = choose_steps(stream.horizon, cfg, steps=args.steps, horizon_factor=args.horizon_factor, quiet=args.quiet)
    t0 = time.perf_counter()
    summary = stream.evaluate(controller, cfg, chunk_size=args.chunk_size, progress=not args.quiet)
    if args.resume or stream.loaded:
        chunks = f"{stream.loaded} finished chunk file{'s' * (stream.loaded != 1)}"
        info(args.quiet, f"resume: {chunks} found in {run_dir} were loaded, not recomputed")
    elapsed = time.perf_counter() - t0
    how = f", {args.shares} shares" if args.shares > 1 else ""
    report.write(
        results,
        summary,
        None,
        cfg,
        wcfg,
        controller,
        robot,
        elapsed,
        how,
        shares=args.shares,
        episodes=stream.write_episodes,
    )
    stream.remove(keep_chunks=args.resume)
    return 0


def _spec(args, controller, robot, cfg: SimConfig, wcfg: WorkspaceConfig) -> dict:
    """What a run directory's chunks depend on, as JSON, known before any sampling."""
    spec = dict(
        seed=args.seed,
        n=args.n,
        shares=args.shares,
        controller=dict(name=args.controller, **scalar_fields(controller), params=str(args.params)),
        robot=dict(name=args.robot, **scalar_fields(robot)),
        steps=args.steps,
        horizon_factor=args.horizon_factor,
        sim=dataclasses.asdict(cfg.replace(steps=1)),
        workspace=dataclasses.asdict(wcfg),
        chunk_size=args.chunk_size,
        devices=jax.local_device_count(),
        dtype=io.run_info()["dtype"],
    )
    return json.loads(json.dumps(io.to_jsonable(spec)))


def _run_distributed(args, report, controller, robot, cfg: SimConfig, wcfg: WorkspaceConfig, results) -> int:
    """One process of `evaluate --distributed`: its share, the gathered summary, files from process 0."""
    from jaxnav.runs import _distributed as distributed
    from jaxnav.runs._evaluate import Progress

    pid, count = jax.process_index(), jax.process_count()
    if args.n % count:
        raise JaxnavError(f"--n: {args.n} episodes do not split evenly over {count} processes")
    key = jax.random.key(args.seed)
    try:
        local = distributed.process_share(key, args.n, wcfg, robot=robot)
    except JaxnavError as e:
        raise with_arm_hint(e, robot) from None
    pairs = distributed.horizon_pairs(local)
    cfg = choose_steps(pairs, cfg, steps=args.steps, horizon_factor=args.horizon_factor, quiet=args.quiet)
    t0 = time.perf_counter()
    progress = None if args.quiet else Progress(f"evaluate[{pid}/{count}]")
    summary = distributed.evaluate_distributed(
        key, args.n, wcfg, controller, cfg, robot, chunk_size=args.chunk_size, progress=progress
    )
    elapsed = time.perf_counter() - t0
    ws = distributed.gather_workspaces(local)
    how = f", {count} processes"
    if pid == 0:
        report.write(
            results,
            summary,
            ws,
            cfg,
            wcfg,
            controller,
            robot,
            elapsed,
            how,
            shares=count,
            distributed=dict(processes=count, coordinator=args.coordinator),
        )
    else:
        print(summary.table(report.title(cfg, how)))
        info(args.quiet, f"process {pid} of {count} done; process 0 writes the files ({elapsed:.1f} s)")
    try:
        jax.distributed.shutdown()
    except Exception:  # best effort; the results are already out
        pass
    return 0


@dataclasses.dataclass(frozen=True)
class _Report:
    """The options an evaluation's record and table describe."""

    argv: list
    out: Path
    controller: str
    params: Path | None
    robot: str
    seed: int
    n: int
    steps: int | None
    horizon_factor: float
    chunk_size: int
    resume: bool
    quiet: bool

    @classmethod
    def of(cls, args: argparse.Namespace) -> _Report:
        given = dict(vars(args), argv=list(getattr(args, "argv", [])))
        return cls(**{f.name: given[f.name] for f in dataclasses.fields(cls)})

    def title(self, cfg: SimConfig, how: str = "") -> str:
        who = self.controller if self.robot == "point" else f"{self.controller} ({self.robot})"
        return f"{who} on {self.n:,} workspaces, seed {self.seed}, {cfg.steps:,} steps{how}"

    def write(
        self,
        results,
        summary,
        ws,
        cfg,
        wcfg,
        controller,
        robot,
        elapsed,
        how="",
        *,
        shares=1,
        distributed=None,
        episodes=None,
    ):
        """Publishes DIR/episodes.npz and DIR/summary.json as one unit (`results`) and prints the table.

        `episodes`, if given, writes the staged episodes.npz itself (`StreamRun.write_episodes`,
        called with its path in `results.stage` and `summary.episodes`); otherwise the
        episodes and `ws` are saved from memory.
        """
        settings = dict(
            command="evaluate",
            argv=self.argv,
            controller=dict(
                name=self.controller,
                **scalar_fields(controller),
                **({"params": str(self.params)} if self.controller == "mlp" else {}),
            ),
            robot=dict(name=self.robot, **scalar_fields(robot)),
            seed=self.seed,
            n=self.n,
            steps_auto=self.steps is None,
            horizon_factor=self.horizon_factor if self.steps is None else None,
            sim=dataclasses.asdict(cfg),
            workspace=dataclasses.asdict(wcfg),
            chunk_size=self.chunk_size,
            shares=shares,
            resume=bool(self.resume),
            distributed=distributed,
            elapsed_s=round(elapsed, 3),
        )
        record = dict(summary.to_dict(), settings=settings, versions=io.run_info())
        if episodes is not None:
            episodes(results.stage / "episodes.npz", summary.episodes)
        else:
            extra = {f"workspace_{k}": np.asarray(v) for k, v in ws._asdict().items()}
            io.save_episodes(results.stage / "episodes.npz", summary.episodes, extra=extra)
        io.write_json(results.stage / "summary.json", record)
        results.publish()
        print(summary.table(self.title(cfg, how)))
        info(self.quiet, f"wrote {self.out / 'summary.json'} and {self.out / 'episodes.npz'} ({elapsed:.1f} s)")
