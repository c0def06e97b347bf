"""Atomic result files: JSON (NaN -> null), NPZ, episodes, CSV and figures."""

from __future__ import annotations

import csv
import json
import math
import os

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest

from jaxnav._errors import JaxnavError
from jaxnav.runs import _io as io
from jaxnav.sim._metrics import Episodes
from jaxnav.sim._status import Status


def _leftovers(directory) -> list[str]:
    """Temporary files that an interrupted write could have left behind."""
    return [p.name for p in directory.iterdir() if p.name.endswith(".tmp")]


def _episodes(b: int = 5) -> Episodes:
    rng = np.random.default_rng(0)
    status = np.array([Status.REACHED, Status.COLLIDED, Status.TIMEOUT, Status.REACHED, Status.NUMERICAL][:b])
    arrays = {f: rng.random(b).astype(np.float32) for f in Episodes._fields}
    arrays["status"] = status.astype(np.int32)
    arrays["time_ratio"] = np.where(status == Status.REACHED, 1.2, np.nan)
    return Episodes(**arrays)


# ----------------------------------------------------------------------------- atomic_write


def test_atomic_write_replaces_the_whole_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    io.atomic_write(target, lambda f: f.write(b"new content"))
    assert target.read_text() == "new content"
    assert _leftovers(tmp_path) == []


def test_failure_mid_write_leaves_no_partial_new_file(tmp_path):
    target = tmp_path / "new.json"

    def half_then_fail(f):
        f.write(b'{"partial": ')
        f.flush()
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        io.atomic_write(target, half_then_fail)
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_failure_mid_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("complete old version")

    def interrupted(f):
        f.write(b"half of the new")
        raise KeyboardInterrupt  # BaseException: cleaned up as well

    with pytest.raises(KeyboardInterrupt):
        io.atomic_write(target, interrupted)
    assert target.read_text() == "complete old version"
    assert _leftovers(tmp_path) == []


def test_atomic_write_gives_the_usual_file_mode(tmp_path):
    target = io.atomic_write(tmp_path / "m.bin", lambda f: f.write(b"x"))
    umask = os.umask(0o022)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_write_into_a_missing_directory_raises(tmp_path):
    with pytest.raises(OSError):
        io.atomic_write(tmp_path / "no" / "such" / "dir.txt", lambda f: f.write(b"x"))


# ----------------------------------------------------------------------------- JSON


def test_json_turns_nan_and_inf_into_null(tmp_path):
    obj = dict(
        a=math.nan,
        b=[1.0, math.inf, -math.inf],
        c=(np.float32(2.5), np.int64(3), np.bool_(True)),
        d=np.array([[1.0, np.nan], [3.0, 4.0]]),
        e={1: "one", "status": Status.REACHED},
        f=tmp_path,
        g=None,
    )
    path = io.write_json(tmp_path / "x.json", obj)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text)  # strict JSON
    assert back["a"] is None and back["b"] == [1.0, None, None]
    assert back["c"] == [2.5, 3, True]
    assert back["d"] == [[1.0, None], [3.0, 4.0]]
    assert back["e"] == {"1": "one", "status": 0}
    assert back["f"] == str(tmp_path) and back["g"] is None
    assert io.read_json(path) == back
    assert text.endswith("\n")


def test_json_unserialisable_object_writes_nothing(tmp_path):
    with pytest.raises(TypeError, match="cannot convert"):
        io.write_json(tmp_path / "bad.json", {"x": object()})
    assert list(tmp_path.iterdir()) == []


def test_read_json_of_a_corrupt_file_names_it(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"a": 1,')
    with pytest.raises(JaxnavError, match="broken.json: not valid JSON"):
        io.read_json(path)


# ----------------------------------------------------------------------------- NPZ and episodes


def test_npz_round_trip(tmp_path):
    arrays = dict(a=np.arange(6.0).reshape(2, 3), b=np.array([True, False]), c=np.int64(7))
    path = io.save_npz(tmp_path / "arr.npz", arrays)
    assert path.name == "arr.npz"  # np.savez must not append a second suffix
    back = io.load_npz(path)
    assert set(back) == set(arrays)
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], v)
    assert _leftovers(tmp_path) == []


def test_npz_refuses_object_arrays(tmp_path):
    with pytest.raises(JaxnavError, match="dtype object"):
        io.save_npz(tmp_path / "o.npz", {"o": np.array([{"a": 1}], dtype=object)})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "content",
    [b"not an archive at all", b"PK\x03\x04truncated zip", b""],
    ids=["garbage", "truncated-zip", "empty"],
)
def test_load_npz_of_a_corrupt_file_raises_jaxnav_error(tmp_path, content):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(JaxnavError, match="bad.npz"):
        io.load_npz(path)


def test_load_npz_never_unpickles(tmp_path):
    path = tmp_path / "pickled.npz"
    np.savez(path, o=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(JaxnavError, match="pickled.npz"):
        io.load_npz(path)


def test_load_npz_of_a_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        io.load_npz(tmp_path / "missing.npz")


def test_episodes_round_trip_with_extra_arrays(tmp_path):
    eps = _episodes()
    extra = {"workspace_start": np.zeros((5, 2))}
    path = io.save_episodes(tmp_path / "episodes.npz", eps, extra=extra)
    back = io.load_episodes(path)
    assert isinstance(back, Episodes)
    for f in Episodes._fields:
        np.testing.assert_array_equal(getattr(back, f), getattr(eps, f))
    assert io.load_npz(path)["workspace_start"].shape == (5, 2)


def test_episodes_accept_a_plain_mapping(tmp_path):
    eps = _episodes()._asdict()
    back = io.load_episodes(io.save_episodes(tmp_path / "e.npz", eps))
    np.testing.assert_array_equal(back.status, eps["status"])


def test_save_episodes_rejects_clashing_extra_names(tmp_path):
    with pytest.raises(JaxnavError, match="clash"):
        io.save_episodes(tmp_path / "e.npz", _episodes(), extra={"status": np.zeros(5)})


def test_load_episodes_rejects_mismatched_files(tmp_path):
    io.save_npz(tmp_path / "other.npz", {"status": np.zeros(3)})
    with pytest.raises(JaxnavError, match="missing"):
        io.load_episodes(tmp_path / "other.npz")
    bad = _episodes()._asdict()
    bad["time"] = np.zeros(4)
    io.save_npz(tmp_path / "ragged.npz", bad)
    with pytest.raises(JaxnavError, match=r"shape \[B\]"):
        io.load_episodes(tmp_path / "ragged.npz")


# ----------------------------------------------------------------------------- CSV


def test_csv_from_mappings_and_sequences(tmp_path):
    rows = [dict(n=1, rate=0.5), dict(n=2, rate=math.nan)]
    path = io.write_csv(tmp_path / "a.csv", rows)
    with open(path, newline="") as f:
        back = list(csv.DictReader(f))
    assert back == [{"n": "1", "rate": "0.5"}, {"n": "2", "rate": "nan"}]

    path = io.write_csv(tmp_path / "b.csv", [(1, "x"), (2, "y, z")], fieldnames=["k", "v"])
    with open(path, newline="") as f:
        assert list(csv.reader(f)) == [["k", "v"], ["1", "x"], ["2", "y, z"]]


def test_csv_sequences_need_fieldnames(tmp_path):
    with pytest.raises(JaxnavError, match="fieldnames"):
        io.write_csv(tmp_path / "c.csv", [(1, 2)])
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- figures


def test_save_figure_png(tmp_path):
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, 1])
    path = io.save_figure(fig, tmp_path / "f.png", dpi=50)
    plt.close(fig)
    img = mpimg.imread(path)
    assert img.shape[:2] == (100, 150)
    assert _leftovers(tmp_path) == []


def test_save_figure_failure_leaves_no_file(tmp_path, monkeypatch):
    fig, _ = plt.subplots()

    def broken_savefig(f, **kwargs):
        f.write(b"\x89PNG half an image")
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(fig, "savefig", broken_savefig)
    with pytest.raises(RuntimeError, match="renderer crashed"):
        io.save_figure(fig, tmp_path / "f.png")
    plt.close(fig)
    assert list(tmp_path.iterdir()) == []
