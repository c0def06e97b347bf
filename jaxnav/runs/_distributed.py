"""Multi-host evaluation: each process draws and runs its own share, then all gather.

Within a process, `evaluate` already shards each chunk over the local devices
(`jaxnav.sim._integrate.batch_mesh`, the mesh `simulate` splits batches over).
Across processes, process `p` of `P` draws `sample_workspaces(fold_in(key, p), n // P)`
(so no workspace is ever sent over the network), evaluates it, and the per-episode arrays are all-gathered, so
every process ends with the summary of all `n` episodes. The same episodes in
one process are `sample_shares(key, n, shares=P)`.

On a cluster, start one process per host with the same coordinator address
(host:port of process 0), `num_processes` and each its own `process_id`;
under SLURM or other launchers that JAX detects, all three may be omitted.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from jaxnav._checks import robot_keyword
from jaxnav._errors import JaxnavError
from jaxnav.runs._evaluate import CHUNK_SIZE, evaluate_arrays
from jaxnav.sim._metrics import EPISODE_FIELDS, LYAPUNOV_TOL, Episodes, Summary, summarize
from jaxnav.sim._options import KernelOptions
from jaxnav.sim._workspace import Workspace, WorkspaceConfig, sample_workspaces


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None):
    """`jax.distributed.initialize`, with CPU collectives (gloo) enabled so CPU-only hosts work too."""
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except Exception:  # older or newer JAX without this option: the default is then used
        pass
    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    except Exception as e:
        raise JaxnavError(f"distributed: could not initialise ({type(e).__name__}: {e})") from None


def process_share(key: jax.Array, n: int, config: WorkspaceConfig | None = None, *, robot=None, arm=None):
    """This process's share of `n` workspaces: `sample_workspaces(fold_in(key, p), n // P)`.

    `robot` as for `sample_workspaces`; `arm` is its deprecated name.
    """
    p, count = jax.process_index(), jax.process_count()
    if n % count:
        raise JaxnavError(f"n: {n} episodes do not split evenly over {count} processes")
    robot = robot_keyword(robot, arm, "process_share")
    return sample_workspaces(jax.random.fold_in(key, p), n // count, config, robot=robot)


def allgather_episodes(arrays: dict) -> dict:
    """Concatenates every process's per-episode arrays in process order."""
    if jax.process_count() == 1:
        return arrays
    from jax.experimental import multihost_utils

    return {k: np.asarray(multihost_utils.process_allgather(np.asarray(arrays[k]))).reshape(-1) for k in EPISODE_FIELDS}


def allgather(a: np.ndarray) -> np.ndarray:
    """Every process's `a` (the same shape on all), concatenated along the first axis in process order.

    Booleans travel as uint8 and come back as booleans. With one process, `a` itself.
    """
    if jax.process_count() == 1:
        return a
    from jax.experimental import multihost_utils

    dtype = a.dtype
    g = np.asarray(multihost_utils.process_allgather(a.astype(np.uint8) if dtype == np.bool_ else a))
    return g.astype(dtype).reshape((-1,) + a.shape[1:])


def gather_workspaces(local: Workspace) -> Workspace:
    """Every process's share of workspaces (from `process_share`), joined in process order."""
    return Workspace(*(allgather(np.asarray(leaf)) for leaf in local))


def horizon_pairs(local: Workspace) -> Workspace:
    """The farthest start-target pair of every process's share, as a `Workspace` of P episodes.

    The slowest obstacle-free `t*` grows with the start-target distance, so
    `horizon_steps(horizon_pairs(local), cfg, factor)` is, on every process, the horizon
    that one process would choose for the whole batch, while only P pairs travel.
    Only `start` and `target` are set; the obstacle fields are None.

    Args:
        local: this process's share, start and target of shape [B, 2].

    Returns:
        A `Workspace` with `start` and `target` of shape [P, 2].
    """
    start, target = np.asarray(local.start), np.asarray(local.target)
    far = int(np.argmax(np.linalg.norm(target - start, axis=-1)))
    pairs = allgather(np.concatenate([start[far], target[far]])).reshape(-1, 4)
    return Workspace(pairs[:, :2], pairs[:, 2:], None, None, None, None)


def evaluate_distributed(
    key,
    n: int,
    config: WorkspaceConfig | None,
    controller,
    cfg,
    robot=None,
    *,
    chunk_size: int = CHUNK_SIZE,
    progress=None,
    lyapunov_tol: float = LYAPUNOV_TOL,
    options: KernelOptions | None = None,
) -> Summary:
    """Evaluates `n` episodes split over all processes; every process returns the full summary."""
    ws = process_share(key, n, config, robot=robot)
    arrays = evaluate_arrays(ws, controller, cfg, robot, chunk_size=chunk_size, progress=progress, options=options)
    arrays = allgather_episodes(arrays)
    return summarize(Episodes.from_arrays(arrays, float(cfg.target_radius)), lyapunov_tol)


def set_cpu_devices(n: int | None = None) -> None:
    """Splits the CPU into `n` XLA devices (default: one per core) before JAX starts.

    One XLA CPU device runs each fused loop on all cores with a barrier after
    every loop; with one device per core, `jaxnav.sim._integrate.simulate` gives each
    device its own share of the batch instead (compare the `teacher_rollout` and
    `teacher_rollout_one_device` rows of `jaxnav benchmark`). Results equal the
    one-device run's statuses (the chunking differs, so floats may differ in the
    last bit). Does nothing if
    JAX_NUM_CPU_DEVICES or an XLA device-count flag is already set, or once the
    backend has started.
    """
    if "JAX_NUM_CPU_DEVICES" in os.environ or "device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    n = (os.cpu_count() or 1) if n is None else int(n)
    try:
        jax.config.update("jax_num_cpu_devices", max(1, n))
    except RuntimeError:  # the backend is already initialised
        pass
