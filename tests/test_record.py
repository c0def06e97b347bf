"""The Fig. 6 slider recorder, driven headless under Agg."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxnav  # noqa: E402
from jaxnav._errors import JaxnavError  # noqa: E402
from jaxnav.learn._data import load_dataset  # noqa: E402
from jaxnav.learn._record import SliderRecorder  # noqa: E402

CFG = jaxnav.SimConfig(dt=0.2)


def _workspaces():
    # Episode 0: target straight to the right, an obstacle well above the path.
    # Episode 1: an obstacle right on the straight path.
    return jaxnav.make_workspaces(
        [[3.0, 5.0], [3.0, 12.0]],
        [[15.0, 5.0], [15.0, 12.0]],
        [[[9.0, 11.0]], [[9.0, 12.0]]],
        [[1.0], [1.5]],
        robot_radius=0.25,
        target_radius=1.0,
    )


def test_slider_right_turns_right_and_recording_round_trips(tmp_path):
    out = tmp_path / "rec.npz"
    rec = SliderRecorder(_workspaces(), CFG, out=out, dt=0.2)
    assert rec.eps == 0.0
    rec.set_slider(0.5)  # slider to the right
    assert rec.eps == pytest.approx(-0.5 * np.pi / 2)  # right = turn right = eps < 0
    assert "right" in rec.slider.valtext.get_text()
    y0 = rec.pos[1]
    for _ in range(4):
        assert rec.step() is None
    assert rec.pos[1] < y0  # heading +x, a right turn goes clockwise: downwards
    rec.set_slider(-0.2)
    assert rec.eps > 0 and "left" in rec.slider.valtext.get_text()
    rec.step()
    rec.set_slider(0.0)
    status = None
    for _ in range(2000):
        status = rec.step()
        if status is not None:
            break
    assert status == "reached" and rec.episode == 1
    n0 = rec.dataset().n
    assert n0 > 5
    # Episode 1: straight into the obstacle; a failed demonstration is not kept.
    for _ in range(2000):
        status = rec.step()
        if status is not None:
            break
    assert status == "collided" and rec.done and rec.results == ["reached", "collided"]
    ds, meta = load_dataset(out, with_meta=True)  # saved automatically after the last workspace
    assert meta["info"]["source"] == "slider" and meta["info"]["episodes"] == ["reached", "collided"]
    assert ds.n == n0 and np.all(ds.episode == 0)
    np.testing.assert_array_equal(ds.direction[:5], [-1, -1, -1, -1, 1])
    np.testing.assert_allclose(ds.magnitude[:5], [0.5, 0.5, 0.5, 0.5, 0.2], rtol=1e-6)
    assert np.all(ds.direction[5:] == 0) and np.all(ds.magnitude[5:] == 0)
    np.testing.assert_array_equal(ds.step, np.arange(ds.n))
    # the features are those of the recorded positions
    assert ds.R[0] == pytest.approx(np.hypot(6.0, 6.0) - 1.0 - 0.25, rel=1e-5)
    assert ds.theta[0] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(ds.cos_delta, np.cos(ds.theta - ds.phi), atol=1e-5)
    # the same format as the teacher's demonstrations: trainable as is
    assert ds.inputs("paper").shape == (ds.n, 3)


def test_failed_episodes_kept_on_request_and_bad_input(tmp_path):
    rec = SliderRecorder(_workspaces()[1], CFG, dt=0.4, keep_failed=True)
    while not rec.done:
        rec.step()
    assert rec.results == ["collided"] and rec.dataset().n > 0
    ds = rec.save(tmp_path / "f.npz")
    assert load_dataset(tmp_path / "f.npz").n == ds.n
    with pytest.raises(JaxnavError):
        SliderRecorder(_workspaces(), CFG, eps_max=0.0)
    with pytest.raises(JaxnavError, match="no file"):
        SliderRecorder(_workspaces(), CFG).save()
    with pytest.raises(JaxnavError, match="interactive"):
        rec.show()
