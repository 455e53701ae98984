import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import optim
from acnet_jax.optim import OptimConfig


def _params(rng):
    return {
        "enc": {
            "w": rng.normal(size=(4, 3)).astype(np.float32),
            "b": rng.normal(size=(3,)).astype(np.float32),
        },
        "ln": {"scale": (1.0 + 0.1 * rng.normal(size=(3,))).astype(np.float32)},
    }


# ---- independent NumPy reference (float64) ---------------------------------------------


def _ref_lr(cfg, s):
    warm = min(1.0, (s + 1) / cfg.warmup_steps) if cfg.warmup_steps else 1.0
    if cfg.schedule == "constant":
        return cfg.lr * warm
    prog = min(max((s - cfg.warmup_steps) / (cfg.total_steps - cfg.warmup_steps), 0.0), 1.0)
    floor = cfg.min_lr_ratio * cfg.lr
    return warm * (floor + (cfg.lr - floor) * 0.5 * (1 + math.cos(math.pi * prog)))


def _ref_adamw(cfg, params, grads_seq, decayed):
    p = {k: v.astype(np.float64) for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v_ = {k: np.zeros_like(v) for k, v in p.items()}
    clipped_steps = 0
    for s, g in enumerate(grads_seq):
        g = {k: x.astype(np.float64) for k, x in g.items()}
        norm = math.sqrt(sum(float(np.sum(x * x)) for x in g.values()))
        if norm > cfg.clip_norm:
            clipped_steps += 1
            g = {k: x * (cfg.clip_norm / norm) for k, x in g.items()}
        lr = _ref_lr(cfg, s)
        t = s + 1
        for k in p:
            m[k] = cfg.b1 * m[k] + (1 - cfg.b1) * g[k]
            v_[k] = cfg.b2 * v_[k] + (1 - cfg.b2) * g[k] ** 2
            mhat = m[k] / (1 - cfg.b1**t)
            vhat = v_[k] / (1 - cfg.b2**t)
            upd = mhat / (np.sqrt(vhat) + cfg.eps)
            if k in decayed:
                upd = upd + cfg.weight_decay * p[k]
            p[k] = p[k] - lr * upd
    return p, clipped_steps


def _flat(tree):
    return {"/".join(str(k.key) for k in path): np.asarray(x) for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]}


def test_adamw_matches_numpy_reference():
    rng = np.random.default_rng(0)
    params = _params(rng)
    cfg = OptimConfig(lr=1e-2, weight_decay=0.1, clip_norm=1.0, warmup_steps=3, total_steps=10, min_lr_ratio=0.1)
    # Mix of small grads (no clip) and large grads (clipped) so both branches run.
    grads_seq = []
    for s in range(10):
        scale = 5.0 if s % 3 == 0 else 0.05
        grads_seq.append(jax.tree.map(lambda x: (scale * rng.normal(size=x.shape)).astype(np.float32), params))

    state = optim.init(params)
    p = jax.tree.map(jnp.asarray, params)
    step = jax.jit(lambda g, st, pp: optim.update(cfg, g, st, pp))
    for g in grads_seq:
        p, state, info = step(g, state, p)
    assert int(state.step) == 10

    ref, clipped = _ref_adamw(cfg, _flat(params), [_flat(g) for g in grads_seq], decayed={"enc/w"})
    assert clipped >= 1 and clipped < 10
    got = _flat(p)
    assert set(got) == set(ref)
    for k in ref:
        assert got[k].dtype == np.float32
        np.testing.assert_allclose(got[k], ref[k], atol=1e-6, rtol=0, err_msg=k)
    # Weight decay really acted on "w" only: rerunning without decay moves "w" but not "b"/"scale".
    ref_nowd, _ = _ref_adamw(cfg, _flat(params), [_flat(g) for g in grads_seq], decayed=set())
    assert np.max(np.abs(ref_nowd["enc/w"] - got["enc/w"])) > 1e-5
    np.testing.assert_allclose(got["enc/b"], ref_nowd["enc/b"], atol=1e-6, rtol=0)


def test_update_info_and_no_clip():
    params = {"w": jnp.ones((2, 2)), "b": jnp.zeros(2)}
    grads = {"w": jnp.full((2, 2), 3.0), "b": jnp.full(2, 4.0)}
    cfg = OptimConfig(lr=1e-3, warmup_steps=0, schedule="constant", clip_norm=None)
    new, st, info = optim.update(cfg, grads, optim.init(params), params)
    np.testing.assert_allclose(info["grad_norm"], math.sqrt(4 * 9 + 2 * 16), rtol=1e-6)
    np.testing.assert_allclose(info["lr"], 1e-3, rtol=1e-6)
    # First Adam step with bias correction moves each coordinate by ~lr * sign(g) (+ decay on w).
    np.testing.assert_allclose(new["b"], -1e-3 * np.ones(2), rtol=1e-5)
    np.testing.assert_allclose(new["w"], 1 - 1e-3 * (1 + 1e-2), rtol=1e-6)
    assert st.step.dtype == jnp.int32


def test_warmup_values():
    cfg = OptimConfig(lr=1.0, warmup_steps=4, total_steps=100)
    got = [float(optim.learning_rate(cfg, s)) for s in range(4)]
    np.testing.assert_allclose(got, [0.25, 0.5, 0.75, 1.0], rtol=1e-6)
    assert float(optim.learning_rate(cfg, 4)) == pytest.approx(1.0)  # cosine starts at full lr


def test_cosine_endpoint_and_midpoint():
    cfg = OptimConfig(lr=2.0, warmup_steps=10, total_steps=110, min_lr_ratio=0.1)
    assert float(optim.learning_rate(cfg, 110)) == pytest.approx(0.2, rel=1e-6)
    assert float(optim.learning_rate(cfg, 10_000)) == pytest.approx(0.2, rel=1e-6)  # flat after T
    assert float(optim.learning_rate(cfg, 60)) == pytest.approx(0.2 + 1.8 * 0.5, rel=1e-6)
    vals = [float(optim.learning_rate(cfg, s)) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(vals, vals[1:]))


def test_constant_schedule_and_traced_step():
    cfg = OptimConfig(lr=0.5, warmup_steps=2, schedule="constant", total_steps=1)
    lrs = jax.jit(jax.vmap(lambda s: optim.learning_rate(cfg, s)))(jnp.arange(6))
    np.testing.assert_allclose(lrs, [0.25, 0.5, 0.5, 0.5, 0.5, 0.5], rtol=1e-6)
    cfg0 = OptimConfig(lr=0.5, warmup_steps=0, schedule="constant")
    assert float(optim.learning_rate(cfg0, 0)) == pytest.approx(0.5)


def test_clip_by_global_norm():
    tree = {"a": jnp.array([3.0, 0.0]), "b": {"c": jnp.array([[4.0]])}}  # norm 5
    clipped, norm = optim.clip_by_global_norm(tree, 2.0)
    assert float(norm) == pytest.approx(5.0)
    assert float(optim.global_norm(clipped)) == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(clipped["a"], [1.2, 0.0], rtol=1e-6)
    same, norm2 = optim.clip_by_global_norm(tree, 10.0)
    assert float(norm2) == pytest.approx(5.0)
    for x, y in zip(jax.tree.leaves(same), jax.tree.leaves(tree)):
        np.testing.assert_array_equal(x, y)
    zero, n0 = optim.clip_by_global_norm({"a": jnp.zeros(3)}, 1.0)
    assert float(n0) == 0.0 and np.all(np.isfinite(zero["a"]))


def test_decay_mask_picks_only_dense_kernels():
    params = {
        "enc": {"w": jnp.ones((3, 4)), "b": jnp.ones(4)},
        "mixer": [{"w": jnp.ones((2, 2)), "b": jnp.ones(2)}],
        "ln": {"scale": jnp.ones(4), "bias": jnp.ones(4)},
        "pad_tokens": jnp.ones((2, 4)),
        "embed": jnp.ones((10, 4)),
        "pos": jnp.ones((8, 4)),
        "vec": {"w": jnp.ones(4)},  # ndim 1 -> not a kernel
    }
    mask = optim.decay_mask(params)
    assert jax.tree.structure(mask) == jax.tree.structure(params)
    flat = {jax.tree_util.keystr(p): m for p, m in jax.tree_util.tree_flatten_with_path(mask)[0]}
    assert {k for k, m in flat.items() if m} == {"['enc']['w']", "['mixer'][0]['w']"}
    assert all(type(m) is bool for m in flat.values())


def test_explicit_mask_overrides_default():
    params = {"w": jnp.ones((2, 2)), "b": jnp.ones(2)}
    grads = jax.tree.map(jnp.zeros_like, params)
    cfg = OptimConfig(lr=0.1, weight_decay=0.5, warmup_steps=0, schedule="constant")
    new, _, _ = optim.update(cfg, grads, optim.init(params), params, mask={"w": False, "b": True})
    np.testing.assert_allclose(new["w"], 1.0)
    np.testing.assert_allclose(new["b"], 1.0 - 0.1 * 0.5, rtol=1e-6)
    # Array-valued mask passed through jit (traced) behaves the same.
    f = jax.jit(lambda m: optim.update(cfg, grads, optim.init(params), params, mask=m)[0])
    new2 = f({"w": jnp.array(False), "b": jnp.array(True)})
    np.testing.assert_allclose(new2["b"], new["b"])
    np.testing.assert_allclose(new2["w"], new["w"])


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"schedule": "linear"}, "'linear'"),
        ({"lr": -1e-3}, "-0.001"),
        ({"b1": 1.0}, "b1"),
        ({"eps": 0.0}, "eps"),
        ({"clip_norm": -1.0}, "-1.0"),
        ({"warmup_steps": -5}, "-5"),
        ({"weight_decay": -0.1}, "-0.1"),
        ({"min_lr_ratio": 1.5}, "1.5"),
        ({"warmup_steps": 100, "total_steps": 50}, "50"),
        ({"lr": float("nan")}, "nan"),
    ],
)
def test_bad_config_raises(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        OptimConfig(**kwargs)


def test_update_under_jit_matches_eager_and_is_pure():
    rng = np.random.default_rng(1)
    params = jax.tree.map(jnp.asarray, _params(rng))
    grads = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape), jnp.float32), params)
    cfg = OptimConfig(lr=1e-2, warmup_steps=2, total_steps=20)
    state = optim.init(params)
    before = jax.tree.map(np.array, params)
    eager = optim.update(cfg, grads, state, params)
    jitted = jax.jit(optim.update, static_argnums=0)(cfg, grads, state, params)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(before)):
        np.testing.assert_array_equal(a, b)  # inputs untouched
    assert jax.tree.structure(jitted[0]) == jax.tree.structure(params)
    assert isinstance(jitted[1], optim.AdamState) and int(jitted[1].step) == 1
