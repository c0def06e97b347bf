"""The Fig. 6 training environment: a person steers the robot with a slider.

The paper records its demonstrations by hand: the point mass moves at low speed
under the velocity law of eq. (2), and a slider sets the turn angle `eps`
("Training the Network", Fig. 6). `SliderRecorder` rebuilds that window with
matplotlib: a timer advances one RK4 step of eq. (3) per tick with the slider's
`eps`, and every step is saved as a sample in the dataset format of
`jaxnav.learn` (the features of the position, and the person's turn as the
labels: direction `sign(eps)`, or 0 inside a small dead band around the
centre, and magnitude `|eps| / eps_max`).

Turn convention: `eps > 0` turns left (counter-clockwise). The paper's slider
text says moving the slider right *increases* eps and turns right, which
contradicts its own sign of eps (y axis up). Here the slider reads
as it looks: right = turn right = `eps < 0`, left = turn left = `eps > 0`; the
slider's value is the right-turn amount `s` in [-1, 1] and `eps = -s * eps_max`.

The class holds all its state in attributes and works under any matplotlib
backend, so a test can drive it headless under Agg: set the slider
(`set_slider`), call `step()`, then `save()`.

Unlike the figures of `jaxnav.viz`, which are plain `matplotlib.figure.Figure`
objects, the recorder uses pyplot: it needs an interactive window with a live
timer, widgets and key events, which only pyplot's figure manager gives. Without
`fig`, it makes its window with `pyplot.figure`, and `show()` runs pyplot's event
loop; it never changes the backend (it asks for an interactive one instead).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav.learn._data import LABELLED_FIELDS, Dataset, empty_dataset, features_at, save_dataset
from jaxnav.sim._config import SimConfig
from jaxnav.sim._controllers import TeacherController
from jaxnav.sim._observe import observe
from jaxnav.sim._solver import RK4, rk_step
from jaxnav.sim._workspace import Workspace, WorkspaceConfig, sample_workspaces

NONINTERACTIVE_BACKENDS = ("agg", "pdf", "ps", "svg", "pgf", "cairo", "template")


def _velocity(pos, eps, target, v0, d0):
    """Eq. (2)-(3) with a fixed `eps`: `v = |v0| d^2 / d0^2` along `theta + eps`."""
    to_t = target - pos
    d = jnp.sqrt(to_t[0] ** 2 + to_t[1] ** 2)
    u = to_t / d
    c, s = jnp.cos(eps), jnp.sin(eps)
    heading = jnp.stack([u[0] * c - u[1] * s, u[1] * c + u[0] * s])
    return jnp.abs(v0) * (d / d0) ** 2 * heading


@jax.jit
def _advance(pos, eps, ws1, d0, dt, cfg: SimConfig):
    """One RK4 step with a constant `eps`; returns the new position, its features and end flags."""
    start, target, centers, radii, mask, size = ws1
    new = rk_step(RK4, lambda p: _velocity(p, eps, target, cfg.v0, d0), pos, dt)
    obs = observe(new, target, centers, radii, mask, cfg.robot_radius, cfg.d_max)
    rt = cfg.robot_radius
    oob = jnp.any((new - rt < 0) | (new + rt > size))
    finite = jnp.all(jnp.isfinite(new))
    return new, obs.d, obs.R, oob | ~finite


_features_jit = jax.jit(features_at)


class SliderRecorder:
    """Records hand-steered demonstrations, one workspace after the other.

    Args:
        workspaces: the episodes to drive (default: `n_workspaces` random ones).
        cfg: simulation settings (`v0`, `d_max`, radii; default `SimConfig()`).
        out: where `save()` writes the dataset (optional).
        n_workspaces: how many random workspaces when `workspaces` is None
            (the paper recorded ten).
        seed: seed of the random workspaces.
        eps_max: the slider's full deflection, radians.
        dt: simulated seconds per step (default `cfg.dt / 2`: low speed).
        interval_ms: wall-clock milliseconds between timer ticks.
        max_steps: steps after which an episode counts as failed (TIMEOUT).
        deadband: slider deflections below this share of `eps_max` count as "no turn".
        keep_failed: keep the samples of episodes that collided, left the
            workspace or timed out (default: only successful demonstrations).
        fig: an existing matplotlib figure to draw in (default a new pyplot figure: the
            window needs pyplot's figure manager for its timer, widgets and key events).

    Attributes:
        episode: index of the current workspace.
        pos: current position `[2]` (NumPy).
        running: whether the timer advances the robot.
        done: True once every workspace has been driven.
        results: one status string per finished episode ("reached", "collided", ...).
    """

    def __init__(
        self,
        workspaces: Workspace | None = None,
        cfg: SimConfig | None = None,
        *,
        out=None,
        n_workspaces: int = 10,
        seed: int = 0,
        eps_max: float = math.pi / 2,
        dt: float | None = None,
        interval_ms: int = 50,
        max_steps: int = 20000,
        deadband: float = 0.02,
        keep_failed: bool = False,
        fig=None,
    ):
        self.cfg = cfg or SimConfig()
        self.cfg.validate()
        if workspaces is None:
            if int(n_workspaces) < 1:
                raise JaxnavError(f"n_workspaces: need at least 1, got {n_workspaces}")
            workspaces = sample_workspaces(jax.random.key(int(seed)), int(n_workspaces), WorkspaceConfig())
        if not isinstance(workspaces, Workspace):
            raise JaxnavError(f"workspaces: expected a jaxnav.Workspace, got {type(workspaces).__name__}")
        if not 0 < float(eps_max) <= math.pi:
            raise JaxnavError(f"eps_max: need 0 < eps_max <= pi, got {eps_max}")
        self.ws = workspaces
        self.out = out
        self.eps_max = float(eps_max)
        self.dt = float(self.cfg.dt) / 2 if dt is None else float(dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise JaxnavError(f"dt: need a positive step, got {dt}")
        self.interval_ms = int(interval_ms)
        self.max_steps = int(max_steps)
        self.deadband = float(deadband)
        self.keep_failed = bool(keep_failed)
        self.teacher = TeacherController(eps_max=self.eps_max)
        self._kept: list[Dataset] = []
        self.results: list[str] = []
        self.done = False
        self.running = True
        self._slider_value = 0.0
        self._build_figure(fig)
        self._start_episode(0)

    # --- state ---------------------------------------------------------------------

    @property
    def eps(self) -> float:
        """The turn angle the slider sets: `-s * eps_max` (slider right = turn right = eps < 0)."""
        return -self._slider_value * self.eps_max + 0.0  # + 0.0: no "-0"

    def labels(self, eps: float) -> tuple[float, float]:
        """`(direction, magnitude)` labels of a hand-set `eps`."""
        mag = abs(eps) / self.eps_max
        if mag < self.deadband:
            return 0.0, 0.0
        return float(np.sign(eps)), float(min(mag, 1.0))

    def _ws1(self, i: int) -> tuple:
        return tuple(leaf[i] for leaf in self.ws)

    def _start_episode(self, i: int) -> None:
        self.episode = i
        ws1 = self._ws1(i)
        self.pos = np.asarray(ws1[0], np.float32)
        self.d0 = float(np.linalg.norm(np.asarray(ws1[1]) - np.asarray(ws1[0])))
        self.steps = 0
        self._rows: list[dict] = []
        self._trail = [self.pos.copy()]
        self._draw_workspace()

    def _finish_episode(self, status: str) -> None:
        self.results.append(status)
        if self._rows and (status == "reached" or self.keep_failed):
            cols = {k: np.asarray([r[k] for r in self._rows], np.float32) for k in LABELLED_FIELDS}
            n = len(self._rows)
            self._kept.append(
                Dataset(
                    **cols,
                    episode=np.full(n, self.episode, np.int32),
                    step=np.arange(n, dtype=np.int32),
                )
            )
        if self.episode + 1 < self.ws.batch_size:
            self._start_episode(self.episode + 1)
        else:
            self.done = True
            self.running = False
            self._set_status(f"all {self.ws.batch_size} workspaces driven: {self.summary_text()}")
            if self.timer is not None:
                self.timer.stop()
            if self.out is not None:
                self.save()

    def step(self) -> str | None:
        """Advances one RK4 step with the slider's eps and records the sample.

        Returns:
            None while the episode runs, else its ending ("reached", "collided",
            "out_of_bounds", "timeout").
        """
        if self.done or not self.running:
            return None
        ws1 = self._ws1(self.episode)
        eps = self.eps
        feats = _features_jit(jnp.asarray(self.pos), ws1, self.cfg, self.teacher)
        direction, magnitude = self.labels(eps)
        row = {k: float(v) for k, v in feats.items()}
        row.update(direction=direction, magnitude=magnitude)
        self._rows.append(row)
        new, d, R, bad = _advance(
            jnp.asarray(self.pos), jnp.float32(eps), ws1, jnp.float32(self.d0), jnp.float32(self.dt), self.cfg
        )
        self.pos = np.asarray(new)
        self.steps += 1
        self._trail.append(self.pos.copy())
        status = None
        if float(R) < 0:
            status = "collided"
        elif bool(bad):
            status = "out_of_bounds"
        elif float(d) <= float(self.cfg.target_radius):
            status = "reached"
        elif self.steps >= self.max_steps:
            status = "timeout"
        self._update_artists(feats)
        if status is not None:
            self._finish_episode(status)
        return status

    def dataset(self) -> Dataset:
        """The samples kept so far (finished episodes only)."""
        from jaxnav.learn._data import concat

        return concat(self._kept) if self._kept else empty_dataset()

    def summary_text(self) -> str:
        counts = {s: self.results.count(s) for s in dict.fromkeys(self.results)}
        return ", ".join(f"{k} {v}" for k, v in counts.items()) or "no episode finished"

    def save(self, path=None) -> Dataset:
        """Writes the kept samples to `path` (default `out`) in the dataset format."""
        path = self.out if path is None else path
        if path is None:
            raise JaxnavError("out: no file to save the recording to")
        ds = self.dataset()
        meta = dict(
            source="slider",
            eps_max=self.eps_max,
            dt=self.dt,
            deadband=self.deadband,
            episodes=self.results,
            d_max=float(self.cfg.d_max),
            robot_radius=float(self.cfg.robot_radius),
            v0=float(self.cfg.v0),
        )
        save_dataset(path, ds, meta)
        self._set_status(f"saved {ds.n} samples to {path}")
        return ds

    # --- the window ------------------------------------------------------------------

    def set_slider(self, s: float) -> None:
        """Sets the slider to the right-turn amount `s` in [-1, 1] (as a person would)."""
        s = float(np.clip(s, -1.0, 1.0))
        if self.slider is not None:
            self.slider.set_val(s)  # calls _on_slider
        else:
            self._slider_value = s

    def _on_slider(self, value) -> None:
        self._slider_value = float(value)
        eps = self.eps
        side = "left" if eps > 0 else "right" if eps < 0 else "straight"
        if self.slider is not None:
            self.slider.valtext.set_text(f"eps {math.degrees(eps):+.0f} deg ({side})")

    def _build_figure(self, fig) -> None:
        import matplotlib.pyplot as plt
        from matplotlib.widgets import Button, Slider

        self.fig = fig if fig is not None else plt.figure(figsize=(8, 7.5))
        self.ax = self.fig.add_axes((0.08, 0.22, 0.88, 0.72))
        ax_s = self.fig.add_axes((0.22, 0.09, 0.46, 0.04))
        self.slider = Slider(ax_s, "turn  left <-> right", -1.0, 1.0, valinit=0.0)
        self.slider.on_changed(self._on_slider)
        self._on_slider(0.0)
        ax_c = self.fig.add_axes((0.08, 0.02, 0.12, 0.05))
        ax_p = self.fig.add_axes((0.22, 0.02, 0.12, 0.05))
        ax_n = self.fig.add_axes((0.36, 0.02, 0.12, 0.05))
        ax_v = self.fig.add_axes((0.50, 0.02, 0.12, 0.05))
        self._buttons = [Button(ax_c, "centre"), Button(ax_p, "pause"), Button(ax_n, "skip"), Button(ax_v, "save")]
        self._buttons[0].on_clicked(lambda _e: self.set_slider(0.0))
        self._buttons[1].on_clicked(lambda _e: self.toggle_pause())
        self._buttons[2].on_clicked(lambda _e: self._finish_episode("skipped"))
        self._buttons[3].on_clicked(lambda _e: self.save() if self.out is not None else None)
        self.status_text = self.fig.text(0.66, 0.035, "", fontsize=8)
        self.timer = self.fig.canvas.new_timer(interval=self.interval_ms)
        self.timer.add_callback(self._tick)
        self.fig.canvas.mpl_connect("key_press_event", self._on_key)

    def _on_key(self, event) -> None:
        step = 0.1
        if event.key == "right":
            self.set_slider(self._slider_value + step)
        elif event.key == "left":
            self.set_slider(self._slider_value - step)
        elif event.key in ("down", "c"):
            self.set_slider(0.0)
        elif event.key == " ":
            self.toggle_pause()

    def toggle_pause(self) -> None:
        self.running = not self.running and not self.done

    def _tick(self) -> None:
        self.step()
        if self.fig.canvas is not None:
            self.fig.canvas.draw_idle()

    def _set_status(self, text: str) -> None:
        self.status_text.set_text(text)

    def _draw_workspace(self) -> None:
        from matplotlib.patches import Circle

        ax = self.ax
        ax.clear()
        start, target, centers, radii, mask, size = (np.asarray(a) for a in self._ws1(self.episode))
        ax.set_xlim(0, size[0])
        ax.set_ylim(0, size[1])
        ax.set_aspect("equal")
        for c, r, m in zip(centers, radii, mask):
            if m:
                ax.add_patch(Circle(c, r, color="0.45"))
                ax.add_patch(
                    Circle(c, r + float(self.cfg.robot_radius) + float(self.cfg.d_max), fill=False, ls=":", color="0.7")
                )
        ax.add_patch(Circle(target, float(self.cfg.target_radius), color="tab:green", alpha=0.5))
        ax.plot(*start, "k^", ms=6)
        (self._trail_line,) = ax.plot(*self.pos, "-", color="tab:blue", lw=1)
        self._robot = Circle(self.pos, float(self.cfg.robot_radius), color="tab:red")
        ax.add_patch(self._robot)
        ax.set_title(
            f"workspace {self.episode + 1}/{self.ws.batch_size}: steer to the green target "
            f"(slider or arrow keys; dotted: d_max)",
            fontsize=9,
        )
        self._info = ax.text(0.01, 0.01, "", transform=ax.transAxes, fontsize=8, va="bottom")

    def _update_artists(self, feats) -> None:
        trail = np.asarray(self._trail)
        self._trail_line.set_data(trail[:, 0], trail[:, 1])
        self._robot.center = tuple(self.pos)
        teacher_eps = float(feats["direction"]) * float(feats["magnitude"]) * self.eps_max
        self._info.set_text(
            f"R = {float(feats['R']):.2f}   your eps = {math.degrees(self.eps):+.0f} deg   "
            f"rule-based teacher: {math.degrees(teacher_eps):+.0f} deg"
        )

    def show(self) -> None:
        """Starts the timer and opens the window (blocks until it is closed); saves on close."""
        import matplotlib
        import matplotlib.pyplot as plt

        backend = matplotlib.get_backend().lower()
        if backend in NONINTERACTIVE_BACKENDS:
            raise JaxnavError(
                f"record: needs an interactive matplotlib backend and a display, got {backend!r} "
                "(set MPLBACKEND, e.g. to TkAgg or QtAgg)"
            )
        self.timer.start()
        plt.show()
        if not self.done and self.out is not None:
            self.save()
