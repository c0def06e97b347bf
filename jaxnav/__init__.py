"""jaxnav: a differentiable, batched JAX simulator of a neural navigation controller."""

from jaxnav.config import SimConfig, horizon_steps, obstacle_free_time
from jaxnav.controllers import APFController, StraightController, TeacherController
from jaxnav.errors import JaxnavError
from jaxnav.evaluate import evaluate, evaluate_arrays
from jaxnav.integrate import RolloutOutput, final_episode, rollout, rollout_episode
from jaxnav.metrics import Episodes, Summary, summarize, wilson_interval
from jaxnav.observe import Observation, observe
from jaxnav.robots import PointMass, RPArm
from jaxnav.solver import EULER, RK4, ButcherTableau, rk_step
from jaxnav.status import Status
from jaxnav.workspace import (
    Workspace,
    WorkspaceConfig,
    make_workspaces,
    pad_obstacles,
    sample_shares,
    sample_workspaces,
)
from jaxnav.resume import evaluate_resumable
from jaxnav.sweep import SweepResult, sweep

__version__ = "0.1.0"
