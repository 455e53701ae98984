"""Atomic single-file checkpoints: one .npz with flattened arrays plus JSON metadata.

Layout of the npz:
  "params/<a>/<b>/..."  one array per params leaf (params are nested dicts of arrays)
  "norm/<k>/..."        one array per norm_stats leaf
  "__meta__"            utf-8 JSON as a uint8 array: format version, config, extra, the list
                        of array keys with shapes/dtypes, empty sub-dicts, and a sha256 over
                        (key, dtype, shape, bytes) of every array in key order.
Dtypes numpy can't describe natively (bfloat16 etc., kind "V") are stored as same-width
unsigned ints and viewed back using the dtype name from the metadata, so they round-trip
bit-exactly. Nothing needs pickle: loading uses allow_pickle=False.

Writes go to a temp file in the target directory, are fsynced, then os.replace'd over the
target, so a crash or error never leaves a half-written checkpoint at `path`.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import zipfile

import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file

FORMAT_VERSION = 1
_META_KEY = "__meta__"
_PARAMS, _NORM = "params", "norm"


class CheckpointError(ValueError):
    """Bad, corrupt, or mismatching checkpoint (or un-saveable input)."""


# ---- flattening ----------------------------------------------------------------------


def _flatten(tree, prefix: str, arrays: dict, empty: list) -> None:
    """Nested dict -> arrays["prefix/a/b"]; records empty sub-dicts so structure round-trips."""
    if not isinstance(tree, dict):
        raise CheckpointError(f"expected a dict at {prefix!r}, got {type(tree).__name__}")
    if not tree:
        empty.append(prefix)
    for key, value in tree.items():
        if not isinstance(key, str) or not key or "/" in key:
            raise CheckpointError(f"bad key {key!r} under {prefix!r}: keys must be non-empty str without '/'")
        name = f"{prefix}/{key}"
        if isinstance(value, dict):
            _flatten(value, name, arrays, empty)
            continue
        if isinstance(value, (list, tuple)):  # np.asarray would silently turn these into one array
            raise CheckpointError(f"cannot save {name!r}: {type(value).__name__} containers are not supported, use dicts")
        try:
            arr = np.asarray(value)
        except Exception as e:  # e.g. typed PRNG keys, exotic objects
            raise CheckpointError(f"cannot convert {name!r} ({type(value).__name__}) to an array: {e}") from e
        if arr.dtype == object:
            raise CheckpointError(f"cannot save {name!r}: object dtype ({type(value).__name__}) is not an array")
        arrays[name] = np.asarray(arr, order="C")  # (ascontiguousarray would turn 0-d into 1-d)


def _unflatten(arrays: dict, prefix: str, empty: list) -> dict:
    root: dict = {}

    def node(parts):
        d = root
        for p in parts:
            d = d.setdefault(p, {})
        return d

    for e in empty:
        if e.startswith(prefix + "/"):
            node(e[len(prefix) + 1 :].split("/"))
    for name, arr in arrays.items():
        if name.startswith(prefix + "/"):
            *parents, leaf = name[len(prefix) + 1 :].split("/")
            node(parents)[leaf] = jnp.asarray(arr)
    return root


def _storable(arr: np.ndarray) -> np.ndarray:
    # np.save can't describe ml_dtypes (bfloat16 -> '<V2'); store the raw bits instead.
    return arr.view(f"u{arr.dtype.itemsize}") if arr.dtype.kind == "V" else arr


def digest(arrays: dict) -> str:
    """sha256 over named arrays: names, dtypes, shapes and exact bytes (a checkpoint's integrity check, and
    pipeline.fingerprint's)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        arr = arrays[name]
        h.update(f"{name}|{arr.dtype.name}|{arr.shape}|".encode())
        h.update(arr.tobytes(order="C"))
    return h.hexdigest()


# ---- save ----------------------------------------------------------------------------


def save(path, params, config: dict, norm_stats: dict | None = None, extra: dict | None = None) -> pathlib.Path:
    """Atomically write a checkpoint to exactly `path` (no suffix is added). Returns the path."""
    path = pathlib.Path(path)
    for name, obj, optional in (("config", config, False), ("norm_stats", norm_stats, True), ("extra", extra, True)):
        if not isinstance(obj, dict) and not (optional and obj is None):
            raise CheckpointError(f"{name} must be a dict{' or None' if optional else ''}, got {type(obj).__name__}")

    arrays: dict = {}
    empty: list = []
    _flatten(params, _PARAMS, arrays, empty)
    if norm_stats is not None:
        _flatten(norm_stats, _NORM, arrays, empty)

    meta = {
        "format_version": FORMAT_VERSION,
        "config": config,
        "extra": extra,
        "has_norm_stats": norm_stats is not None,
        "arrays": [{"key": k, "shape": list(a.shape), "dtype": a.dtype.name} for k, a in sorted(arrays.items())],
        "empty_dicts": empty,
        "sha256": digest(arrays),
    }
    try:
        meta_bytes = json.dumps(meta, sort_keys=True).encode("utf-8")
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"config/extra for {path} is not JSON-serialisable: {e}") from e

    payload = {k: _storable(a) for k, a in arrays.items()}
    payload[_META_KEY] = np.frombuffer(meta_bytes, np.uint8)

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file.atomic_open(path, "wb") as f:
        np.savez(f, **payload)  # atomic_open fsyncs the directory too: the rename is durable
    return path


# ---- load ----------------------------------------------------------------------------


def load(path, expected_config: dict | None = None):
    """Read a checkpoint. Returns (params, config, norm_stats, extra); norm_stats/extra may be None.

    Arrays come back as jnp arrays with their saved dtype (64-bit dtypes need jax x64 enabled,
    as for any jnp array).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy is readable but not ours
            raise ValueError(f"not an npz archive (got {type(z).__name__})")
        with z:
            raw = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
        # Truncation breaks the zip directory; flipped bytes usually fail the zip CRC here.
        raise CheckpointError(f"cannot read checkpoint {path} (truncated or corrupt): {e}") from e

    if _META_KEY not in raw:
        raise CheckpointError(f"missing metadata in {path}: no {_META_KEY!r} entry")
    try:
        meta = json.loads(raw.pop(_META_KEY).tobytes().decode("utf-8"))
        specs = {s["key"]: s for s in meta["arrays"]}
        version = meta["format_version"]
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"corrupt metadata in {path}: {e}") from e
    if version != FORMAT_VERSION:
        raise CheckpointError(f"unsupported checkpoint format {version!r} in {path} (expected {FORMAT_VERSION})")

    if set(raw) != set(specs):
        missing, unexpected = sorted(set(specs) - set(raw)), sorted(set(raw) - set(specs))
        raise CheckpointError(f"array set mismatch in {path}: missing {missing}, unexpected {unexpected}")
    arrays = {}
    for key, spec in specs.items():
        try:
            dtype = np.dtype(jnp.dtype(spec["dtype"]))
            arr = raw[key].view(dtype) if dtype.kind == "V" else raw[key]
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"bad dtype for {key!r} in {path}: {e}") from e
        if arr.dtype != dtype or list(arr.shape) != spec["shape"]:
            raise CheckpointError(
                f"array {key!r} in {path} is {arr.dtype}{list(arr.shape)}, metadata says {spec['dtype']}{spec['shape']}"
            )
        arrays[key] = arr
    if digest(arrays) != meta.get("sha256"):
        raise CheckpointError(f"checksum mismatch in {path}: array data is corrupt")

    config = meta["config"]
    if expected_config is not None:
        _check_config(path, config, expected_config)
    empty = meta.get("empty_dicts", [])
    params = _unflatten(arrays, _PARAMS, empty)
    norm = _unflatten(arrays, _NORM, empty) if meta.get("has_norm_stats") else None
    return params, config, norm, meta.get("extra")


# ---- config comparison ----------------------------------------------------------------

_MISSING = object()


def _show(v) -> str:
    return "<missing>" if v is _MISSING else json.dumps(v)


def _config_diffs(got, want, prefix=""):
    if isinstance(got, dict) and isinstance(want, dict):
        for k in sorted(set(got) | set(want), key=str):
            yield from _config_diffs(got.get(k, _MISSING), want.get(k, _MISSING), f"{prefix}.{k}" if prefix else str(k))
    elif got is _MISSING or want is _MISSING or got != want or isinstance(got, bool) != isinstance(want, bool):
        yield f"{prefix or '<root>'}: checkpoint {_show(got)} != expected {_show(want)}"


def _check_config(path, got: dict, expected: dict) -> None:
    try:
        # Same JSON round trip the saved config went through (tuples -> lists, etc.).
        want = json.loads(json.dumps(expected))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"expected_config is not JSON-serialisable: {e}") from e
    diffs = list(_config_diffs(got, want))
    if diffs:
        raise CheckpointError(f"config mismatch in {path}: " + "; ".join(diffs))
