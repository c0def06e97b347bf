"""Monte Carlo evaluation: chunked, sharded over local devices, no trajectories kept.

`evaluate_arrays` is the one evaluation path: `evaluate`, `evaluate_resumable`,
`evaluate_distributed`, `sweep`, `evaluate_suite`, fine-tuning's evaluation and the
benchmark's evaluation rows all run it, so all of them run `evaluation_kernel`
(the batched driver `jaxnav.sim._integrate.simulate` without trajectory) with the
same `KernelOptions`, and split each chunk over the devices of
`jaxnav.sim._integrate.batch_mesh`.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P

from jaxnav._checks import check_count
from jaxnav._errors import JaxnavError
from jaxnav.sim._config import SimConfig, obstacle_free_time
from jaxnav.sim._integrate import BATCH_AXIS, batch_devices, batch_mesh, check_inputs, simulate, top_level_jit
from jaxnav.sim._metrics import EPISODE_FIELDS, LYAPUNOV_TOL, Episodes, Summary, summarize
from jaxnav.sim._options import DEFAULT_OPTIONS, KernelOptions, check_options
from jaxnav.sim._robots import check_robot
from jaxnav.sim._workspace import Workspace

# Episodes per compiled call (a queue), and the bounds of the lanes that run them. A
# lane whose episode has ended takes the next one, so no lane waits for a chunk's
# slowest episode (docs/performance.md has the episodes per second). Lanes trade two
# costs: one XLA CPU device spreads a fused loop over its cores only when the loop is
# wide (thousands of lanes), while a queue packs its episodes tightly only when each
# lane runs several of them; `queue_slots` gives a quarter of the queue, within these bounds.
CHUNK_SIZE = 131072
MIN_SLOTS = 1024
MAX_SLOTS = 16384
# The fewest rows of a queue's compiled call (`queue_rows`): whole vectors of lanes, and one
# kernel for every evaluation that small.
MIN_QUEUE_ROWS = 64


def queue_slots(rows: int) -> int:
    """The lanes of a queue of `rows` episodes on one device.

    Args:
        rows: episodes in the queue of one device (a chunk over its device count), >= 1.

    Returns:
        The power of two nearest below `rows / 4`, clipped to `[MIN_SLOTS, MAX_SLOTS]`
        (and to `rows`, for a short queue).
    """
    quarter = max(1, int(rows) // 4)
    lanes = 1 << (quarter.bit_length() - 1)
    return min(int(rows), max(MIN_SLOTS, min(MAX_SLOTS, lanes)))


# A queue whose episodes nearly all run to the horizon gains nothing from refilled lanes.
RUN_TO_HORIZON = 0.9


def _scalar_settings(cfg: SimConfig):
    """`(|v0|, rT, dt, horizon)` as floats, or None where `cfg` holds per-episode parameters."""
    try:
        dt = float(cfg.dt)
        return abs(float(cfg.v0)), float(cfg.target_radius), dt, float(cfg.steps) * dt
    except TypeError:  # arrays of parameters: no single horizon
        return None


def chunk_slots(start, target, cfg: SimConfig, rows: int) -> int:
    """The lanes of one device's queue for a chunk with these start and target positions.

    `queue_slots(rows)`, unless at least `RUN_TO_HORIZON` of the episodes cannot enter
    their target before the horizon: then no lane would take a second episode, and the
    chunk runs in `min(rows, MAX_SLOTS)` lanes, as wide as one XLA CPU device needs to
    use every core. Under eq. (2) `|d'| <= |v0| (d / d0)^2`, so the obstacle-free time
    `t* = d0 (d0 - rT) / (|v0| rT)` is the earliest an episode can reach its target; an
    episode may still end sooner by a collision or on leaving the workspace.

    Args:
        start: `[n, 2]` start positions of the chunk (NumPy).
        target: `[n, 2]` target positions.
        cfg: the concrete `SimConfig` of the run.
        rows: episodes in the queue of one device.

    Returns:
        The lane count, in `[1, rows]`.
    """
    settings = _scalar_settings(cfg)
    if settings is None:
        return queue_slots(rows)
    v0, rt, _, horizon = settings
    d0 = start_target_distance(start, target)
    if d0.size and np.mean(obstacle_free_time(d0, v0, rt) >= horizon) >= RUN_TO_HORIZON:
        return min(int(rows), MAX_SLOTS)
    return queue_slots(rows)


def _evaluate_impl(
    ws: tuple, controller, cfg: SimConfig, robot, steps=None, slots=None, block: int = 64, options=DEFAULT_OPTIONS
):
    return simulate(
        ws, controller, cfg, robot, trajectory=False, block=block, slots=slots, steps=steps, options=options
    )


_EVALUATE_STATIC = ("slots", "block", "options")


def evaluation_kernel(options: KernelOptions = DEFAULT_OPTIONS):
    """The jitted evaluation kernel for these options: one call runs one chunk to its episodes' ends.

    Args:
        options: the `KernelOptions` whose XLA options the kernel carries.

    Returns:
        The jitted kernel (the same object for the same XLA options), called as
        `kernel(ws, controller, cfg, robot, steps, slots=..., options=...)` with `ws` the
        six workspace arrays of a chunk (batch axis first), `slots` the lanes of the
        length-aware queue (None: the chunk runs side by side until its slowest
        episode has ended), `steps` None (the horizon is `cfg.steps`) or, with
        `slots`, the horizon as a traced int32 count (`cfg.steps` is then not read)
        and `options` resolved by `KernelOptions.for_call`; it
        returns the per-episode arrays of `EPISODE_FIELDS`, `[chunk]` each. Its
        compilation cache (`._cache_size()`) counts the evaluation compilations.
    """
    return top_level_jit(_evaluate_impl, _EVALUATE_STATIC, options)


def _pad_chunk(host: list, lo: int, hi: int, size: int) -> tuple:
    """Rows lo:hi of every (NumPy) leaf, padded to `size` rows by repeating the first row."""
    if hi - lo == size:  # nothing to pad: no gathered copy
        return tuple(jnp.asarray(leaf[lo:hi]) for leaf in host)
    idx = np.arange(lo, lo + size)
    idx = np.where(idx < hi, idx, lo)
    return tuple(jnp.asarray(leaf[idx]) for leaf in host)


def queue_work(d0, cfg: SimConfig, n: int | None = None, block: int = 64):
    """An estimate of the work of queue positions, for the progress line's time left.

    The queue runs its longest episodes first, so its chunks get cheaper as it goes and
    a count of episodes overstates the time left. Each episode is taken to run
    `min(t*, horizon) / dt + block / 2` steps: its obstacle-free time `t*` (a lower
    bound under eq. (2); detours and time-outs run longer), plus half a block, since a
    lane takes its next episode at the next block.

    Args:
        d0: `[m]` start-target distances in queue order (NumPy): every episode, or an
            evenly spaced sample of the queue.
        cfg: the concrete `SimConfig` of the run.
        n: episodes in the queue (default `m`); a sample of `m` then stands for `n`.
        block: steps per block of the queue.

    Returns:
        `(lo, hi) -> float`, the estimated RK4 steps of queue positions `lo:hi`; None
        when `cfg` holds per-episode parameters.
    """
    settings = _scalar_settings(cfg)
    if settings is None:
        return None
    v0, rt, dt, horizon = settings
    d0 = np.asarray(d0, np.float64)
    steps = np.minimum(obstacle_free_time(d0, v0, rt), horizon) / dt + block / 2
    cum = np.concatenate([[0.0], np.cumsum(steps)])
    ranks = np.arange(cum.size)
    scale = d0.size / (d0.size if n is None else max(1, int(n)))

    def work(lo: int, hi: int) -> float:
        at = np.interp(np.array([lo, hi]) * scale, ranks, cum)
        return float(at[1] - at[0]) / scale

    return work


class Progress:
    """Prints one line per chunk to stderr: done, rate, estimated time left.

    The rate counts the episodes computed in this process: chunks loaded from a
    resumed run (`skipped`) are done but take no time, so they stay out of it. The
    time left is the time so far scaled by the work left over the work computed:
    estimated by `queue_work` where the evaluation gives it (`set_work`), else
    counted in episodes.
    """

    def __init__(self, label: str = "evaluate", stream=None):
        self.label, self.stream, self.t0 = label, stream or sys.stderr, time.perf_counter()
        self.loaded = 0
        self.work = None
        self._prev, self._computed, self._skip = 0, 0.0, False

    def set_work(self, work) -> None:
        """Uses `work(lo, hi)`, the estimated cost of queue positions `lo:hi` (None: count episodes)."""
        self.work = work

    def skipped(self, episodes: int) -> None:
        """Counts `episodes` as done without being computed now (loaded from a finished chunk)."""
        self.loaded += int(episodes)
        self._skip = True

    def __call__(self, done: int, total: int) -> None:
        dt = time.perf_counter() - self.t0
        rate = (done - self.loaded) / dt if dt > 0 else float("nan")
        if self.work is None:
            eta = (total - done) / rate if rate > 0 else float("nan")
        else:
            if not self._skip:
                self._computed += self.work(self._prev, done)
            eta = dt * self.work(done, total) / self._computed if self._computed > 0 else float("nan")
        self._prev, self._skip = done, False
        print(
            f"{self.label}: {done:,}/{total:,} episodes ({100 * done / total:.0f}%), "
            f"{rate:,.0f} episodes/s, {dt:.1f} s elapsed, ~{eta:.0f} s left",
            file=self.stream,
            flush=True,
        )


def evaluate_arrays(
    ws: Workspace,
    controller,
    cfg: SimConfig,
    robot=None,
    *,
    chunk_size: int = CHUNK_SIZE,
    progress=None,
    on_chunk=None,
    load_chunk=None,
    length_aware: bool = True,
    options: KernelOptions | None = None,
) -> dict:
    """Runs every episode of `ws` to its end and returns per-episode NumPy arrays.

    The batch is cut into chunks of `chunk_size` episodes (the last one padded), each
    run by one jit-compiled call, so memory stays bounded whatever `B` is. With
    several local devices each chunk is sharded over them along the batch axis.

    Under eq. (2) an episode lasts about `t* = d0 (d0 - rT) / (v0 rT)`, which grows
    like `d0^2`, and a time-out lasts the whole horizon. By default (`length_aware`)
    a chunk is a queue run in `chunk_slots` lanes: a lane whose episode has ended takes the
    next one, and the episodes are queued longest first (by start-target distance
    `d0`), so the last ones to finish are short. Results come back in the given
    order. With `length_aware=False` each chunk runs all its episodes side by side
    until the slowest has ended, in the given order. Both run the same per-episode
    functions, compiled in other contexts: statuses agree (10,000 of 10,000 default
    workspaces, teacher and APF), real-valued fields to float32 round-off (relative
    differences up to about 1e-6). Each is deterministic: same inputs, same bits.

    Args:
        ws: a `Workspace` batch (`B` episodes), as for `rollout`.
        controller: the controller, as for `rollout`.
        cfg: a `SimConfig`, as for `rollout`.
        robot: None or `PointMass()` for the point mass, `RPArm(...)` for the arm.
        chunk_size: the most episodes per compiled call (None: `CHUNK_SIZE`); the batch is cut into
            `ceil(B / chunk_size)` equal chunks, each rounded up to a multiple of the device count.
        progress: None, True (print to stderr) or a callable `(done, total)`.
        on_chunk: optional `(index, lo, hi, arrays) -> None` called after each computed chunk.
        load_chunk: optional `(index, lo, hi) -> arrays or None`; a chunk it returns is
            taken as done and not computed (how resumable runs skip finished work).
            With `length_aware`, `lo:hi` index the episodes in queue order (by
            `d0`, longest first; deterministic, so a rerun cuts the same chunks).
        length_aware: queue the episodes in refilled lanes, longest first (see above).
        options: `KernelOptions` of the kernel, a static argument (default `KernelOptions()`).

    Returns:
        A dict of `[B]` arrays named as in `EPISODE_FIELDS`.
    """
    robot = check_robot(robot)
    options = check_options(options)
    if isinstance(cfg, SimConfig):
        cfg = cfg.replace(save_every=0)  # no trajectory is kept, so its spacing must not matter
    check_inputs(ws, cfg, robot, controller)
    b = ws.batch_size
    host = [np.asarray(leaf) for leaf in ws]
    order = run_order(host[0], host[1]) if length_aware else None
    if order is not None:
        host = [leaf[order] for leaf in host]
    out = {k: [] for k in EPISODE_FIELDS}

    def keep(i, lo, hi, res):
        for k in EPISODE_FIELDS:
            out[k].append(res[k])

    run_queue(
        lambda lo, hi: [leaf[lo:hi] for leaf in host],
        b,
        controller,
        cfg,
        robot,
        chunk_size=chunk_size,
        progress=progress,
        on_chunk=on_chunk,
        load_chunk=load_chunk,
        on_result=keep,
        length_aware=length_aware,
        work=queue_work(start_target_distance(host[0], host[1]), cfg) if length_aware and progress else None,
        options=options,
    )
    arrays = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in out.items()}
    if order is not None and b:
        for k, v in arrays.items():
            given = np.empty_like(v)
            given[order] = v
            arrays[k] = given
    return arrays


def queue_horizon(cfg: SimConfig) -> tuple:
    """The config and horizon with which a queue's kernel is called: the horizon as a traced count.

    Evaluations that differ in their horizon alone then share one compiled kernel
    (`cfg.steps` is static: each value would compile its own). The kernel does not
    read `steps` of the config it is given, a placeholder of 1; `save_every` is 0, as
    the queue keeps no trajectory.

    Args:
        cfg: the concrete `SimConfig` of the run.

    Returns:
        `(cfg with steps=1 and save_every=0, int32 scalar cfg.steps)`.
    """
    return cfg.replace(steps=1, save_every=0), jnp.int32(cfg.steps)


def queue_rows(rows: int, n_dev: int = 1) -> int:
    """The rows of the compiled call that runs a queue chunk of `rows` episodes.

    A chunk of fewer than `MIN_SLOTS` episodes per device, where each episode has a
    lane of its own from the start, is padded to the next power of two, at least
    `MIN_QUEUE_ROWS`, per device. Evaluations of sizes within one power of two then run
    the same compiled kernel, and the lanes fill whole vectors, so that an episode's
    result does not depend on how many episodes run beside it. The padding repeats
    the chunk's first episode, the longest (the queue runs longest first): the call
    lasts as long as the chunk's own episodes do, at the cost of its extra lanes.

    Args:
        rows: the chunk's rows (`chunk_rows`), a multiple of `n_dev`.
        n_dev: the devices each chunk is split over.

    Returns:
        `rows`, or the padded row count for a chunk under `MIN_SLOTS` episodes per device.
    """
    per = int(rows) // int(n_dev)
    if per >= MIN_SLOTS:
        return int(rows)
    return max(MIN_QUEUE_ROWS, 1 << max(0, per - 1).bit_length()) * int(n_dev)


def chunk_rows(b: int, chunk_size: int | None = CHUNK_SIZE, options: KernelOptions | None = None) -> int:
    """The rows of every compiled call of an evaluation of `b` episodes.

    As many chunks as `chunk_size` needs, made equal: 20,000 episodes in chunks of at
    most 16,384 run as 2 x 10,000, not 16,384 + 3,616 padded to 16,384; each is
    rounded up to a multiple of the device count.

    Args:
        b: episodes in the whole evaluation, >= 1.
        chunk_size: the most episodes per compiled call (None: `CHUNK_SIZE`).
        options: the `KernelOptions` whose devices split each chunk.

    Returns:
        The chunk's row count; chunk `i` holds queue positions `i * rows` to
        `min(b, (i + 1) * rows)`.
    """
    chunk_size = CHUNK_SIZE if chunk_size is None else check_count(chunk_size, "chunk_size")
    n_dev = len(batch_devices(check_options(options)))
    n_chunks = -(-b // int(chunk_size))
    size = -(-b // n_chunks)
    return -(-size // n_dev) * n_dev


def run_queue(
    rows,
    b: int,
    controller,
    cfg: SimConfig,
    robot,
    *,
    chunk_size: int | None = CHUNK_SIZE,
    progress=None,
    on_chunk=None,
    load_chunk=None,
    on_result=None,
    length_aware: bool = True,
    work=None,
    options: KernelOptions | None = None,
) -> None:
    """Runs `b` queued episodes chunk by chunk, fetching each chunk's workspaces only when it runs.

    The chunk loop of `evaluate_arrays`, for callers that hold the workspaces
    elsewhere (on disk, say): chunk `i` covers queue positions `lo:hi` (cut by
    `chunk_rows`), is padded by repeating its first row to the rows of the compiled
    call (`queue_rows`, or `chunk_rows` without `length_aware`) and run by
    `evaluation_kernel`. Its results are handed to the callbacks and dropped, so
    memory holds one chunk whatever `b` is.

    Args:
        rows: `(lo, hi) -> list` of the six workspace arrays (NumPy, `[hi - lo, ...]`)
            of queue positions `lo:hi`, in the order they run.
        b: episodes in the queue.
        controller: the controller, as for `evaluate_arrays`.
        cfg: a `SimConfig` (`save_every` 0), as for `evaluate_arrays`.
        robot: a checked `Robot`.
        chunk_size: the most episodes per compiled call (None: `CHUNK_SIZE`).
        progress: None, True (a line per chunk on stderr) or a callable `(done, total)`.
        on_chunk: optional `(index, lo, hi, arrays) -> None` called after each computed chunk.
        load_chunk: optional `(index, lo, hi) -> arrays or None`: a chunk it returns is not computed.
        on_result: optional `(index, lo, hi, arrays) -> None` called for every chunk, computed or loaded.
        length_aware: run each chunk as a queue in `chunk_slots` refilled lanes.
        work: optional `(lo, hi) -> float` (`queue_work`): the estimated cost of queue
            positions `lo:hi`, from which a `Progress` estimates the time left.
        options: `KernelOptions` of the kernel.
    """
    options = check_options(options)
    size = chunk_rows(b, chunk_size, options)
    n_dev = len(batch_devices(options))
    call = queue_rows(size, n_dev) if length_aware else size
    kcfg, steps = queue_horizon(cfg) if length_aware else (cfg, None)
    sharding = NamedSharding(batch_mesh(options), P(BATCH_AXIS)) if n_dev > 1 else None
    kernel, opts = evaluation_kernel(options), options.for_call(call, nested=False)
    if progress is True:
        progress = Progress()
    if isinstance(progress, Progress) and work is not None:
        progress.set_work(work)
    for i in range(-(-b // size)):
        lo, hi = i * size, min(b, (i + 1) * size)
        res = load_chunk(i, lo, hi) if load_chunk is not None else None
        if res is None:
            part = rows(lo, hi)
            if part[0].shape[0] != hi - lo:
                raise JaxnavError(f"run_queue: rows({lo}, {hi}) gave {part[0].shape[0]} rows")
            slots = chunk_slots(part[0], part[1], cfg, call // n_dev) if length_aware else None
            chunk = _pad_chunk(part, 0, hi - lo, call)
            if sharding is not None:
                chunk = jax.device_put(chunk, sharding)
            res = kernel(chunk, controller, kcfg, robot, steps, slots=slots, options=opts)
            res = {k: np.asarray(v)[: hi - lo] for k, v in res.items()}
            if on_chunk is not None:
                on_chunk(i, lo, hi, res)
        elif isinstance(progress, Progress):
            progress.skipped(hi - lo)
        if on_result is not None:
            on_result(i, lo, hi, res)
        if progress:
            progress(hi, b)


def start_target_distance(start, target) -> np.ndarray:
    """`[B]` float64 `d0 = |target - start|` of `[B, 2]` host arrays: the queue's sort key."""
    start, target = np.asarray(start, np.float64), np.asarray(target, np.float64)
    return np.hypot(target[:, 0] - start[:, 0], target[:, 1] - start[:, 1])


def run_order(start, target) -> np.ndarray:
    """Episode indices sorted by start-target distance `d0`, longest first (stable; NumPy, on the host).

    Args:
        start: `[B, 2]` start positions.
        target: `[B, 2]` target positions.

    Returns:
        `[B]` int64 permutation: `order[j]` is the episode run in position `j`.
    """
    return np.argsort(-start_target_distance(start, target), kind="stable")


def evaluate(
    ws: Workspace,
    controller,
    cfg: SimConfig,
    robot=None,
    *,
    chunk_size: int = CHUNK_SIZE,
    progress=None,
    lyapunov_tol: float = LYAPUNOV_TOL,
    options: KernelOptions | None = None,
) -> Summary:
    """Monte Carlo evaluation of a controller on a batch of workspaces.

    Args:
        ws: a `Workspace` with `B` episodes (any size: it is chunked).
        controller: any controller pytree.
        cfg: a `SimConfig` (`save_every` is ignored: no trajectory is kept).
        robot: a `Robot`: None (point mass) or an `RPArm`.
        chunk_size: episodes per compiled call.
        progress: None, True (a line per chunk on stderr) or a callable `(done, total)`.
        lyapunov_tol: largest rise of `L` between steps, relative to `L(0)`, still
            counted as monotone.
        options: `KernelOptions` of the kernel (default `KernelOptions()`).

    Returns:
        A `Summary` (`.to_dict()` is JSON-ready) whose `.episodes` holds the
        per-episode arrays.
    """
    arrays = evaluate_arrays(ws, controller, cfg, robot, chunk_size=chunk_size, progress=progress, options=options)
    return summarize(Episodes.from_arrays(arrays, float(cfg.target_radius)), lyapunov_tol)
