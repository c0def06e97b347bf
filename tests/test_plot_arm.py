"""The RP arm's Fig. 8-9 figure and the Fig. 9 scenarios.

One rollout of each controller over the three scenarios at once (`B = 3`) is shared by
the tests, so the module compiles two rollouts.
"""

from __future__ import annotations

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest
from _cli import run

import jaxnav
from jaxnav import paper, viz as plot
from jaxnav.runs import _io as io
from jaxnav.sim._status import Status
from jaxnav.viz import _style as viz_style

CFG = jaxnav.SimConfig(dt=0.1, v0=3.0, d_max=2.0, robot_radius=0.25, target_radius=1.0, save_every=5)
ARM = jaxnav.RPArm(r1=5.0, r_max=30.0, base=(0.0, 0.0))


@pytest.fixture(scope="module")
def fig9():
    """The scenarios as one batch, a horizon of twice the slowest t*, and both rollouts."""
    ws = paper.fig9_workspaces(CFG)
    cfg = CFG.replace(steps=jaxnav.horizon_steps(ws, CFG, factor=2.0))
    teacher = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg, robot=ARM)
    straight = jaxnav.rollout(ws, jaxnav.StraightController(), cfg, robot=ARM)
    return ws, cfg, teacher, straight


def _check_png(path, min_bytes: int = 20_000, min_shape=(300, 400)):
    assert path.exists() and path.stat().st_size > min_bytes
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= min_shape[0] and img.shape[1] >= min_shape[1]
    assert img[..., :3].std() > 0.05  # not a blank canvas
    return img


def _fk(joints):
    """Forward kinematics written out here, independently of the library: elbow, gripper."""
    r, psi = joints[..., 0], joints[..., 1]
    u = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    base = np.asarray(ARM.base)
    return base + ARM.r1 * u, base + (ARM.r1 + r)[..., None] * u


# ----------------------------------------------------------------------------- scenarios


def test_fig9_data_is_the_papers_arm_and_reachable():
    assert paper.FIG9_ARM == dict(r1=5.0, r_max=30.0, base=(0.0, 0.0))
    assert paper.fig9_arm() == ARM == jaxnav.RPArm()  # the CLI's default arm
    assert list(paper.FIG9) == ["fig9a", "fig9b", "fig9c"]
    for s in paper.FIG9.values():
        for p in (s["start"], s["target"]):
            assert 5.0 + CFG.robot_radius < np.hypot(*p) < 35.0
    scenarios = paper.fig9_scenarios(CFG)
    assert set(scenarios) == set(paper.FIG9)
    assert all(sc.workspace.batch_size == 1 for sc in scenarios.values())
    for sc in scenarios.values():
        # Each scenario's documented data ends up in its workspace.
        np.testing.assert_allclose(np.asarray(sc.workspace.start)[0], sc.start)
        np.testing.assert_allclose(np.asarray(sc.workspace.target)[0], sc.target)
        k = len(sc.obstacles)
        np.testing.assert_allclose(np.asarray(sc.workspace.radii)[0, :k], [o[2] for o in sc.obstacles])
    assert paper.fig9_workspaces(CFG).batch_size == 3


def test_teacher_reaches_every_target_and_straight_collides(fig9):
    _, _, teacher, straight = fig9
    assert [Status(int(s)) for s in teacher.status] == [Status.REACHED] * 3
    assert [Status(int(s)) for s in straight.status] == [Status.COLLIDED] * 3
    j = np.asarray(teacher.joints)
    assert np.all(j[..., 0] >= 0) and np.all(j[..., 0] <= ARM.r_max)  # within the stroke all along
    assert np.all(np.asarray(teacher.min_clearance) > 0)


def test_fig9a_straight_path_hits_the_singularity_disk(fig9):
    """In fig9a the straight gripper path runs into the artificial obstacle, not a real one."""
    ws, _, _, straight = fig9
    n = viz_style.valid_steps(straight, 0)
    end = np.asarray(straight.positions)[0, n - 1]
    rho = np.linalg.norm(end - np.asarray(ARM.base))
    assert rho - ARM.r1 - CFG.robot_radius < 0.2
    mask = np.asarray(ws.mask)[0]
    real = np.linalg.norm(np.asarray(ws.centers)[0][mask] - end, axis=-1) - np.asarray(ws.radii)[0][mask]
    assert real.min() > 1.0


# ----------------------------------------------------------------------------- the figure


def test_links_are_the_forward_kinematics_of_the_saved_joints(fig9):
    ws, cfg, teacher, _ = fig9
    for index in range(3):
        fig, ax = plt.subplots()
        plot.plot_arm(ws, teacher, ARM, cfg, index=index, instants=5, ax=ax)
        ks = plot.arm_instants(teacher, index, 5)
        lines = {ln.get_gid(): ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("arm-")}
        assert len(lines) == 2 * len(ks) and len(ks) == 5
        joints = np.asarray(teacher.joints)[index]
        elbow, grip = _fk(joints[ks])
        alphas = []
        for j, k in enumerate(ks):
            rev = lines[f"arm-revolute-{k}"].get_xydata()
            pri = lines[f"arm-prismatic-{k}"].get_xydata()
            np.testing.assert_allclose(rev[0], ARM.base, atol=1e-12)
            np.testing.assert_allclose(rev[1], elbow[j], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(pri[0], elbow[j], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(pri[1], grip[j], rtol=1e-6, atol=1e-6)
            # ... and the gripper the links point to is the saved gripper position.
            np.testing.assert_allclose(pri[1], np.asarray(teacher.positions)[index, k], atol=2e-4)
            np.testing.assert_allclose(np.linalg.norm(rev[1] - rev[0]), ARM.r1, rtol=1e-6)
            np.testing.assert_allclose(np.linalg.norm(pri[1] - pri[0]), joints[k, 0], rtol=1e-5, atol=1e-6)
            alphas.append(lines[f"arm-revolute-{k}"].get_alpha())
        assert alphas == sorted(alphas) and alphas[0] < alphas[-1] == 1.0  # fading: faint early, opaque last
        disk = [p for p in ax.patches if p.get_gid() == "arm-singularity"]
        assert len(disk) == 1 and disk[0].get_radius() == ARM.r1 and disk[0].get_hatch()
        plt.close(fig)


def test_arm_instants_spaced_along_the_path(fig9):
    _, _, teacher, _ = fig9
    n = viz_style.valid_steps(teacher, 1)
    ks = plot.arm_instants(teacher, 1, 6)
    assert ks[0] == 0 and ks[-1] == n - 1 and ks == sorted(set(ks)) and len(ks) == 6
    p = np.asarray(teacher.positions)[1, :n]
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    gaps = np.diff(s[ks])
    assert gaps.max() < 1.5 * gaps.min()  # equal path lengths, not equal times
    assert plot.arm_instants(teacher, 1, 1) == [n - 1]


def test_plot_joints_are_the_saved_joints(fig9):
    _, _, teacher, _ = fig9
    fig, (ax_r, ax_p) = plt.subplots(2, 1)
    plot.plot_joints({"teacher": teacher}, 2, (ax_r, ax_p), arm=ARM)
    n = viz_style.valid_steps(teacher, 2)
    r_line, p_line = ax_r.get_lines()[0], ax_p.get_lines()[0]
    np.testing.assert_array_equal(r_line.get_xdata(), np.asarray(teacher.times)[:n])
    np.testing.assert_array_equal(r_line.get_ydata(), np.asarray(teacher.joints)[2, :n, 0])
    np.testing.assert_array_equal(p_line.get_ydata(), np.asarray(teacher.joints)[2, :n, 1])
    plt.close(fig)


def test_arm_figures_are_nontrivial_pngs(fig9, tmp_path):
    ws, cfg, teacher, straight = fig9
    fig = plot.arm_figure(ws, {"teacher": teacher, "straight": straight}, ARM, cfg, index=1, title="fig9b")
    io.save_figure(fig, tmp_path / "fig9b.png")
    plt.close(fig)
    _check_png(tmp_path / "fig9b.png", min_bytes=60_000, min_shape=(600, 1200))
    fig = plot.arm_grid_figure(ws, teacher, ARM, cfg, title="grid")
    io.save_figure(fig, tmp_path / "grid.png")
    plt.close(fig)
    _check_png(tmp_path / "grid.png", min_bytes=60_000, min_shape=(800, 800))


def test_point_mass_rollout_is_refused(fig9):
    ws, cfg, _, _ = fig9
    fake = jaxnav.RolloutOutput(**{**fig9[2]._asdict(), "joints": None})
    with pytest.raises(jaxnav.JaxnavError, match="no joints"):
        plot.plot_arm(ws, fake, ARM, cfg)


# ----------------------------------------------------------------------------- the command line


def test_cli_plot_fig9_scenario(tmp_path, capsys):
    out = tmp_path / "fig9c.png"
    code, _, err = run(
        ["plot", "--scenario", "fig9c", "--controller", "teacher", "--save-every", "5", "--out", out], capsys
    )
    assert code == 0, err
    assert "teacher: reached 1" in err
    _check_png(out, min_bytes=60_000, min_shape=(600, 1200))


def test_cli_plot_sampled_arm_workspaces(fig9, tmp_path, capsys):
    # The shapes of the fixture's teacher rollout (B = 3, K = 6, its steps, save_every 5): no new rollout kernel.
    out = tmp_path / "arm.png"
    steps = fig9[1].steps
    argv = ["plot", "--robot", "arm", "--seed", "2", "--n", "3", "--obstacles", "6:6", "--steps", steps]
    code, _, err = run([*argv, "--save-every", "5", "--instants", "3", "--out", out], capsys)
    assert code == 0, err
    assert err.startswith("jaxnav: teacher: ")  # the statuses, then the file written
    _check_png(out, min_bytes=40_000)


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--scenario", "fig9a", "--robot", "point"], "for the arm"),
        (["--scenario", "fig7a", "--instants", "3"], "--instants"),
        (["--scenario", "fig9a", "--instants", "0"], "--instants"),
        (["--scenario", "fig9b", "--r1", "30"], "singularity"),
    ],
)
def test_cli_plot_arm_bad_arguments(argv, match, tmp_path, capsys):
    code, _, err = run(["plot", *argv, "--out", tmp_path / "x.png"], capsys)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("jaxnav: error: ") and match in err
    assert not (tmp_path / "x.png").exists()
