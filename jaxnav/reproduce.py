"""The main job: re-create the paper's results and our Monte Carlo tables end to end.

`jaxnav reproduce --out DIR` makes teacher data (the paper's ten-workspace preset
and a large one), trains ANN1 and ANN2, evaluates the teacher, the MLP and APF
on fresh workspaces for the point mass and the RP arm, draws the paper's Fig. 7
and Fig. 9 style scenarios, checks Lemma 1, Claims 1-3 and Theorem 1
numerically, and writes `DIR/report.md`, `DIR/results.json`, CSV tables and PNG
figures. Every number in `results.json` is a function of the seed alone
(timings are kept apart, in `timings.json`), so a rerun reproduces it exactly.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav import data, plot
from jaxnav.config import SimConfig, horizon_steps
from jaxnav.controllers import APFController, StraightController, TeacherController
from jaxnav.evaluate import evaluate
from jaxnav.io import save_figure, write_csv, write_json
from jaxnav.metrics import Summary
from jaxnav.netfile import save_mlp
from jaxnav.robots import RPArm
from jaxnav.train import TrainConfig, evaluate_networks, history_rows, plot_history, save_history, train_controller
from jaxnav.workspace import WorkspaceConfig, make_workspaces, sample_workspaces


@dataclasses.dataclass(frozen=True)
class Preset:
    """Sizes of one reproduction run."""

    n_eval: int  # fresh workspaces per controller and robot
    n_teach: int  # workspaces of the large demonstration set
    width: int  # hidden width of both networks
    epochs: int
    batch_size: int
    encoding: str
    horizon_factor: float  # evaluation horizon in units of the slowest obstacle-free t*
    n_claims: int  # obstacle-free episodes for the claims
    paper_epochs: int  # epochs for the networks trained on the paper's ten workspaces


PRESETS = {
    "quick": Preset(
        n_eval=1000,
        n_teach=256,
        width=32,
        epochs=10,
        batch_size=256,
        encoding="relative",
        horizon_factor=1.5,
        n_claims=64,
        paper_epochs=60,
    ),
    "default": Preset(
        n_eval=10_000,
        n_teach=1024,
        width=32,
        epochs=20,
        batch_size=256,
        encoding="relative",
        horizon_factor=1.5,
        n_claims=256,
        paper_epochs=300,
    ),
    "full": Preset(
        n_eval=100_000,
        n_teach=4096,
        width=64,
        epochs=30,
        batch_size=512,
        encoding="relative",
        horizon_factor=3.0,
        n_claims=1024,
        paper_epochs=300,
    ),
}

SUMMARY_COLUMNS = (
    "success_rate",
    "collision_rate",
    "out_of_bounds_rate",
    "joint_limit_rate",
    "timeout_rate",
    "numerical_rate",
    "time_ratio_median",
    "path_length_ratio_median",
    "min_clearance_median",
    "lyapunov_monotone_rate",
)


class _Log:
    """Stage lines with elapsed times; `lane(name)` gives a prefixed view for one lane."""

    def __init__(self, stream=None, parent=None, prefix: str = ""):
        self.stream = stream or (parent.stream if parent else sys.stderr)
        self.t0 = parent.t0 if parent else time.perf_counter()
        self.timings = parent.timings if parent else {}
        self.prefix = prefix
        self._stage = None
        self._lock = parent._lock if parent else threading.Lock()

    def lane(self, name: str) -> _Log:
        return _Log(parent=self, prefix=f"{name}: ")

    def stage(self, name: str):
        now = time.perf_counter()
        with self._lock:
            if self._stage is not None:
                self.timings[self.prefix + self._stage] = round(now - self._t_stage, 2)
            self._stage, self._t_stage = name, now
            if name:
                print(f"reproduce: [{now - self.t0:6.1f} s] {self.prefix}{name}", file=self.stream, flush=True)

    def __call__(self, msg: str):
        with self._lock:
            print(f"reproduce:            {self.prefix}{msg}", file=self.stream, flush=True)


def _row(name: str, s: Summary) -> dict:
    d = s.to_dict()
    row = {"controller": name, "n": d["n"]}
    for k in SUMMARY_COLUMNS:
        row[k] = d[k]
        ci = k.replace("_rate", "_ci95")
        if k.endswith("_rate") and ci in d:
            row[ci] = d[ci]
    return row


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.2f}"


def _num(x, fmt=".3f") -> str:
    return "—" if x is None else format(x, fmt)


def _table(rows: list, robot: bool = False) -> str:
    head = ["controller", "n", "success % [95 % CI]", "collision % [95 % CI]", "out of bounds %"]
    if robot:
        head.append("joint limit %")
    head += ["timeout %", "time ratio", "path ratio", "median min clearance", "L monotone %"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [
            r["controller"],
            str(r["n"]),
            f"{_pct(r['success_rate'])} [{_pct(r['success_ci95'][0])}, {_pct(r['success_ci95'][1])}]",
            f"{_pct(r['collision_rate'])} [{_pct(r['collision_ci95'][0])}, {_pct(r['collision_ci95'][1])}]",
            _pct(r["out_of_bounds_rate"]),
        ]
        if robot:
            cells.append(_pct(r["joint_limit_rate"]))
        cells += [
            _pct(r["timeout_rate"]),
            _num(r["time_ratio_median"]),
            _num(r["path_length_ratio_median"]),
            _num(r["min_clearance_median"]),
            _pct(r["lyapunov_monotone_rate"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _flat_rows(rows: list) -> list:
    out = []
    for r in rows:
        flat = {}
        for k, v in r.items():
            if isinstance(v, (list, tuple)):
                flat[k + "_lo"], flat[k + "_hi"] = v
            else:
                flat[k] = v
        out.append(flat)
    return out


# ----------------------------------------------------------------------------- claims


def _lyapunov_rate(ws1, cfg: SimConfig, positions):
    """`dL/dt = grad L . f` (by `jax.jvp`) and `eps` at saved positions `[S, 2]` of one teacher episode."""
    from jaxnav.integrate import episode_dynamics
    from jaxnav.robots import PointMass, cartesian_velocity

    ws1 = tuple(leaf[0] for leaf in ws1)
    scene = episode_dynamics(ws1, TeacherController(), cfg, PointMass()).scene  # as the rollout builds it
    target, d0 = scene.target, scene.d0

    def lyap(p):
        v = jnp.abs(scene.v0) * jnp.sum((target - p) ** 2) / d0**2
        return 0.5 * v**2

    def rate(p):
        vel, aux = cartesian_velocity(p, scene, TeacherController())
        return jax.jvp(lyap, (p,), (vel,))[1], aux.eps

    dl, eps = jax.vmap(rate)(positions)
    return np.asarray(dl, np.float64), np.asarray(eps, np.float64)


def check_claims(key, cfg: SimConfig, n: int, out: Path, log) -> dict:
    """Lemma 1, Claims 1-3 and Theorem 1 checked on obstacle-free and cluttered episodes."""
    import matplotlib.pyplot as plt

    ws_cfg = WorkspaceConfig(n_obstacles=(0, 0), target_radius=cfg.target_radius, robot_radius=cfg.robot_radius)
    ws = sample_workspaces(key, n, ws_cfg)
    steps = horizon_steps(ws, cfg.replace(save_every=1), 1.0, multiple=1)
    free = jaxnav.rollout(ws, StraightController(), cfg.replace(steps=steps, save_every=1))
    pos = np.asarray(free.positions, np.float64)
    s, p = np.asarray(ws.start, np.float64), np.asarray(ws.target, np.float64)
    t = np.asarray(free.times, np.float64)
    d0 = np.linalg.norm(p - s, axis=-1)
    ended = np.asarray(free.time)[:, None] >= t[None, :]  # instants before the target entry
    seg = (p - s) / d0[:, None]
    perp = np.abs(seg[:, None, 0] * (pos - s[:, None])[..., 1] - seg[:, None, 1] * (pos - s[:, None])[..., 0])
    lemma1 = float(np.max(np.where(ended, perp, 0.0) / d0[:, None]))
    d = np.linalg.norm(p[:, None] - pos, axis=-1)
    closed = d0[:, None] / (1 + abs(cfg.v0) * t[None, :] / d0[:, None])
    closed_err = float(np.max(np.where(ended, np.abs(d - closed) / d0[:, None], 0.0)))
    dd = np.diff(d, axis=1)
    run = ended[:, 1:]
    claim1 = bool(np.all(dd[run] < 0))
    v = abs(cfg.v0) * (d / d0[:, None]) ** 2
    claim2 = bool(np.all(np.diff(v, axis=1)[run] < 0))
    t_err = float(np.max(np.abs(np.asarray(free.time) - np.asarray(free.t_star)) / np.asarray(free.t_star)))

    # Claim 3: with a tiny target the robot keeps closing in and its speed goes to zero.
    tiny = cfg.replace(target_radius=1e-3, steps=20_000, save_every=100)
    one = make_workspaces(
        s[:1], p[:1], np.zeros((1, 0, 2)), np.zeros((1, 0)), robot_radius=cfg.robot_radius, target_radius=1e-3
    )
    long = jaxnav.rollout(one, StraightController(), tiny)
    d_long = np.linalg.norm(np.asarray(long.positions[0], np.float64) - p[0], axis=-1)
    t_long = np.asarray(long.times, np.float64)
    v_end = abs(cfg.v0) * (d_long[-1] / d0[0]) ** 2
    claim3 = bool(v_end / abs(cfg.v0) < 1e-3 and np.all(np.diff(d_long) <= 0))

    # Theorem 1 with obstacles: L' = -2 v^2 |v0| d cos(eps) / d0^2 (the paper omits cos(eps)).
    clutter = sample_workspaces(
        jax.random.fold_in(key, 1), 64, WorkspaceConfig(target_radius=cfg.target_radius, robot_radius=cfg.robot_radius)
    )
    c_steps = horizon_steps(clutter, cfg, 1.5, multiple=1)
    ro = jaxnav.rollout(clutter, TeacherController(), cfg.replace(steps=c_steps, save_every=1))
    cpos = np.asarray(ro.positions, np.float64)
    cp = np.asarray(clutter.target, np.float64)
    cd0 = np.linalg.norm(cp - np.asarray(clutter.start, np.float64), axis=-1)
    cd = np.linalg.norm(cp[:, None] - cpos, axis=-1)
    cv = abs(cfg.v0) * (cd / cd0[:, None]) ** 2
    L = 0.5 * cv**2
    ct = np.asarray(ro.times, np.float64)
    live = np.asarray(ro.time)[:, None] > ct[None, 1:]
    rise = np.diff(L, axis=1) / L[:, :1]
    theorem1_rate = float(np.mean(np.all(np.where(live, rise <= 1e-6, True), axis=1)))
    # dL/dt = grad L . f along the vector field (exact, by jvp) against the two closed forms.
    j = int(np.argmax(np.asarray(ro.max_abs_eps)))
    dl_exact, eps_j = _lyapunov_rate(clutter[j], cfg, ro.positions[j])
    d_j, v_j = cd[j], cv[j]
    with_cos = -2 * v_j**2 * abs(cfg.v0) * d_j * np.cos(eps_j) / cd0[j] ** 2
    without = -2 * v_j**2 * abs(cfg.v0) * d_j / cd0[j] ** 2
    lj = live[j]
    sel = np.concatenate([[True], lj]) & (np.abs(eps_j) > 0.1)
    scale = np.abs(without)[sel]
    err_with = float(np.max(np.abs(dl_exact - with_cos)[sel] / scale)) if scale.size else math.nan
    err_without = float(np.median(np.abs(dl_exact - without)[sel] / scale)) if scale.size else math.nan
    ct_j = ct

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    i = int(np.argmax(d0))
    m = ended[i]
    ax = axes[0, 0]
    ax.plot(t[m], d[i, m], lw=2, label="simulated d(t) (RK4)")
    ax.plot(t[m], closed[i, m], "k--", lw=1, label=r"closed form $d_0/(1+|v_0|t/d_0)$")
    ax.axhline(cfg.target_radius, color="tab:green", lw=1, ls=":", label="target radius")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance to target")
    ax.set_title(f"Claim 1 + closed form (max rel. error {closed_err:.1e})")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.semilogy(t_long, d_long, label="d(t)")
    ax.semilogy(t_long, abs(cfg.v0) * (d_long / d0[0]) ** 2, label="v(t)")
    ax.set_xlabel("t (s)")
    ax.set_title(f"Claim 3: v(T)/|v0| = {v_end / abs(cfg.v0):.1e} (tiny target)")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    for j in range(min(8, len(clutter.start))):
        live_j = np.asarray(ro.time)[j] >= ct
        ax.semilogy(ct[live_j], L[j, live_j], lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$L = v^2/2$")
    ax.set_title(f"Theorem 1: L non-increasing in {100 * theorem1_rate:.1f} % of episodes")
    ax = axes[1, 1]
    m_j = np.concatenate([[True], lj])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = dl_exact / without
    ax.plot(ct_j[m_j], ratio[m_j], lw=2.5, label=r"$\dot L_{\mathrm{exact}}$ / paper's $\dot L$ (jvp along f)")
    ax.plot(ct_j[m_j], np.cos(eps_j)[m_j], "k--", lw=1, label=r"$\cos\varepsilon$")
    ax.axhline(1.0, color="tab:red", ls=":", lw=1.5, label="paper's Theorem 1 (ratio 1)")
    ax.set_xlabel("t (s)")
    ax.set_ylim(-0.05, 1.1)
    ax.set_title(f"L' needs cos ε (max error with it {err_with:.1e})")
    ax.legend(fontsize=8)
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "claims.png")
    plt.close(fig)

    claims = {
        "lemma1_straight_line": {"held": lemma1 < 1e-4, "max_perpendicular_over_d0": lemma1, "episodes": n},
        "closed_form_distance": {"held": closed_err < 1e-3, "max_relative_error": closed_err},
        "entry_time_t_star": {"held": t_err < 1e-2, "max_relative_error": t_err},
        "claim1_distance_decreases": {"held": claim1},
        "claim2_speed_decreases": {"held": claim2},
        "claim3_stops_at_target": {
            "held": claim3,
            "final_speed_over_v0": v_end / abs(cfg.v0),
            "horizon_s": float(t_long[-1]),
        },
        "theorem1_lyapunov_with_obstacles": {
            "held": theorem1_rate > 0.99 and err_with < 1e-4,
            "monotone_rate": theorem1_rate,
            "max_rel_error_with_cos_eps": err_with,
            "median_rel_error_paper_formula_while_turning": err_without,
        },
    }
    for k, v in claims.items():
        log(f"{k}: {'held' if v['held'] else 'NOT held'}")
    return claims


# ----------------------------------------------------------------------------- main job


def reproduce(out_dir, preset: str = "default", seed: int = 0, progress: bool = True) -> dict:
    """Runs the whole reproduction and writes its folder.

    The work runs as tasks on two threads, since much of it is XLA compilation,
    which is single-threaded: the demonstrations and training (which then queue the
    MLPs' evaluations), the teacher's and APF's evaluations, the figure rollouts and
    the claims. Each task is deterministic and they share no mutable state, so the
    results do not depend on how the threads interleave.

    Args:
        out_dir: output directory (created).
        preset: "quick", "default" (about two minutes on a 2-core CPU) or "full".
        seed: the one seed every random draw derives from.
        progress: stage lines on stderr.

    Returns:
        The results dict written to `results.json`.
    """
    if preset not in PRESETS:
        raise jaxnav.JaxnavError(f"preset: unknown {preset!r}, expected one of {sorted(PRESETS)}")
    pr = PRESETS[preset]
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    log = _Log() if progress else _Log(stream=open("/dev/null", "w"))  # noqa: SIM115
    key = jax.random.key(seed)
    keys = dict(
        zip(("paper", "teach", "train", "eval", "arm", "claims"), (jax.random.fold_in(key, i) for i in range(6)))
    )
    cfg = SimConfig()
    ws_cfg = WorkspaceConfig(robot_radius=cfg.robot_radius, target_radius=cfg.target_radius)
    results = {
        "preset": dataclasses.asdict(pr),
        "seed": seed,
        "jaxnav_version": jaxnav.__version__,
        "sim_config": {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)},
        "workspace_config": dataclasses.asdict(ws_cfg),
    }
    arm = RPArm(r1=5.0, r_max=30.0, base=(0.0, 0.0))
    # The evaluation workspaces, drawn once and shared by both lanes.
    ws = sample_workspaces(keys["eval"], pr.n_eval, ws_cfg)
    ws_arm = sample_workspaces(keys["arm"], pr.n_eval, ws_cfg, arm=arm)
    evals = {
        "point": (ws, cfg.replace(steps=horizon_steps(ws, cfg, pr.horizon_factor, multiple=64), save_every=0), None),
        "arm": (
            ws_arm,
            cfg.replace(steps=horizon_steps(ws_arm, cfg, pr.horizon_factor, multiple=64), save_every=0),
            arm,
        ),
    }
    figs = _figure_setups(cfg)
    baselines = {"teacher": TeacherController(), "apf": APFController()}
    log.stage(f"{pr.n_eval:,} fresh workspaces per controller and robot; tasks on two threads")
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="jaxnav-reproduce") as pool:
        # The longest chain first: demonstrations, training, then the MLPs' tasks (queued by it).
        learned = pool.submit(_learn, pool, out, keys, cfg, ws_cfg, pr, preset, seed, evals, figs, log)
        base_rows = {
            (robot, name): pool.submit(_evaluate_one, name, ctl, evals[robot], robot, log)
            for robot in evals
            for name, ctl in baselines.items()
        }
        base_figs = pool.submit(_figure_rollouts, figs, baselines, log.lane("baselines"))
        claims = pool.submit(check_claims, keys["claims"], cfg, pr.n_claims, fig_dir, log.lane("claims"))
        learned = learned.result()
        rows = {k: f.result() for k, f in {**base_rows, **learned["rows"]}.items()}
        fig_outs = {fig: {**base_figs.result()[fig], **learned["figs"].result()[fig]} for fig in figs}
        claims = claims.result()
    log.stage("figures and report")
    results["data"] = learned["data"]
    results["training"] = learned["training"]
    order = ["teacher", *learned["names"], "apf"]
    for robot in evals:
        results["point_mass" if robot == "point" else "arm"] = {
            "steps": evals[robot][1].steps,
            "rows": [rows[(robot, n)] for n in order],
        }
    results["arm"].update(r1=arm.r1, r_max=arm.r_max, base=list(arm.base))
    plot_history(
        learned["history"],
        fig_dir / "training_loss.png",
        title=f"ANN1 + ANN2, width {pr.width}, {pr.encoding} encoding",
    )
    _draw_figures(out, figs, fig_outs, results)
    results["claims"] = claims
    write_csv(out / "point_mass.csv", _flat_rows(results["point_mass"]["rows"]))
    write_csv(out / "arm.csv", _flat_rows(results["arm"]["rows"]))
    write_json(out / "results.json", results)
    (out / "report.md").write_text(_report(results))
    log.stage("")
    write_json(out / "timings.json", {**log.timings, "total_s": round(time.perf_counter() - log.t0, 2)})
    if progress:
        print(f"reproduce: done in {time.perf_counter() - log.t0:.1f} s; open {out / 'report.md'}", file=sys.stderr)
    return results


def _learn(pool, out, keys, cfg, ws_cfg, pr, preset, seed, evals, figs, log) -> dict:
    """Demonstrations and training of ANN1 + ANN2; queues the MLPs' evaluations and figure rollouts."""
    log = log.lane("learned")
    log.stage(f"teacher demonstrations: paper preset (10 workspaces) and {pr.n_teach} workspaces")
    paper_ds = data.teacher_demonstrations(keys["paper"], 10, ws_config=ws_cfg, cfg=cfg)
    big_ds = data.teacher_demonstrations(keys["teach"], pr.n_teach, ws_config=ws_cfg, cfg=cfg)
    data.save_dataset(out / "teacher_paper10.npz", paper_ds)
    data.save_dataset(out / "teacher_large.npz", big_ds)
    log(f"{paper_ds.n:,} + {big_ds.n:,} samples")

    log.stage(f"training ANN1 + ANN2 (width {pr.width}, {pr.encoding} encoding, {pr.epochs} epochs)")
    tc = TrainConfig(epochs=pr.epochs, batch_size=pr.batch_size, seed=seed)
    train_ds, val_ds = data.split(big_ds, 0.2, key=keys["train"])
    rep = train_controller(train_ds, width=pr.width, encoding=pr.encoding, config=tc, val=val_ds)
    mlp = rep.controller
    save_mlp(out / "mlp.npz", mlp, {"preset": preset, "seed": seed})
    history = history_rows(rep.ann1, 0, "ANN1") + history_rows(rep.ann2, 0, "ANN2")
    save_history(history, out / "training_history.json", out / "training_history.csv")
    training = {"held_out": evaluate_networks(mlp, val_ds)}
    # The paper's own setting: ten workspaces, paper encoding.
    rep10 = train_controller(paper_ds, width=pr.width, encoding="paper", config=tc.replace(epochs=pr.paper_epochs))
    mlp10 = rep10.controller
    save_mlp(out / "mlp_paper10.npz", mlp10, {"preset": preset, "seed": seed})
    training["paper10_held_out"] = evaluate_networks(mlp10, val_ds)
    log.stage("")

    controllers = {f"mlp ({pr.encoding}, {pr.n_teach} ws)": mlp, "mlp (paper encoding, 10 ws)": mlp10}
    rows = {
        (robot, name): pool.submit(_evaluate_one, name, ctl, evals[robot], robot, log)
        for robot in evals
        for name, ctl in controllers.items()
    }
    return {
        "data": {"paper10": data.label_stats(paper_ds), "large": data.label_stats(big_ds)},
        "training": training,
        "history": history,
        "names": list(controllers),
        "rows": rows,
        "figs": pool.submit(_figure_rollouts, figs, {"mlp": mlp}, log),
    }


def _evaluate_one(name, ctl, setup, robot_name: str, log) -> dict:
    """One Monte Carlo evaluation, as a report row."""
    ws, ev_cfg, arm = setup
    log = log.lane(f"{robot_name}/{name}")
    log.stage("Monte Carlo")
    s = evaluate(ws, ctl, ev_cfg, robot=arm)
    rate = (
        f"collision {100 * s.collision_rate:.2f} %" if arm is None else f"joint limit {100 * s.joint_limit_rate:.2f} %"
    )
    log(f"success {100 * s.success_rate:.2f} %, {rate}")
    log.stage("")
    return _row(name, s)


def _figure_setups(cfg: SimConfig) -> dict:
    """Fig. 7 (point mass) and Fig. 9 (arm) scenarios: workspaces, config and robot."""
    setups = {}
    for fig_name, scen, ws, arm in (
        ("fig7", plot.fig7_scenarios(cfg), plot.fig7_workspaces(cfg), None),
        ("fig9", plot.fig9_scenarios(cfg), plot.fig9_workspaces(cfg), plot.fig9_arm()),
    ):
        c = cfg.replace(steps=horizon_steps(ws, cfg, 3.0, multiple=10), save_every=10)
        setups[fig_name] = (scen, ws, c, arm)
    return setups


def _figure_rollouts(figs: dict, controllers: dict, log) -> dict:
    log.stage(f"figure rollouts: {', '.join(controllers)}")
    outs = {
        fig: {label: jax.block_until_ready(jaxnav.rollout(ws, ctl, c, robot=arm)) for label, ctl in controllers.items()}
        for fig, (_, ws, c, arm) in figs.items()
    }
    log.stage("")
    return outs


def _draw_figures(out: Path, figs: dict, outs: dict, results: dict) -> None:
    """Draws the scenario figures (teacher, MLP, APF) and records each episode's status."""
    import matplotlib.pyplot as plt

    for fig_name, (scen, ws, c, arm) in figs.items():
        runs = {label: outs[fig_name][label] for label in ("teacher", "mlp", "apf")}
        results[fig_name] = {}
        for i, (name, sc) in enumerate(scen.items()):
            title = f"{name}: start {sc.start} → target {sc.target}"
            if arm is None:
                fig = plot.scenario_figure(ws, runs, c, index=i, title=title)
            else:
                fig = plot.arm_figure(ws, runs, arm, c, index=i, title=title)
            save_figure(fig, out / "figures" / f"{name}.png")
            plt.close(fig)
            results[fig_name][name] = {
                "start": list(sc.start),
                "target": list(sc.target),
                "obstacles": [list(o) for o in sc.obstacles],
                **{label: jaxnav.Status(int(o.status[i])).name for label, o in runs.items()},
            }


def _report(r: dict) -> str:
    pr = r["preset"]
    lines = [
        "# jaxnav reproduction report",
        "",
        f"Seed {r['seed']}, preset {pr}, jaxnav {r['jaxnav_version']}. Every number below is a function of the "
        "seed alone; rerunning the same command gives the same file.",
        "",
        "## The paper's claims, checked numerically",
        "",
        "| claim | held | evidence |",
        "|---|---|---|",
    ]
    for k, v in r["claims"].items():
        ev = ", ".join(f"{a} = {b:.3g}" if isinstance(b, float) else f"{a} = {b}" for a, b in v.items() if a != "held")
        lines.append(f"| {k} | {'yes' if v['held'] else '**no**'} | {ev} |")
    lines += ["", "![claims](figures/claims.png)", ""]
    lines += [
        f"## Point mass: {r['point_mass']['rows'][0]['n']:,} fresh workspaces (8 obstacles, 30 x 25), "
        f"{r['point_mass']['steps']} RK4 steps of {r['sim_config']['dt']} s",
        "",
        _table(r["point_mass"]["rows"]),
        "",
        f"## RP arm (r1 = {r['arm']['r1']}, r_max = {r['arm']['r_max']}, base {r['arm']['base']}): "
        f"{r['arm']['rows'][0]['n']:,} fresh workspaces",
        "",
        _table(r["arm"]["rows"], robot=True),
        "",
        "## Training",
        "",
        "Held-out samples of the large demonstration set:",
        "",
        "| networks trained on | ANN1 direction accuracy | ANN2 angle error (MAE of y2 * eps_max) |",
        "|---|---|---|",
    ]
    for name, key in (("large set", "held_out"), ("paper preset (10 workspaces, paper encoding)", "paper10_held_out")):
        m = r["training"][key]
        lines.append(f"| {name} | {_num(m['direction_accuracy'], '.4f')} | {_num(m['angle_mae_deg'], '.2f')} deg |")
    lines += ["", "![training loss](figures/training_loss.png)", "", "## Fig. 7 scenarios", ""]
    for name, v in r["fig7"].items():
        st = ", ".join(f"{k}: {s}" for k, s in v.items() if k not in ("start", "target", "obstacles"))
        lines += [
            f"**{name}**: start {v['start']} → target {v['target']}; obstacles (x, y, r) {v['obstacles']}. {st}.",
            "",
            f"![{name}](figures/{name}.png)",
            "",
        ]
    lines += ["## Fig. 9 arm scenarios", ""]
    for name, v in r.get("fig9", {}).items():
        st = ", ".join(f"{k}: {s}" for k, s in v.items() if k not in ("start", "target", "obstacles"))
        lines += [
            f"**{name}**: gripper start {v['start']} → target {v['target']}; obstacles (x, y, r) "
            f"{v['obstacles']}. {st}.",
            "",
            f"![{name}](figures/{name}.png)",
            "",
        ]
    lines += [
        "## Files",
        "",
        "`results.json` (everything above), `point_mass.csv`, `arm.csv`, `teacher_paper10.npz`, "
        "`teacher_large.npz`, `mlp.npz`, `mlp_paper10.npz`, `training_history.*`, `figures/`, "
        "`timings.json` (wall-clock times, which vary between runs).",
        "",
    ]
    return "\n".join(lines)
