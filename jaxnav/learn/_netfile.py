"""Network and dataset files: `.npz` arrays plus a JSON metadata record.

A file is a NumPy `.npz` archive (written without pickles, read with
`allow_pickle=False`) holding named float arrays and one entry `__meta__`, the
UTF-8 bytes of a JSON object. The metadata names the file kind
(`jaxnav-mlp` or `jaxnav-dataset`), its format version, the jaxnav version that
wrote it and, for networks, the architecture (layer sizes, activations), the
input encoding and scaling, `eps_max` and how the networks were trained.

Files are written atomically: to a temporary file in the target directory,
flushed to disk, then renamed over the destination, so a reader never sees half
a file. Every way a file can be unreadable (missing, truncated, not an archive,
without metadata, of another kind or architecture, arrays that disagree with
the metadata) raises a `JaxnavError` that names the file and the problem.
"""

from __future__ import annotations

import io
import json
import os
import zipfile

import jax.numpy as jnp
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav._files import atomic_write_bytes
from jaxnav.learn._mlp import FEATURE_NAMES, MLPController, check_encoding
from jaxnav.learn._nn import Net

META_KEY = "__meta__"
MLP_KIND = "jaxnav-mlp"
MLP_FORMAT = 1


def _version() -> str:
    try:
        import jaxnav

        return str(getattr(jaxnav, "__version__", "unknown"))
    except Exception:  # pragma: no cover - only during a partial import
        return "unknown"


def save_npz(path, arrays: dict, meta: dict) -> None:
    """Saves named arrays and a JSON-ready `meta` dict as one `.npz`, atomically.

    The name is used as given (NumPy's habit of appending `.npz` is avoided).
    """
    if META_KEY in arrays:
        raise JaxnavError(f"arrays: the name {META_KEY!r} is reserved for the metadata")
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in payload.items():
        if v.dtype == object:
            raise JaxnavError(f"{k}: object arrays cannot be saved without pickles")
    meta = dict(meta, jaxnav_version=meta.get("jaxnav_version", _version()))
    payload[META_KEY] = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **payload)
    atomic_write_bytes(path, buf.getvalue())


def load_npz(path, kind: str | None = None) -> tuple[dict, dict]:
    """Reads a file written by `save_npz`; returns `(arrays, meta)`.

    Args:
        path: the file.
        kind: if given, the metadata's `kind` must equal it.

    Raises:
        JaxnavError: for a missing, truncated or corrupted file, missing or
            unreadable metadata, or a file of another kind.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise JaxnavError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zipfile.LargeZipFile) as e:
        raise JaxnavError(f"{path}: not a readable .npz file (truncated or corrupted?): {e}") from None
    except Exception as e:  # zlib.error and friends on damaged members
        raise JaxnavError(f"{path}: corrupted .npz file: {type(e).__name__}: {e}") from None
    raw = arrays.pop(META_KEY, None)
    if raw is None:
        raise JaxnavError(f"{path}: no {META_KEY!r} record; not a jaxnav file")
    try:
        meta = json.loads(raw.astype(np.uint8).tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise JaxnavError(f"{path}: unreadable metadata: {e}") from None
    if not isinstance(meta, dict):
        raise JaxnavError(f"{path}: metadata is not a JSON object")
    if kind is not None and meta.get("kind") != kind:
        raise JaxnavError(f"{path}: a {meta.get('kind')!r} file, expected a {kind!r} file")
    return arrays, meta


# --- networks -----------------------------------------------------------------------


def _net_arrays(prefix: str, net: Net) -> dict:
    out = {f"{prefix}/offset": np.asarray(net.offset), f"{prefix}/scale": np.asarray(net.scale)}
    for i, (w, b) in enumerate(net.layers):
        out[f"{prefix}/w{i}"] = np.asarray(w)
        out[f"{prefix}/b{i}"] = np.asarray(b)
    return out


def controller_architecture(ctl: MLPController) -> dict:
    """The architecture record of a controller (what `load_mlp` checks)."""
    return {
        "ann1": {"sizes": list(ctl.ann1.sizes), "activations": list(ctl.act1)},
        "ann2": {"sizes": list(ctl.ann2.sizes), "activations": list(ctl.act2)},
        "encoding": ctl.encoding,
    }


def save_mlp(path, ctl: MLPController, info: dict | None = None) -> None:
    """Saves an `MLPController` (both networks, scalings, settings) as `.npz` + JSON metadata.

    Args:
        path: destination file, written atomically.
        ctl: the controller.
        info: extra JSON-ready facts to keep (training settings, accuracies, ...).
    """
    if not isinstance(ctl, MLPController):
        raise JaxnavError(f"ctl: expected a jaxnav MLPController, got {type(ctl).__name__}")
    arrays = {**_net_arrays("ann1", ctl.ann1), **_net_arrays("ann2", ctl.ann2)}
    arrays["eps_max"] = np.asarray(ctl.eps_max, dtype=np.float64)
    meta = {
        "kind": MLP_KIND,
        "format": MLP_FORMAT,
        "architecture": controller_architecture(ctl),
        "round_direction": bool(ctl.round_direction),
        "eps_max": float(np.asarray(ctl.eps_max)),
        "info": info or {},
    }
    save_npz(path, arrays, meta)


def _read_net(path, arrays: dict, prefix: str, spec: dict) -> tuple[Net, tuple[str, str]]:
    try:
        sizes = [int(s) for s in spec["sizes"]]
        acts = [str(a) for a in spec["activations"]]
    except (KeyError, TypeError, ValueError):
        raise JaxnavError(f"{path}: metadata of {prefix} lacks 'sizes' or 'activations'") from None
    if len(sizes) < 2 or len(acts) != 2:
        raise JaxnavError(f"{path}: {prefix} needs >= 2 sizes and 2 activations, got {sizes}, {acts}")
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        for name, shape in ((f"{prefix}/w{i}", (n_in, n_out)), (f"{prefix}/b{i}", (n_out,))):
            if name not in arrays:
                raise JaxnavError(f"{path}: missing array {name!r} for architecture {sizes}")
            if tuple(arrays[name].shape) != shape:
                raise JaxnavError(
                    f"{path}: array {name!r} has shape {list(arrays[name].shape)}, "
                    f"architecture {sizes} needs {list(shape)}"
                )
        layers.append((arrays[f"{prefix}/w{i}"], arrays[f"{prefix}/b{i}"]))
    extra = [k for k in arrays if k.startswith(f"{prefix}/w") and k[len(prefix) + 2 :].isdigit()]
    if len(extra) != len(sizes) - 1:
        raise JaxnavError(f"{path}: {prefix} holds {len(extra)} layers, the metadata says {len(sizes) - 1}")
    for name in (f"{prefix}/offset", f"{prefix}/scale"):
        if name not in arrays or tuple(arrays[name].shape) != (sizes[0],):
            raise JaxnavError(f"{path}: missing or misshapen input scaling {name!r}")
    for name in [f"{prefix}/offset", f"{prefix}/scale"] + [
        f"{prefix}/{p}{i}" for i in range(len(layers)) for p in "wb"
    ]:
        if not np.all(np.isfinite(arrays[name])):
            raise JaxnavError(f"{path}: array {name!r} holds non-finite values")
    if np.any(arrays[f"{prefix}/scale"] == 0):
        raise JaxnavError(f"{path}: {prefix}/scale holds zeros")
    net = Net(
        layers=[(jnp.asarray(w), jnp.asarray(b)) for w, b in layers],
        offset=jnp.asarray(arrays[f"{prefix}/offset"]),
        scale=jnp.asarray(arrays[f"{prefix}/scale"]),
    )
    return net, tuple(acts)


def load_mlp(path, *, expect: dict | MLPController | None = None, round_direction: bool | None = None):
    """Loads a controller saved by `save_mlp`; returns `(controller, meta)`.

    Args:
        path: the file.
        expect: optional architecture to insist on: an `MLPController` (its
            sizes, activations and encoding) or a dict as written by
            `controller_architecture` (any subset of its keys).
        round_direction: override the saved rounding switch.

    Raises:
        JaxnavError: for unreadable files, files of another kind or format
            version, arrays inconsistent with the metadata, or an architecture
            other than `expect`.
    """
    arrays, meta = load_npz(path, kind=MLP_KIND)
    if meta.get("format") != MLP_FORMAT:
        raise JaxnavError(f"{path}: MLP file format {meta.get('format')!r}, this jaxnav reads {MLP_FORMAT}")
    arch = meta.get("architecture")
    if not isinstance(arch, dict) or "ann1" not in arch or "ann2" not in arch:
        raise JaxnavError(f"{path}: metadata has no architecture for ann1 and ann2")
    if expect is not None:
        want = controller_architecture(expect) if isinstance(expect, MLPController) else dict(expect)
        for key, value in want.items():
            if arch.get(key) != value:
                raise JaxnavError(
                    f"{path}: architecture mismatch in {key!r}: file has {arch.get(key)}, expected {value}"
                )
    try:
        encoding = check_encoding(arch.get("encoding", "paper"))
    except JaxnavError as e:
        raise JaxnavError(f"{path}: {e}") from None
    ann1, act1 = _read_net(path, arrays, "ann1", arch["ann1"])
    ann2, act2 = _read_net(path, arrays, "ann2", arch["ann2"])
    n_in = len(FEATURE_NAMES[encoding])
    for name, net in (("ann1", ann1), ("ann2", ann2)):
        if net.sizes[0] != n_in or net.sizes[-1] != 1:
            raise JaxnavError(
                f"{path}: {name} must map {n_in} inputs (encoding {encoding!r}) to 1 output, "
                f"has sizes {list(net.sizes)}"
            )
    if "eps_max" not in arrays or arrays["eps_max"].shape != ():
        raise JaxnavError(f"{path}: missing scalar 'eps_max'")
    ctl = MLPController(
        ann1=ann1,
        ann2=ann2,
        eps_max=float(arrays["eps_max"]),
        encoding=encoding,
        round_direction=bool(meta.get("round_direction", False)) if round_direction is None else bool(round_direction),
        act1=act1,
        act2=act2,
    )
    return ctl, meta
