"""Network files: bit-exact round trips and clear errors for bad files."""

import json
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav._errors import JaxnavError
from jaxnav.cli._common import load_mlp_controller
from jaxnav.learn._data import empty_dataset, save_dataset
from jaxnav.learn._mlp import MLPController
from jaxnav.learn._netfile import load_mlp, load_npz, save_mlp, save_npz
from jaxnav.learn._nn import init_mlp, make_net


def _controller(width=5, encoding="relative", seed=0):
    k1, k2 = jax.random.split(jax.random.key(seed))
    off = np.array([3.0, 0.1, -0.2], np.float32)
    sc = np.array([2.5, 0.7, 0.6], np.float32)
    return MLPController(
        ann1=make_net(init_mlp(k1, [3, width, 1], bias_init=0.3), off, sc),
        ann2=make_net(init_mlp(k2, [3, width + 1, 1], bias_init=-0.2), off, sc),
        eps_max=1.2345678901234567,
        encoding=encoding,
    )


def test_round_trip_is_bit_exact(tmp_path):
    ctl = _controller()
    path = tmp_path / "net.npz"
    save_mlp(path, ctl, info={"note": "test", "accuracy": 0.5})
    back, meta = load_mlp(path)
    assert type(back) is MLPController
    assert (back.encoding, back.act1, back.act2, back.round_direction) == (
        ctl.encoding,
        ctl.act1,
        ctl.act2,
        ctl.round_direction,
    )
    la, lb = jax.tree.leaves(ctl), jax.tree.leaves(back)
    assert len(la) == len(lb)
    for a, b in zip(la, lb):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    assert back.eps_max == ctl.eps_max
    assert jax.tree.structure(back) == jax.tree.structure(ctl)
    arch = meta["architecture"]
    assert arch["ann1"] == {"sizes": [3, 5, 1], "activations": ["tanh", "tanh"]}
    assert arch["ann2"] == {"sizes": [3, 6, 1], "activations": ["sigmoid", "sigmoid"]}
    assert arch["encoding"] == "relative" and meta["kind"] == "jaxnav-mlp"
    assert meta["jaxnav_version"] == jaxnav.__version__ and meta["info"]["note"] == "test"
    # saving what was loaded gives the same file content
    save_mlp(tmp_path / "again.npz", back, info={"note": "test", "accuracy": 0.5})
    a, _ = load_npz(path)
    b, _ = load_npz(tmp_path / "again.npz")
    assert a.keys() == b.keys() and all(a[k].tobytes() == b[k].tobytes() for k in a)
    assert load_mlp_controller(path).widths == (5, 6)
    assert load_mlp_controller(path, round_direction=True).round_direction
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]  # no temporary files left


def test_truncated_and_garbage_files_fail_clearly(tmp_path):
    path = tmp_path / "net.npz"
    save_mlp(path, _controller())
    data = path.read_bytes()
    for i, cut in enumerate((len(data) // 2, len(data) - 30, 100, 0)):
        bad = tmp_path / f"cut{i}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(JaxnavError, match="cut"):
            load_mlp(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all" * 10)
    with pytest.raises(JaxnavError, match="truncated or corrupted"):
        load_mlp(junk)
    with pytest.raises(JaxnavError, match="no such file"):
        load_mlp(tmp_path / "missing.npz")
    # a damaged member inside an intact archive
    damaged = bytearray(data)
    k = data.find(b"ann1/w0") + 200
    damaged[k : k + 40] = b"\xff" * 40
    (tmp_path / "damaged.npz").write_bytes(bytes(damaged))
    with pytest.raises(JaxnavError):
        load_mlp(tmp_path / "damaged.npz")


def test_other_files_and_architectures_fail_clearly(tmp_path):
    # a plain .npz without metadata
    np.savez(tmp_path / "plain.npz", w=np.ones(3))
    with pytest.raises(JaxnavError, match="not a jaxnav file"):
        load_mlp(tmp_path / "plain.npz")
    # a dataset is not a network
    save_dataset(tmp_path / "data.npz", empty_dataset())
    with pytest.raises(JaxnavError, match="jaxnav-dataset"):
        load_mlp(tmp_path / "data.npz")
    # pickled object arrays are refused
    np.savez(tmp_path / "obj.npz", __meta__=np.array([{"kind": "jaxnav-mlp"}], dtype=object))
    with pytest.raises(JaxnavError):
        load_mlp(tmp_path / "obj.npz")
    # another architecture than the one expected
    save_mlp(tmp_path / "w5.npz", _controller(width=5))
    with pytest.raises(JaxnavError, match="architecture mismatch in 'ann1'"):
        load_mlp(tmp_path / "w5.npz", expect=_controller(width=8))
    with pytest.raises(JaxnavError, match="architecture mismatch in 'encoding'"):
        load_mlp(tmp_path / "w5.npz", expect={"encoding": "paper"})
    load_mlp(tmp_path / "w5.npz", expect=_controller(width=5, seed=3))  # same architecture: fine
    # arrays that disagree with the metadata
    arrays, meta = load_npz(tmp_path / "w5.npz")
    meta["architecture"]["ann1"]["sizes"] = [3, 7, 1]
    save_npz(tmp_path / "lie.npz", arrays, meta)
    with pytest.raises(JaxnavError, match=r"'ann1/w0' has shape \[3, 5\], architecture \[3, 7, 1\] needs \[3, 7\]"):
        load_mlp(tmp_path / "lie.npz")
    arrays2 = dict(arrays)
    arrays2["ann2/w1"] = np.full_like(arrays["ann2/w1"], np.nan)
    _, meta2 = load_npz(tmp_path / "w5.npz")
    save_npz(tmp_path / "nan.npz", arrays2, meta2)
    with pytest.raises(JaxnavError, match="non-finite"):
        load_mlp(tmp_path / "nan.npz")
    meta2 = json.loads(json.dumps(meta2))
    meta2["format"] = 99
    save_npz(tmp_path / "future.npz", arrays, meta2)
    with pytest.raises(JaxnavError, match="format 99"):
        load_mlp(tmp_path / "future.npz")
    with pytest.raises(JaxnavError, match="does not exist"):
        save_mlp(tmp_path / "no" / "dir.npz", _controller())


def test_loaded_controller_computes_the_same(tmp_path):
    ctl = _controller(encoding="paper")
    save_mlp(tmp_path / "n.npz", ctl)
    back, _ = load_mlp(tmp_path / "n.npz")
    pos = jnp.array([4.0, 5.0])
    obs = jaxnav.observe(
        pos, jnp.array([20.0, 20.0]), jnp.array([[6.0, 6.0]]), jnp.array([1.0]), jnp.array([True]), 0.25, 2.0
    )
    assert float(ctl(obs)) == float(back(obs))
    assert zipfile.is_zipfile(tmp_path / "n.npz")
