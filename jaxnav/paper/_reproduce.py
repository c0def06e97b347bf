"""The main job: re-create the paper's results and our Monte Carlo tables end to end.

`jaxnav reproduce --out DIR` makes teacher data (the paper's ten-workspace preset
and a large one), trains ANN1 and ANN2, evaluates the teacher, the MLP and APF
on fresh workspaces for the point mass and the RP arm, draws the paper's Fig. 7
and Fig. 9 style scenarios, checks Lemma 1, Claims 1-3 and Theorem 1
numerically, shows where the paper's rules fail (a stall before a target near
an obstacle, Theorem 1's monotonicity and convergence rated apart, and the
hard-world suites of `jaxnav.runs`), and writes `DIR/report.md`,
`DIR/results.json`, CSV tables and PNG figures. Every number in `results.json`
is a function of the seed and of the fine-tuned network shipped in the package
(`FINETUNED_NETWORK`) alone (timings are kept apart, in `timings.json`), so a
rerun reproduces it exactly.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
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
from jaxnav.learn import _data as data
from jaxnav.learn._netfile import load_mlp, save_mlp
from jaxnav.learn._train import TrainConfig, evaluate_networks, history_rows, save_history, train_controller
from jaxnav.paper._scenarios import (
    STALL,
    fig7_scenarios,
    fig7_workspaces,
    fig9_arm,
    fig9_scenarios,
    fig9_workspaces,
    stall_world,
)
from jaxnav.runs._evaluate import evaluate
from jaxnav.runs._io import ResultsDir, run_info, save_figure, write_csv, write_json
from jaxnav.runs._suites import (
    SUITES,
    SuiteResult,
    evaluate_suite,
    get_suite,
    sample_suite,
    sign_test_table,
    suite_table,
)
from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._controllers import APFController, StraightController, TeacherController
from jaxnav.sim._metrics import LYAPUNOV_TOL, Summary
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import WorkspaceConfig, make_workspaces, sample_workspaces
from jaxnav.viz._arm import arm_figure
from jaxnav.viz._curves import plot_training_history
from jaxnav.viz._stall import stall_figure
from jaxnav.viz._workspace import scenario_figure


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
    n_suite: int  # test-split worlds per suite in "Where the paper's rules fail"
    suites: tuple[str, ...]  # the suites of that section, names from `jaxnav.SUITES`
    suite_paper10: bool  # the suite table also runs the MLP trained on the paper's ten workspaces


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
        n_suite=128,
        suites=("near-target",),
        suite_paper10=False,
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
        n_suite=256,
        suites=("near-target",),
        suite_paper10=False,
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
        n_suite=10_000,
        suites=tuple(SUITES),
        suite_paper10=True,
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
    dl, eps = _lyapunov_rate_jit(tuple(leaf[0] for leaf in ws1), cfg, positions)
    return np.asarray(dl, np.float64), np.asarray(eps, np.float64)


@jax.jit  # one program: run op by op, each of the controller's operations would compile one of its own
def _lyapunov_rate_jit(ws1: tuple, cfg: SimConfig, positions):
    from jaxnav.sim._integrate import episode_dynamics
    from jaxnav.sim._robots import PointMass, cartesian_velocity

    scene = episode_dynamics(ws1, TeacherController(), cfg, PointMass()).scene  # as the rollout builds it
    target, d0 = scene.target, scene.d0

    def lyap(p):
        v = jnp.abs(scene.v0) * jnp.sum((target - p) ** 2) / d0**2
        return 0.5 * v**2

    def rate(p):
        vel, aux = cartesian_velocity(p, scene, TeacherController())
        return jax.jvp(lyap, (p,), (vel,))[1], aux.eps

    return jax.vmap(rate)(positions)


def check_claims(key, cfg: SimConfig, n: int, out: Path, log) -> dict:
    """Lemma 1, Claims 1-3 and Theorem 1 checked on obstacle-free and cluttered episodes."""
    from jaxnav.viz._curves import claims_figure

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
    theorem1_rate = float(np.mean(np.all(np.where(live, rise <= LYAPUNOV_TOL, True), axis=1)))
    theorem1_reached = float(np.mean(np.asarray(ro.status) == Status.REACHED))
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

    i = int(np.argmax(d0))
    m = ended[i]
    m_j = np.concatenate([[True], lj])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = dl_exact / without
    live_runs = [np.asarray(ro.time)[j] >= ct for j in range(min(8, len(clutter.start)))]
    fig = claims_figure(
        closed_form=(t[m], d[i, m], closed[i, m]),
        target_radius=cfg.target_radius,
        closed_error=closed_err,
        tiny_target=(t_long, d_long, abs(cfg.v0) * (d_long / d0[0]) ** 2),
        speed_ratio=v_end / abs(cfg.v0),
        lyapunov=[(ct[live_j], L[j, live_j]) for j, live_j in enumerate(live_runs)],
        monotone_rate=theorem1_rate,
        rate_ratio=(ct_j[m_j], ratio[m_j], np.cos(eps_j)[m_j]),
        rate_error=err_with,
    )
    save_figure(fig, out / "claims.png")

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
            "reached_rate": theorem1_reached,
            "max_rel_error_with_cos_eps": err_with,
            "median_rel_error_paper_formula_while_turning": err_without,
        },
    }
    for k, v in claims.items():
        log(f"{k}: {'held' if v['held'] else 'NOT held'}")
    return claims


# ----------------------------------------------------------------------------- where the paper's rules fail

FINETUNED_NETWORK = "networks/mlp_aware_finetuned.npz"
"""The fine-tuned MLP shipped in the package (relative to `jaxnav/`): aware encoding, run with walls on.

Made by `experiments/finetune_walls.py`: imitation of the paper teacher, then
fine-tuning through rollouts with walls on the suites' train split, selected on
their val split."""

SUITE_HORIZON = 2.0
"""Horizon of the suite evaluations, in multiples of the slowest obstacle-free `t*` of a suite's worlds."""

SUITE_BASE = SimConfig(save_every=64)
"""The base settings of the suite evaluations: `SimConfig()`'s, with the horizon rounded up to a multiple of 64
steps (`horizon_steps` rounds to `save_every`; the evaluation itself saves nothing). 64 is the evaluation's
early-exit block, so the RK4 step is compiled once, for the blocks, and not a second time for a remainder loop."""

STALL_LABELS = {"paper teacher": TeacherController(), "target-aware teacher": TeacherController(target_aware=True)}
"""The controllers run on the stall world (walls off: the path stays 10 or more from every wall)."""


def finetuned_network_path():
    """The shipped network file `FINETUNED_NETWORK`, as a `Traversable` of the installed package."""
    return importlib.resources.files("jaxnav") / FINETUNED_NETWORK


def finetuned_mlp():
    """The shipped fine-tuned MLP and its file's SHA-256.

    Returns:
        `(controller, sha256)`: an `MLPController` with the "aware" encoding
        `(R, sin delta, cos delta, d)`, meant to run with `SimConfig(walls=True)`,
        and the hex digest of the file (recorded in `results.json`).
    """
    res = finetuned_network_path()
    with importlib.resources.as_file(res) as path:
        ctl = load_mlp(path)[0]
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return ctl, digest


def suite_entries(learned: dict, tuned) -> dict:
    """`{label: (controller, walls)}` of the suite table, in table order.

    Args:
        learned: `{label: MLPController}`, the networks reproduce trains (run with walls off).
        tuned: the fine-tuned MLP (`finetuned_mlp()[0]`, run with walls on).
    """
    return {
        "paper teacher": (TeacherController(), False),
        "improved teacher": (TeacherController(target_aware=True), True),
        **{label: (ctl, False) for label, ctl in learned.items()},
        "mlp fine-tuned (aware)": (tuned, True),
        "apf": (APFController(), False),
    }


def stall_rollouts(log=None) -> tuple:
    """The `STALL` world run by the paper's and the target-aware rules.

    Returns:
        `(ws, cfg, outs, facts)`: the world (`B = 1`), its `SimConfig` (positions
        saved every 10 steps), `{label: RolloutOutput}` for `STALL_LABELS` and the
        JSON-ready facts per label: status, time (s), final distance to the target
        centre, largest rise of `L` relative to `L(0)`, largest `|eps|` (rad) and the
        final `L = v^2/2` with `v = |v0| d^2 / d0^2`; also `L` on the target boundary `d = rT`.
    """
    if log is not None:
        log.stage("stall world: paper and target-aware rules")
    ws, cfg = stall_world()
    outs = {label: jax.block_until_ready(jaxnav.rollout(ws, ctl, cfg)) for label, ctl in STALL_LABELS.items()}
    d0 = float(np.linalg.norm(np.asarray(ws.target[0]) - np.asarray(ws.start[0])))
    v_edge = abs(float(cfg.v0)) * (float(cfg.target_radius) / d0) ** 2
    facts = {"world": {k: v for k, v in STALL.items() if k != "caption"}, "steps": cfg.steps, "dt": cfg.dt}
    facts["lyapunov_at_target_boundary"] = 0.5 * v_edge**2
    for label, o in outs.items():
        d_end = float(o.final_distance[0])
        facts[label] = {
            "status": Status(int(o.status[0])).name,
            "time": float(o.time[0]),
            "final_distance": d_end,
            "max_lyapunov_rise": float(o.max_lyapunov_rise[0]),
            "max_abs_eps": float(o.max_abs_eps[0]),
            "final_lyapunov": 0.5 * (abs(float(cfg.v0)) * (d_end / d0) ** 2) ** 2,
        }
    if log is not None:
        for label in outs:
            log(f"{label}: {facts[label]['status']} at d = {facts[label]['final_distance']:.3f}")
        log.stage("")
    return ws, cfg, outs, facts


def suite_part(label: str, entry: tuple, key, suites, n: int, log=None) -> tuple:
    """One controller on the test split of `suites`: `evaluate_suite` and Theorem 1's two rates.

    The suite table comes from `evaluate_suite` (`n` worlds per suite, horizon
    `SUITE_HORIZON`, settings `SUITE_BASE`). Theorem 1 is then rated on the same worlds under the same
    settings (the same compiled program, so only the run is repeated; the statuses
    must agree): "L non-increasing" is the share of finite episodes whose largest
    rise of `L = v^2/2` between steps is at most `LYAPUNOV_TOL` of `L(0)`, "L -> 0"
    the share that REACHED, "stalled" the share with `L` non-increasing that ended
    in TIMEOUT.

    Args:
        label: the controller's label.
        entry: `(controller, walls)`.
        key: the key of the suite worlds.
        suites: suite names.
        n: worlds per suite.
        log: a `_Log` lane, or None.

    Returns:
        `(SuiteResult, theorem1_rows, seconds)`: the result of this one entry,
        one dict per suite (`suite, version, controller, walls, n,
        lyapunov_nonincreasing_rate, reached_rate, stalled_rate, lyapunov_tol`) and
        the wall time of each suite's evaluation (s), by suite.

    Raises:
        JaxnavError: if the rerun's statuses differ from `evaluate_suite`'s.
    """
    if log is not None:
        log.stage(f"{len(suites)} suites x {n:,} test worlds")
    res = evaluate_suite(
        {label: entry}, suites=suites, n=n, key=key, split="test", horizon_factor=SUITE_HORIZON, base=SUITE_BASE
    )
    seconds = {r["suite"]: round(r.pop("seconds"), 2) for r in res.rows}
    ctl, walls = entry
    rows = []
    for name in suites:
        s = get_suite(name)
        ws = sample_suite(s, key, n, split="test")
        cfg = s.sim_config(SUITE_BASE).replace(steps=res.suites[name]["steps"], save_every=0, walls=walls)
        ep = evaluate(ws, ctl, cfg).episodes
        if not np.array_equal(ep.status.astype(np.int8), res.statuses[name][label]):
            raise jaxnav.JaxnavError(f"{name} / {label}: the Theorem 1 rerun's statuses differ from evaluate_suite's")
        finite = ep.status != Status.NUMERICAL
        flat = ep.max_lyapunov_rise <= LYAPUNOV_TOL
        rows.append(
            dict(
                suite=name,
                version=s.version,
                controller=label,
                walls=walls,
                n=int(ep.status.size),
                lyapunov_nonincreasing_rate=float(np.mean(flat[finite])) if finite.any() else math.nan,
                reached_rate=float(np.mean(ep.status == Status.REACHED)),
                stalled_rate=float(np.mean(flat & (ep.status == Status.TIMEOUT))),
                lyapunov_tol=LYAPUNOV_TOL,
            )
        )
    if log is not None:
        for r in rows:
            log(
                f"{r['suite']}: success {100 * r['reached_rate']:.1f} %, "
                f"L non-increasing {100 * r['lyapunov_nonincreasing_rate']:.1f} %"
            )
        log.stage("")
    return res, rows, seconds


def merge_suite_parts(parts: list) -> SuiteResult:
    """One `SuiteResult` from per-controller results on the same worlds, rows in suite then part order."""
    first = parts[0]
    names = list(first.suites)
    rows = [r for name in names for p in parts for r in p.rows if r["suite"] == name]
    statuses = {name: {k: v for p in parts for k, v in p.statuses[name].items()} for name in names}
    return SuiteResult(rows, statuses, first.suites, first.split, first.horizon_factor)


SIGN_TEST_PAIRS = (
    ("paper teacher", "improved teacher"),
    ("improved teacher", "mlp fine-tuned (aware)"),
)
"""Pairs of the report's sign-test table; reproduce's own MLPs are paired with the fine-tuned one too."""


def rules_fail_results(stall: dict, merged: SuiteResult, theorem1: list, n: int, key_info: dict, network: str) -> dict:
    """The JSON-ready results of "Where the paper's rules fail" (no per-episode statuses, no timings).

    Args:
        stall: the facts of `stall_rollouts`.
        merged: the suite results of every controller (`merge_suite_parts`), rows without `seconds`.
        theorem1: the Theorem 1 rows of `suite_part`, in suite then controller order.
        n: worlds per suite.
        key_info: how the suite key derives from the seed (JSON-ready).
        network: the SHA-256 of the shipped fine-tuned network.

    Returns:
        `{"stall": stall, "suites": {...}}`, the suites part with `n`, `split`,
        `horizon_factor`, `key`, `finetuned_network` (path and SHA-256), `params`
        (each suite's settings and steps), `rows` (the suite table), `theorem1` and
        `sign_tests` (the pairs of `SIGN_TEST_PAIRS`, and each of reproduce's MLPs
        against the fine-tuned one).
    """
    labels = merged.labels
    pairs = list(SIGN_TEST_PAIRS) + [(a, "mlp fine-tuned (aware)") for a in labels if a.startswith("mlp (")]
    tests = []
    for name in merged.suites:
        for a, b in pairs:
            if a in labels and b in labels:
                t = merged.sign_test(name, a, b)
                tests.append(dict(suite=name, a=a, b=b, **t._asdict()))
    return {
        "stall": stall,
        "suites": {
            "n": n,
            "split": merged.split,
            "horizon_factor": merged.horizon_factor,
            "key": key_info,
            "finetuned_network": {"path": f"jaxnav/{FINETUNED_NETWORK}", "sha256": network},
            "params": merged.suites,
            "rows": merged.rows,
            "theorem1": theorem1,
            "sign_tests": tests,
        },
    }


def _theorem1_table(rows: list) -> str:
    head = ["suite", "controller", "walls", "n", "L non-increasing %", "L → 0 (reached) %", "stalled %"]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---|--:|--:|--:|--:|"]
    for r in rows:
        cells = [f"{r['suite']} v{r['version']}", r["controller"], "yes" if r["walls"] else "no", f"{r['n']:,}"]
        cells += [_pct(r["lyapunov_nonincreasing_rate"]), _pct(r["reached_rate"]), _pct(r["stalled_rate"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def rules_fail_report(r: dict) -> list:
    """The report's section "Where the paper's rules fail", as markdown lines, from `rules_fail_results`."""
    st, su = r["stall"], r["suites"]
    w = st["world"]
    paper, aware = st["paper teacher"], st["target-aware teacher"]
    obs = ", ".join(f"({x:g}, {y:g}) of radius {rad:g}" for x, y, rad in w["obstacles"])
    near = {x["controller"]: x for x in su["theorem1"] if x["suite"] == "near-target"}
    counter = ""
    if "paper teacher" in near:
        x = near["paper teacher"]
        counter = (
            f" On `near-target` the paper teacher keeps `L` non-increasing in {_pct(x['lyapunov_nonincreasing_rate'])} "
            f"% of the episodes but reaches the target in only {_pct(x['reached_rate'])} %: in "
            f"{_pct(x['stalled_rate'])} % `L` never rose and the episode still timed out, short of the target, "
            "which is the stall above on random worlds."
        )
    suites = ", ".join(f"`{name}`" for name in su["params"])
    mlps = ", ".join(f"`{x}`" for x in dict.fromkeys(row["controller"] for row in su["rows"]) if x.startswith("mlp ("))
    lines = [
        "## Where the paper's rules fail",
        "",
        "### A stall before a target near an obstacle",
        "",
        f"A hand-built world (`jaxnav.paper.STALL`): start ({w['start'][0]:g}, {w['start'][1]:g}), target "
        f"({w['target'][0]:g}, {w['target'][1]:g}) of radius {w['target_radius']:g}, one disk {obs}, robot radius "
        f"{w['robot_radius']:g}, `v0` = {w['v0']:g}, {st['steps']:,} RK4 steps of {st['dt']:g} s "
        f"(`horizon_steps(ws, cfg, factor={w['horizon_factor']:g})`). The paper's rules end in "
        f"{paper['status']} at d = {paper['final_distance']:.2f} from the target centre, outside the target disk. "
        "The disk lies beyond the target on the straight path, so once its clearance `R` falls below `d_max` Rule 2 "
        "turns the robot away from it although the target is nearer; the robot heads straight at the disk, so "
        f"the turn is the largest, `|eps|` = {paper['max_abs_eps']:.4f} (pi/2), and the approach rate "
        "`d' = -v cos(eps)` is zero. The robot settles on the circle `R = d_max` and `L = v^2/2` (eq. (2): "
        f"`v = v0 d^2 / d0^2`) stays flat at {paper['final_lyapunov']:.2e}, above its value "
        f"{st['lyapunov_at_target_boundary']:.2e} on the target boundary: it never rose (largest step-to-step "
        f"change {paper['max_lyapunov_rise']:.1e} of L(0), tolerance {LYAPUNOV_TOL:g}), yet it does not go to zero. "
        f"The target-aware rules (`TeacherController(target_aware=True)`: turn only for an obstacle nearer than the "
        f"target, `R < d`) never turn here and end {aware['status']} at t = {aware['time']:.2f} s.",
        "",
        "![stall](figures/stall.png)",
        "",
        "### Theorem 1 in two halves",
        "",
        "Theorem 1 makes `L = v^2/2` a Lyapunov function: non-increasing along every path and tending to zero. The "
        "claims above check the first half. Here the halves are rated apart on the suite worlds below: "
        f'"L non-increasing" (the largest rise of `L` between steps at most {LYAPUNOV_TOL:g} of `L(0)`, '
        '`jaxnav.sim.LYAPUNOV_TOL`; finite episodes) and "L → 0 (reached)" (REACHED); "stalled" is the '
        f"share with `L` non-increasing that ended in TIMEOUT.{counter}",
        "",
        _theorem1_table(su["theorem1"]),
        "",
        "### The suites",
        "",
        f"{su['n']:,} worlds of the test split per suite ({suites}; `jaxnav.runs`), drawn with a key derived from "
        f"the seed, horizon {su['horizon_factor']:g} x the slowest obstacle-free `t*` of each suite (rounded up to a "
        "multiple of 64 steps). The paper "
        f"teacher and the MLP trained above ({mlps}) run as in the paper, walls off; the improved teacher is "
        "target-aware with walls on; `mlp fine-tuned (aware)` is the network shipped in the package "
        f"(`{su['finetuned_network']['path']}`, aware encoding, walls on), produced by "
        "`experiments/finetune_walls.py` (imitation of the paper teacher, then fine-tuning through rollouts with "
        "walls on the suites' train split, selected on their val split); APF runs walls off.",
        "",
        suite_table(su["rows"]),
        "",
        "Paired sign tests on the same worlds (successes of only A, of only B):",
        "",
        sign_test_table(su["sign_tests"]),
        "",
        "![suites](figures/suites.png)",
        "",
    ]
    return lines


# ----------------------------------------------------------------------------- main job


def reproduce(out_dir, preset: str = "default", seed: int = 0, progress: bool = True) -> dict:
    """Runs the whole reproduction and writes its folder.

    The work runs as tasks on two threads, since much of it is XLA compilation,
    which is single-threaded: the demonstrations and training (which then queue the
    MLPs' evaluations, including its suite evaluation), the teacher's and APF's
    evaluations, the figure rollouts, the claims, the stall world and one suite
    evaluation per other controller of "Where the paper's rules fail". Each task is
    deterministic and they share no mutable state, so the results do not depend on
    how the threads interleave.

    The folder is published as one unit (`ResultsDir`: its files, then `run.json`
    with their SHA-256 and the run id), so that a run killed midway leaves the
    previous complete folder, and a second run into it at the same time is refused.

    Args:
        out_dir: output directory (created), or a `ResultsDir` to write into and
            leave for its owner to publish.
        preset: "quick", "default" (about two minutes on a 2-core CPU) or "full".
        seed: the one seed every random draw derives from.
        progress: stage lines on stderr.

    Returns:
        The results dict, written to `results.json` with the run's `versions` block (`run_info`).
    """
    if preset not in PRESETS:
        raise jaxnav.JaxnavError(f"preset: unknown {preset!r}, expected one of {sorted(PRESETS)}")
    if not isinstance(out_dir, ResultsDir):
        with ResultsDir(out_dir, flag="out_dir") as unit:
            results = reproduce(unit, preset, seed, progress)
            unit.publish()
            return results
    pr = PRESETS[preset]
    out = out_dir.stage  # every file goes into the stage, published at once by the owner
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    log = _Log() if progress else _Log(stream=open("/dev/null", "w"))  # noqa: SIM115
    key = jax.random.key(seed)
    names = ("paper", "teach", "train", "eval", "arm", "claims", "suites")
    keys = dict(zip(names, (jax.random.fold_in(key, i) for i in range(len(names)))))
    cfg = SimConfig()
    ws_cfg = WorkspaceConfig(robot_radius=cfg.robot_radius, target_radius=cfg.target_radius)
    results = {
        "preset": dataclasses.asdict(pr),
        "seed": seed,
        "jaxnav_version": jaxnav.__version__,
        "sim_config": {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)},
        "workspace_config": dataclasses.asdict(ws_cfg),
    }
    arm = fig9_arm()  # the paper's arm, anchored at the corner origin
    # The evaluation workspaces, drawn once and shared by both lanes.
    ws = sample_workspaces(keys["eval"], pr.n_eval, ws_cfg)
    ws_arm = sample_workspaces(keys["arm"], pr.n_eval, ws_cfg, robot=arm)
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
    tuned, tuned_sha = finetuned_mlp()
    suite_base = suite_entries({}, tuned)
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
        learned = learned.result()  # training done, the MLPs' tasks queued
        # The section's other tasks queue behind them, the longest first, so that the short ones fill the end.
        suite_parts = {
            label: pool.submit(_suite_task, label, suite_base[label], keys["suites"], pr, log)
            for label in ("mlp fine-tuned (aware)", "apf", "paper teacher")
        }
        stall = pool.submit(stall_rollouts, log.lane("rules/stall"))
        suite_parts["improved teacher"] = pool.submit(
            _suite_task, "improved teacher", suite_base["improved teacher"], keys["suites"], pr, log
        )
        rows = {k: f.result() for k, f in {**base_rows, **learned["rows"]}.items()}
        fig_outs = {fig: {**base_figs.result()[fig], **learned["figs"].result()[fig]} for fig in figs}
        claims = claims.result()
        suite_parts.update(learned["suite_parts"])
        order = list(suite_entries(dict.fromkeys(learned["suite_names"]), tuned))
        suite_parts = [suite_parts[label].result() for label in order]
        stall = stall.result()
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
    plot_training_history(
        learned["history"],
        fig_dir / "training_loss.png",
        title=f"ANN1 + ANN2, width {pr.width}, {pr.encoding} encoding",
    )
    _draw_figures(out, figs, fig_outs, results)
    results["claims"] = claims
    merged = merge_suite_parts([p[0] for p in suite_parts])
    theorem1 = [row for p in suite_parts for row in p[1]]
    theorem1.sort(key=lambda row: list(merged.suites).index(row["suite"]))  # suite order, then entry order
    for label, (_, _, secs) in zip(merged.labels, suite_parts):
        for name, sec in secs.items():
            log.timings[f"rules/{label}: evaluate_suite {name}"] = sec
    key_info = {"seed": seed, "fold_in": names.index("suites")}
    results["rules_fail"] = rules_fail_results(stall[3], merged, theorem1, pr.n_suite, key_info, tuned_sha)
    stall_fig = stall_figure(
        stall[0], stall[2], stall[1], title="The paper's rules stall before a target near an obstacle"
    )
    save_figure(stall_fig, fig_dir / "stall.png")
    save_figure(merged.figure(title=f"{pr.n_suite:,} test worlds per suite"), fig_dir / "suites.png")
    write_csv(out / "suites.csv", merged.rows)
    write_csv(out / "theorem1_suites.csv", theorem1)
    write_json(out / "suites.json", {**merged.to_dict(), "theorem1": theorem1, "key": key_info})
    write_csv(out / "point_mass.csv", _flat_rows(results["point_mass"]["rows"]))
    write_csv(out / "arm.csv", _flat_rows(results["arm"]["rows"]))
    write_json(out / "results.json", {**results, "versions": run_info()})
    (out / "report.md").write_text(_report(results))
    log.stage("")
    section = sum(v for k, v in log.timings.items() if k.startswith("rules/") and ": evaluate_suite " not in k)
    timings = {**log.timings, "rules_fail_tasks_s": round(section, 2)}
    write_json(out / "timings.json", {**timings, "total_s": round(time.perf_counter() - log.t0, 2)})
    if progress:
        print(
            f"reproduce: done in {time.perf_counter() - log.t0:.1f} s; open {out_dir.path / 'report.md'}",
            file=sys.stderr,
        )
    return results


def _learn(pool, out, keys, cfg, ws_cfg, pr, preset, seed, evals, figs, log) -> dict:
    """Demonstrations and training of ANN1 + ANN2; queues the MLPs' evaluations, figure rollouts and suite runs."""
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
    fig_rollouts = pool.submit(_figure_rollouts, figs, {"mlp": mlp}, log)
    on_suites = list(controllers)[: 2 if pr.suite_paper10 else 1]
    suite_parts = {
        label: pool.submit(_suite_task, label, (controllers[label], False), keys["suites"], pr, log)
        for label in on_suites
    }
    return {
        "data": {"paper10": data.label_stats(paper_ds), "large": data.label_stats(big_ds)},
        "training": training,
        "history": history,
        "names": list(controllers),
        "suite_names": on_suites,
        "rows": rows,
        "figs": fig_rollouts,
        "suite_parts": suite_parts,
    }


def _suite_task(label, entry, key, pr, log) -> tuple:
    """`suite_part` on the preset's suites, logged on its own lane."""
    return suite_part(label, entry, key, pr.suites, pr.n_suite, log.lane(f"rules/{label}"))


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
        ("fig7", fig7_scenarios(cfg), fig7_workspaces(cfg), None),
        ("fig9", fig9_scenarios(cfg), fig9_workspaces(cfg), fig9_arm()),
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
    for fig_name, (scen, ws, c, arm) in figs.items():
        runs = {label: outs[fig_name][label] for label in ("teacher", "mlp", "apf")}
        results[fig_name] = {}
        for i, (name, sc) in enumerate(scen.items()):
            title = f"{name}: start {sc.start} → target {sc.target}"
            if arm is None:
                fig = scenario_figure(ws, runs, c, index=i, title=title)
            else:
                fig = arm_figure(ws, runs, arm, c, index=i, title=title)
            save_figure(fig, out / "figures" / f"{name}.png")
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
    lines += [
        "",
        "Theorem 1's row rates its two halves apart on 64 cluttered default worlds: `monotone_rate`, `L` "
        "non-increasing, which is what `held` checks, and `reached_rate`, `L -> 0` (REACHED). Where the second "
        'fails while the first holds, see "Where the paper\'s rules fail" below.',
        "",
        "![claims](figures/claims.png)",
        "",
    ]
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
    if "rules_fail" in r:
        lines += rules_fail_report(r["rules_fail"])
    lines += [
        "## Files",
        "",
        "`results.json` (everything above), `point_mass.csv`, `arm.csv`, `suites.csv` (the suite table), "
        "`theorem1_suites.csv` (Theorem 1's two rates per suite and controller), `suites.json` (both, with the "
        "sign tests and every episode's status), `teacher_paper10.npz`, `teacher_large.npz`, `mlp.npz`, "
        "`mlp_paper10.npz`, `training_history.*`, `figures/`, `timings.json` (wall-clock times, which vary "
        "between runs).",
        "",
    ]
    return "\n".join(lines)
