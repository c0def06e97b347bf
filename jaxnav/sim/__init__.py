"""The simulator: configuration, workspaces, observations, robots, controllers, the RK solver, the
integrator, statuses and episode metrics. Everything here is traced JAX, written for one episode
and batched with `vmap`.
"""

from jaxnav.sim._config import (
    SimConfig as SimConfig,
    check_step_length as check_step_length,
    horizon_steps as horizon_steps,
    largest_safe_dt as largest_safe_dt,
    obstacle_free_time as obstacle_free_time,
    saved_instants as saved_instants,
    trajectory_bytes as trajectory_bytes,
)
from jaxnav.sim._controllers import (
    APFController as APFController,
    StraightController as StraightController,
    TeacherController as TeacherController,
    strong_leaves as strong_leaves,
)
from jaxnav.sim._integrate import (
    RolloutOutput as RolloutOutput,
    batch_mesh as batch_mesh,
    final_episode as final_episode,
    rollout as rollout,
    rollout_episode as rollout_episode,
)
from jaxnav.sim._metrics import (
    EPISODE_FIELDS as EPISODE_FIELDS,
    LYAPUNOV_TOL as LYAPUNOV_TOL,
    Episodes as Episodes,
    Summary as Summary,
    summarize as summarize,
    summarize_blocks as summarize_blocks,
    wilson_interval as wilson_interval,
)
from jaxnav.sim._observe import (
    Observation as Observation,
    ObstacleTerm as ObstacleTerm,
    observe as observe,
    obstacle_sum as obstacle_sum,
)
from jaxnav.sim._options import KernelOptions as KernelOptions
from jaxnav.sim._robots import (
    ARM_BASE as ARM_BASE,
    ARM_R1 as ARM_R1,
    ARM_R_MAX as ARM_R_MAX,
    PointMass as PointMass,
    Reach as Reach,
    Robot as Robot,
    RPArm as RPArm,
    Scene as Scene,
    cartesian_velocity as cartesian_velocity,
    vector_field as vector_field,
)
from jaxnav.sim._solver import EULER as EULER, RK4 as RK4, ButcherTableau as ButcherTableau, rk_step as rk_step
from jaxnav.sim._status import (
    Status as Status,
)
from jaxnav.sim._workspace import (
    Workspace as Workspace,
    WorkspaceConfig as WorkspaceConfig,
    iter_workspaces as iter_workspaces,
    make_workspaces as make_workspaces,
    pad_obstacles as pad_obstacles,
    sample_shares as sample_shares,
    sample_workspaces as sample_workspaces,
)

__all__ = [
    "ARM_BASE",
    "ARM_R1",
    "ARM_R_MAX",
    "EPISODE_FIELDS",
    "LYAPUNOV_TOL",
    "APFController",
    "ButcherTableau",
    "EULER",
    "Episodes",
    "KernelOptions",
    "Observation",
    "ObstacleTerm",
    "PointMass",
    "RK4",
    "RPArm",
    "Reach",
    "Robot",
    "RolloutOutput",
    "Scene",
    "SimConfig",
    "Status",
    "StraightController",
    "Summary",
    "TeacherController",
    "Workspace",
    "WorkspaceConfig",
    "batch_mesh",
    "cartesian_velocity",
    "check_step_length",
    "final_episode",
    "horizon_steps",
    "iter_workspaces",
    "largest_safe_dt",
    "make_workspaces",
    "observe",
    "obstacle_sum",
    "obstacle_free_time",
    "pad_obstacles",
    "rk_step",
    "rollout",
    "rollout_episode",
    "sample_shares",
    "sample_workspaces",
    "saved_instants",
    "strong_leaves",
    "summarize",
    "summarize_blocks",
    "trajectory_bytes",
    "vector_field",
    "wilson_interval",
]
