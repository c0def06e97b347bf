"""Small shared fixtures for the core simulator tests.

Compilation dominates the cost of these tests (a rollout compiles in ~3 s on the
2-core CPU), so the fixtures fix a few shapes that many tests reuse: `B = 8`
workspaces with `K = 4` obstacle slots under `CFG`, and `B = 4` obstacle-free
workspaces. `dt`, `v0`, the radii and controller parameters are traced, so
changing them does not recompile; `steps`, `save_every`, `B`, `K` and the
controller type do.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import jax
import numpy as np
import pytest

import jaxnav

# Compilations shorter than this are not written to the run's compilation cache: they
# take about as long as reading the entry back.
CACHE_MIN_COMPILE_SECS = "0.2"


def pytest_addoption(parser):
    parser.addoption(
        "--with-slow",
        action="store_true",
        help="also run the heavy cases marked slow (the default selection, -m 'not slow', skips them)",
    )


def pytest_configure(config):
    """`--with-slow`, then one persistent XLA compilation cache for the whole run, in a fresh temporary folder.

    The two xdist workers, the subprocesses the CLI tests start and the notebook kernels
    compile many of the same programs; with the cache each is compiled once per run and
    read back elsewhere (the same executable, so the same bits). The controller process
    creates the folder and passes it on in `JAX_COMPILATION_CACHE_DIR`, which workers and
    subprocesses inherit; a folder set by the caller is used as it is. The folder starts
    empty, so a run from a clean clone pays every compilation once.
    """
    if config.getoption("with_slow") and config.option.markexpr == "not slow":
        config.option.markexpr = ""  # every test: the default suite and the slow cases
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        path = tempfile.mkdtemp(prefix="jaxnav-tests-xla-cache-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = path

        def remove():
            os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
            shutil.rmtree(path, ignore_errors=True)

        config.add_cleanup(remove)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", CACHE_MIN_COMPILE_SECS)
    # This process imported JAX before the hook ran: set its options directly.
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])
    )


K_SLOTS = 4

# The standard simulation: 2000 RK4 steps of 0.05 s (100 s), target radius 1.
CFG = jaxnav.SimConfig(dt=0.05, steps=2000, v0=3.0, d_max=2.0, robot_radius=0.25, target_radius=1.0, save_every=20)

# Sampled workspaces of the same shape as the hand-built scenarios ([8, 4]).
SMALL_WS_CONFIG = jaxnav.WorkspaceConfig(
    n_obstacles=(0, K_SLOTS), radius_range=(1.0, 2.5), min_start_target=8.0, target_radius=1.0
)


def build_workspaces(scenarios, k: int = K_SLOTS, cfg: jaxnav.SimConfig = CFG, masked=()):
    """Workspaces from `[(start, target, [(centre, radius), ...]), ...]`, padded to `k` slots.

    `masked` holds `(episode, centre, radius)` obstacles that are written into a free
    slot with mask False: real-looking disks that must be ignored.
    """
    b = len(scenarios)
    start = np.array([s for s, _, _ in scenarios], float)
    target = np.array([t for _, t, _ in scenarios], float)
    centers = np.zeros((b, k, 2))
    radii = np.ones((b, k))
    mask = np.zeros((b, k), bool)
    for i, (_, _, obstacles) in enumerate(scenarios):
        for j, (c, r) in enumerate(obstacles):
            centers[i, j], radii[i, j], mask[i, j] = c, r, True
    for i, c, r in masked:
        j = int(mask[i].sum())
        centers[i, j], radii[i, j] = c, r
    return jaxnav.make_workspaces(
        start,
        target,
        centers,
        radii,
        mask,
        robot_radius=float(cfg.robot_radius),
        target_radius=float(cfg.target_radius),
    )


@pytest.fixture(scope="session")
def cfg() -> jaxnav.SimConfig:
    return CFG


@pytest.fixture(scope="session")
def sampled_ws() -> jaxnav.Workspace:
    """Eight sampled workspaces with 0 to 4 obstacles, shape [8, 4]."""
    return jaxnav.sample_workspaces(jax.random.key(1), 8, SMALL_WS_CONFIG)


@pytest.fixture(scope="session")
def free_ws() -> jaxnav.Workspace:
    """Four obstacle-free workspaces (K = 0) in all four directions and a diagonal."""
    start = np.array([[5.0, 12.5], [3.0, 3.0], [27.0, 20.0], [15.0, 2.0]])
    target = np.array([[15.0, 12.5], [10.0, 9.0], [20.0, 15.0], [15.0, 14.0]])
    return jaxnav.make_workspaces(start, target, np.zeros((4, 0, 2)), np.zeros((4, 0)))


@pytest.fixture(scope="session")
def build():
    """The `build_workspaces` helper, as a fixture."""
    return build_workspaces


@pytest.fixture(scope="module")
def tiny_net(tmp_path_factory):
    """A randomly initialised 3-3-1 / 3-3-1 controller, saved with `netfile.save_mlp` (small: compiles fast)."""
    from jaxnav.learn._mlp import MLPController
    from jaxnav.learn._netfile import save_mlp
    from jaxnav.learn._nn import init_mlp, make_net

    k1, k2 = jax.random.split(jax.random.key(0))
    ctl = MLPController(ann1=make_net(init_mlp(k1, (3, 3, 1))), ann2=make_net(init_mlp(k2, (3, 3, 1))))
    path = tmp_path_factory.mktemp("net") / "tiny.npz"
    save_mlp(path, ctl, info={"note": "random, for tests"})
    return path
