"""The public facade: every name the README and the docs use is importable from `jaxnav`."""

import jaxnav

PUBLIC = (
    "make_workspaces sample_workspaces WorkspaceConfig Workspace SimConfig horizon_steps rollout evaluate "
    "TeacherController APFController StraightController MLPController RPArm PointMass Status Summary Episodes "
    "JaxnavError RK4 ButcherTableau rk_step sweep evaluate_resumable teacher_demonstrations paper_demonstrations "
    "Dataset save_dataset load_dataset TrainConfig train_networks train_controller evaluate_networks save_mlp "
    "load_mlp SliderRecorder init_mlp mlp_apply FinetuneConfig"
).split()


def test_public_names_are_exported():
    missing = [n for n in PUBLIC if not hasattr(jaxnav, n)]
    assert not missing, f"missing from jaxnav/__init__.py: {missing}"


def test_submodules_are_not_shadowed():
    import jaxnav.finetune

    assert hasattr(jaxnav.finetune, "FinetuneConfig") and callable(jaxnav.finetune.finetune)
