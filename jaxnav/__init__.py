"""jaxnav: a differentiable, batched JAX simulator of a neural navigation controller."""

from jaxnav.config import SimConfig, horizon_steps, obstacle_free_time
from jaxnav.controllers import APFController, StraightController, TeacherController, strong_leaves
from jaxnav.data import Dataset, load_dataset, paper_demonstrations, save_dataset, teacher_demonstrations
from jaxnav.errors import JaxnavError
from jaxnav.evaluate import evaluate, evaluate_arrays
from jaxnav.finetune import FinetuneConfig  # the function stays `jaxnav.finetune.finetune`: the module keeps its name
from jaxnav.integrate import RolloutOutput, final_episode, rollout, rollout_episode
from jaxnav.metrics import Episodes, Summary, summarize, wilson_interval
from jaxnav.mlp import MLPController
from jaxnav.netfile import load_mlp, save_mlp
from jaxnav.nn import Net, init_mlp, mlp_apply
from jaxnav.observe import Observation, observe
from jaxnav.record import SliderRecorder
from jaxnav.resume import evaluate_resumable
from jaxnav.robots import PointMass, RPArm
from jaxnav.solver import EULER, RK4, ButcherTableau, rk_step
from jaxnav.status import Status
from jaxnav.suites import SUITES, Suite, evaluate_suite, paired_sign_test, sample_suite
from jaxnav.sweep import SweepResult, sweep
from jaxnav.train import TrainConfig, evaluate_networks, train_controller, train_networks
from jaxnav.workspace import (
    Workspace,
    WorkspaceConfig,
    make_workspaces,
    pad_obstacles,
    sample_shares,
    sample_workspaces,
)

__version__ = "0.1.0"
