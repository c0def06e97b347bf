"""Learning the controller: the small MLPs, their network files, teacher demonstrations, training
by backpropagation, fine-tuning through differentiable rollouts and the slider recorder.
"""

from jaxnav.learn._data import (
    Dataset as Dataset,
    load_dataset as load_dataset,
    paper_demonstrations as paper_demonstrations,
    save_dataset as save_dataset,
    teacher_demonstrations as teacher_demonstrations,
)
from jaxnav.learn._finetune import (
    FinetuneConfig as FinetuneConfig,
    FinetuneSetup as FinetuneSetup,
    batch_loss as batch_loss,
    episode_loss as episode_loss,
    finetune as finetune,
    hard_workspaces as hard_workspaces,
    prepare_finetune as prepare_finetune,
    tune_mask as tune_mask,
)
from jaxnav.learn._mlp import ENCODINGS as ENCODINGS, MLPController as MLPController, encode as encode
from jaxnav.learn._netfile import load_mlp as load_mlp, save_mlp as save_mlp
from jaxnav.learn._nn import Net as Net, init_mlp as init_mlp, mlp_apply as mlp_apply
from jaxnav.learn._record import (
    SliderRecorder as SliderRecorder,
)
from jaxnav.learn._train import (
    TrainConfig as TrainConfig,
    TrainReport as TrainReport,
    evaluate_networks as evaluate_networks,
    history_rows as history_rows,
    train_controller as train_controller,
    train_networks as train_networks,
)

__all__ = [
    "Dataset",
    "ENCODINGS",
    "FinetuneConfig",
    "FinetuneSetup",
    "MLPController",
    "Net",
    "SliderRecorder",
    "TrainConfig",
    "TrainReport",
    "batch_loss",
    "encode",
    "episode_loss",
    "evaluate_networks",
    "finetune",
    "hard_workspaces",
    "history_rows",
    "init_mlp",
    "load_dataset",
    "load_mlp",
    "mlp_apply",
    "paper_demonstrations",
    "prepare_finetune",
    "save_dataset",
    "save_mlp",
    "teacher_demonstrations",
    "train_controller",
    "train_networks",
    "tune_mask",
]
