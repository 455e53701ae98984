import dataclasses
import io
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import checkpoint
from acnet_jax.checkpoint import CheckpointError


@dataclasses.dataclass(frozen=True)
class _Model:
    width: int = 128
    depth: int = 4
    act: str = "gelu"
    dims: tuple = (8, 16)


def _params():
    k = jax.random.split(jax.random.key(0), 3)
    return {
        "frozen": {
            "enc": {"w": jax.random.normal(k[0], (5, 7)), "b": jnp.arange(7, dtype=jnp.float32)},
            "ln": {"scale": jnp.ones(7, jnp.bfloat16), "bias": jnp.full(7, -0.5, jnp.bfloat16)},
        },
        "trainable": {
            "blocks": {"0": {"w": jax.random.normal(k[1], (7, 7), jnp.float16)}},
            "pad_tokens": jax.random.normal(k[2], (2, 7)),
            "count": jnp.array(3, jnp.int32),
            "flags": jnp.array([True, False]),
            "ids": jnp.arange(4, dtype=jnp.uint8),
            "empty_group": {},
        },
    }


def _norm():
    return {
        "obs_min": np.linspace(-1, 0, 6, dtype=np.float32),
        "obs_max": np.linspace(1, 2, 6, dtype=np.float32),
        "act_min": -np.ones(4, np.float32),
        "act_max": np.ones(4, np.float32),
    }


def _config():
    return {"model": dataclasses.asdict(_Model()), "seed": 0, "lr": 3e-4}


def _assert_same_tree(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()  # bit-identical


def _ls(d):
    return sorted(os.listdir(d))


def test_round_trip(tmp_path):
    params, cfg, norm = _params(), _config(), _norm()
    path = checkpoint.save(tmp_path / "sub" / "dir" / "ckpt.npz", params, cfg, norm, extra={"step": 1234})
    assert path == tmp_path / "sub" / "dir" / "ckpt.npz" and path.is_file()
    assert _ls(path.parent) == ["ckpt.npz"]  # no temp file left behind

    p2, cfg2, norm2, extra2 = checkpoint.load(path, expected_config=_config())
    _assert_same_tree(p2, params)
    assert p2["trainable"]["empty_group"] == {}
    assert all(isinstance(x, jax.Array) for x in jax.tree.leaves(p2))
    assert p2["frozen"]["ln"]["scale"].dtype == jnp.bfloat16
    assert cfg2 == {"model": {"width": 128, "depth": 4, "act": "gelu", "dims": [8, 16]}, "seed": 0, "lr": 3e-4}
    assert set(norm2) == set(norm)
    for k in norm:
        np.testing.assert_array_equal(norm2[k], norm[k])
        assert np.asarray(norm2[k]).dtype == np.float32
    assert extra2 == {"step": 1234}


def test_optional_parts_default_to_none_and_overwrite(tmp_path):
    path = tmp_path / "c.npz"
    checkpoint.save(path, {"a": {"w": jnp.ones((2, 2))}}, {"x": 1})
    checkpoint.save(path, {"b": jnp.zeros(3)}, {"x": 2})  # overwrite in place
    params, cfg, norm, extra = checkpoint.load(path)
    assert list(params) == ["b"] and cfg == {"x": 2} and norm is None and extra is None
    assert _ls(tmp_path) == ["c.npz"]


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="not found.*nope.npz"):
        checkpoint.load(tmp_path / "nope.npz")


def test_truncated_file_names_the_file(tmp_path):
    path = checkpoint.save(tmp_path / "trunc.npz", _params(), _config(), _norm())
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 0):
        path.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="trunc.npz"):
            checkpoint.load(path)


def test_not_a_zip(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"hello, not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="junk.npz"):
        checkpoint.load(path)
    np.save(tmp_path / "bare.npy", np.ones(3))
    with pytest.raises(CheckpointError, match="bare.npy"):
        checkpoint.load(tmp_path / "bare.npy")


def test_flipped_bytes_in_array_data(tmp_path):
    params = {"w": jnp.arange(64, dtype=jnp.float32).reshape(8, 8) + 0.25}
    path = checkpoint.save(tmp_path / "flip.npz", params, _config())
    data = bytearray(path.read_bytes())
    off = data.find(np.asarray(params["w"]).tobytes())
    assert off > 0
    data[off + 17] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="flip.npz"):
        checkpoint.load(path)


def _rewrite_member(path, member, arr):
    """Replace one npz member with a valid .npy (fresh zip CRC), bypassing the zip-level check."""
    with zipfile.ZipFile(path) as z:
        items = {n: z.read(n) for n in z.namelist()}
    buf = io.BytesIO()
    np.save(buf, arr)
    items[member] = buf.getvalue()
    with zipfile.ZipFile(path, "w") as z:
        for n, b in items.items():
            z.writestr(n, b)


def test_checksum_catches_tampered_data_with_valid_zip(tmp_path):
    params = _params()
    path = checkpoint.save(tmp_path / "tamper.npz", params, _config(), _norm())
    w = np.asarray(params["frozen"]["enc"]["w"]).copy()
    w[2, 3] = np.nextafter(w[2, 3], np.float32(np.inf))  # one ulp
    _rewrite_member(path, "params/frozen/enc/w.npy", w)
    with pytest.raises(CheckpointError, match=r"checksum mismatch in .*tamper\.npz"):
        checkpoint.load(path)


def test_shape_tamper_and_missing_metadata(tmp_path):
    path = checkpoint.save(tmp_path / "shape.npz", _params(), _config())
    _rewrite_member(path, "params/trainable/ids.npy", np.arange(5, dtype=np.uint8))
    with pytest.raises(CheckpointError, match="ids"):
        checkpoint.load(path)

    bare = tmp_path / "nometa.npz"
    np.savez(bare, **{"params/w": np.ones(3)})
    with pytest.raises(CheckpointError, match=r"missing metadata in .*nometa\.npz"):
        checkpoint.load(bare)


def test_config_mismatch_names_dotted_key(tmp_path):
    path = checkpoint.save(tmp_path / "cfg.npz", _params(), _config())
    want = {"model": dataclasses.asdict(_Model(width=64)), "seed": 0, "lr": 3e-4}
    with pytest.raises(CheckpointError) as ei:
        checkpoint.load(path, expected_config=want)
    msg = str(ei.value)
    assert "config mismatch in" in msg and "cfg.npz" in msg
    assert "model.width: checkpoint 128 != expected 64" in msg
    assert "depth" not in msg  # only differing keys are named

    want2 = _config()
    want2["model"]["act"] = "relu"
    want2["new_key"] = 1
    del want2["seed"]
    with pytest.raises(CheckpointError) as ei:
        checkpoint.load(path, expected_config=want2)
    msg = str(ei.value)
    assert 'model.act: checkpoint "gelu" != expected "relu"' in msg
    assert "new_key: checkpoint <missing> != expected 1" in msg
    assert "seed: checkpoint 0 != expected <missing>" in msg


def test_failed_save_leaves_nothing_and_keeps_old_checkpoint(tmp_path, monkeypatch):
    path = checkpoint.save(tmp_path / "keep.npz", _params(), _config(), _norm())
    good = path.read_bytes()

    # 1) unsaveable leaf: rejected before any file is written
    with pytest.raises(CheckpointError, match="trainable/bad"):
        checkpoint.save(path, {"trainable": {"bad": object()}}, _config())
    # 2) non-JSON config
    with pytest.raises(CheckpointError, match="JSON"):
        checkpoint.save(path, _params(), {"fn": print})
    assert _ls(tmp_path) == ["keep.npz"]

    # 3) writer dies half-way through the temp file
    def half_write_then_die(f, **arrays):
        f.write(b"PK\x03\x04 partial garbage")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(np, "savez", half_write_then_die)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save(path, _params(), _config())
    monkeypatch.undo()

    assert _ls(tmp_path) == ["keep.npz"]
    assert path.read_bytes() == good
    _assert_same_tree(checkpoint.load(path)[0], _params())


@pytest.mark.parametrize("params, needle", [({"a/b": jnp.ones(1)}, "a/b"), ({"x": [jnp.ones(1)]}, "params/x"), ([], "list")])
def test_bad_param_structure(tmp_path, params, needle):
    with pytest.raises(CheckpointError, match=needle):
        checkpoint.save(tmp_path / "x.npz", params, {})
    assert _ls(tmp_path) == []
