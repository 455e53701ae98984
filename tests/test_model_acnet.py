"""Model + ACNet: the zero-init identity, the parameter split, one stage-2 step, the backbone-once
property of the ACNet loss, input validation, and the Training-time RTC loss's prefix exclusion."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import acnet, data, flow, losses, model, optim, schemes, train
from acnet_jax.config import ACNetConfig, DelayDist, FlowConfig, ModelConfig, TrainConfig

CFG = ModelConfig(obs_dim=5, action_dim=2, horizon=8, width=32, depth=3, heads=2, latent_tokens=2,
                  backbone_hidden=32)
FCFG = FlowConfig()
# Where the tau distribution is beside the point: uniform tau compiles much faster than Beta(2,2) on CPU.
FCFG_U = FlowConfig(tau_dist="uniform")
H, A = CFG.horizon, CFG.action_dim
_init = jax.jit(model.init, static_argnums=1)


@pytest.fixture(scope="module")
def policy():
    return _init(jax.random.key(0), CFG)


def _acnet_params(policy, acfg, seed=1):
    return acnet.init(jax.random.key(seed), CFG, acfg, policy["pool"])


def _batch(b, seed=0, cfg=CFG):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return data.ChunkDataset(obs=jax.random.uniform(k1, (b, cfg.obs_dim), minval=-1, maxval=1),
                             task=jnp.zeros((b,), jnp.int32),
                             chunks=jax.random.uniform(k2, (b, cfg.horizon, cfg.action_dim), minval=-1, maxval=1),
                             mask=jnp.ones((b, cfg.horizon), bool))


# ---- ACNet at initialisation is the base policy ------------------------------------------------


@functools.partial(jax.jit, static_argnums=(0,))
def _velocities_with_and_without(acfg, policy, acn, latent, x, tau, delay_action, d, key):
    res = acnet.residuals(acn, CFG, acfg, delay_action, d, key)
    return (model.velocity(policy, CFG, latent, x, tau, res), model.velocity(policy, CFG, latent, x, tau),
            res)


# Pad modes and injection sets are independent code paths: each pad with the default S, each S with the
# default pad (the full product only multiplies compiles).
@pytest.mark.parametrize("pad,inject", [("learnable", (-1,)), ("zero", (-1,)), ("noise", (-1,)),
                                        ("learnable", (0,)), ("learnable", (0, 2)), ("learnable", (0, 1, 2))])
def test_acnet_at_init_is_bit_identical_to_base(policy, pad, inject):
    acfg = ACNetConfig(pad=pad, inject=inject, heads=2)
    acn = _acnet_params(policy, acfg)
    keys = jax.random.split(jax.random.key(3), 4)
    latent = model.encode(policy, CFG, jax.random.normal(keys[0], (5,)), jnp.int32(0))
    for d in range(5):
        kk = jax.random.split(jax.random.fold_in(keys[1], d), 4)
        x = jax.random.uniform(kk[0], (H, A), minval=-1, maxval=1)
        delay_action = jax.random.uniform(kk[1], (H, A), minval=-1, maxval=1)
        tau = jax.random.uniform(kk[2], ())
        v_acn, v_base, res = _velocities_with_and_without(acfg, policy, acn, latent, x, tau, delay_action,
                                                          jnp.int32(d), kk[3])
        assert res.shape == (CFG.depth, CFG.width)
        np.testing.assert_array_equal(res, 0.0)
        np.testing.assert_array_equal(v_acn, v_base)


def test_acnet_scheme_at_init_samples_the_base_chunk(policy):
    acfg = ACNetConfig(heads=2)
    merged = acnet.merge(*acnet.split(policy))
    params_acn = {"policy": merged, "acnet": _acnet_params(policy, acfg)}
    naive = schemes.make_scheme("naive", CFG, FCFG, e=3)
    acn = schemes.make_scheme("acnet", CFG, FCFG, e=3, acfg=acfg)
    latent = model.encode(policy, CFG, jnp.ones((5,)) * 0.3, jnp.int32(0))
    prev = jax.random.uniform(jax.random.key(4), (H, A), minval=-1, maxval=1)
    key = jax.random.key(5)
    _, kn = jax.random.split(key)          # the acnet scheme draws its noise from the second half
    for d in range(5):
        a = jax.jit(acn)(params_acn, latent, prev, jnp.int32(d), key)
        b = jax.jit(naive)({"policy": policy}, latent, prev, jnp.int32(d), kn)
        np.testing.assert_array_equal(a, b)


def test_acnet_changes_velocity_once_z_is_nonzero(policy):
    # Control for the identity test: the residual path is live, and it depends on the delay action.
    acfg = ACNetConfig(heads=2)
    acn = _acnet_params(policy, acfg)
    # Random Z: a residual that is uniform over the width would be erased by the next LayerNorm.
    kz = jax.random.split(jax.random.key(9), 2)
    acn["zero"] = {"w": 0.3 * jax.random.normal(kz[0], acn["zero"]["w"].shape),
                   "b": 0.3 * jax.random.normal(kz[1], acn["zero"]["b"].shape)}
    latent = model.encode(policy, CFG, jnp.zeros((5,)), jnp.int32(0))
    x = jnp.zeros((H, A))
    da1 = jnp.full((H, A), 0.5)
    t = jnp.float32(0.5)
    v1, v0, _ = _velocities_with_and_without(acfg, policy, acn, latent, x, t, da1, jnp.int32(2), jax.random.key(0))
    v2, _, _ = _velocities_with_and_without(acfg, policy, acn, latent, x, t, -da1, jnp.int32(2), jax.random.key(0))
    assert float(jnp.abs(v1 - v0).max()) > 1e-3
    assert float(jnp.abs(v1 - v2).max()) > 1e-4
    # Rows >= d of the delay action are padding: changing them must not matter (learnable pad).
    da3 = da1.at[2:].set(-7.0)
    v3, _, _ = _velocities_with_and_without(acfg, policy, acn, latent, x, t, da3, jnp.int32(2), jax.random.key(0))
    np.testing.assert_array_equal(v1, v3)


def test_residuals_only_on_injected_blocks(policy):
    acfg = ACNetConfig(heads=2, inject=(0, 2))
    acn = _acnet_params(policy, acfg)
    acn["zero"]["b"] = acn["zero"]["b"] + 1.0
    res = acnet.residuals(acn, CFG, acfg, jnp.zeros((H, A)), jnp.int32(1))
    assert float(jnp.abs(res[0]).min()) > 0 and float(jnp.abs(res[2]).min()) > 0
    np.testing.assert_array_equal(res[1], 0.0)
    assert ACNetConfig(inject=(-1,)).inject_blocks(3) == (2,)


def test_pad_modes(policy):
    da = jnp.arange(H * A, dtype=jnp.float32).reshape(H, A)
    for pad in ("learnable", "zero", "noise"):
        acfg = ACNetConfig(pad=pad, heads=2)
        acn = _acnet_params(policy, acfg)
        out = acnet.pad_delay_action(acn, acfg, da, jnp.int32(3), jax.random.key(0))
        np.testing.assert_array_equal(out[:3], da[:3])
        fill = {"learnable": acn["pad_tokens"][3:], "zero": jnp.zeros((H - 3, A))}.get(pad)
        if fill is not None:
            np.testing.assert_array_equal(out[3:], fill)
        else:
            assert float(jnp.abs(out[3:]).max()) <= 1.0 and float(jnp.abs(out[3:]).min()) > 0
    with pytest.raises(ValueError, match="noise"):
        acfg = ACNetConfig(pad="noise", heads=2)
        acnet.pad_delay_action(_acnet_params(policy, acfg), acfg, da, 3, None)


# ---- parameter split and report ----------------------------------------------------------------


def test_param_report_adds_up(policy):
    acfg = ACNetConfig(heads=2)
    acn = _acnet_params(policy, acfg)
    r = acnet.param_report(policy, acn)
    frozen, head = acnet.split(policy)
    assert set(frozen) == {"backbone", "expert"} and set(head) == {"pool"}
    assert r["backbone"] + r["expert_blocks"] == model.count_params(frozen)
    assert r["pool"] == model.count_params(policy["pool"]) and r["acnet"] == model.count_params(acn)
    assert r["total"] == model.count_params(policy) + model.count_params(acn)
    assert r["backbone"] + r["expert_blocks"] + r["pool"] + r["acnet"] == r["total"]
    assert r["trainable"] == r["pool"] + r["acnet"]
    assert r["trainable_pct"] == pytest.approx(100.0 * r["trainable"] / r["total"])
    r0 = acnet.param_report(policy)
    assert r0["acnet"] == 0 and r0["trainable"] == r0["pool"] and r0["total"] == model.count_params(policy)
    assert acnet.merge(frozen, head) == policy


# ---- one stage-2 step --------------------------------------------------------------------------


def _tiny_episodes():
    rng = np.random.default_rng(0)
    e, t = 2, 12
    obs = rng.normal(size=(e, t, CFG.obs_dim)).astype(np.float32)
    act = rng.normal(size=(e, t, A)).astype(np.float32)
    valid = np.ones((e, t), bool)
    valid[1, 9:] = False
    return obs, act, valid


def test_stage2_step_moves_only_the_trainable_tree(policy):
    ds, _ = data.from_episodes(*_tiny_episodes(), horizon=H)
    assert ds.size == 21 and ds.chunks.shape == (21, H, A)
    acfg = ACNetConfig(heads=2)
    tcfg = TrainConfig(batch_size=ds.size, num_delays=3)
    frozen, head = acnet.split(policy)
    trainable = {"pool": head["pool"], "acnet": _acnet_params(policy, acfg)}
    frozen_before = jax.tree.map(np.array, frozen)
    before = jax.tree.map(np.array, trainable)
    # No weight decay, so a parameter moves only if its gradient is nonzero.
    ocfg = optim.OptimConfig(lr=1e-3, weight_decay=0.0, warmup_steps=0, schedule="constant")
    epoch = train.make_epoch(train.acnet_loss_fn(CFG, acfg, FCFG_U, tcfg), ocfg, tcfg.batch_size)
    opt = optim.init(trainable)
    t1, opt1, m = epoch(trainable, opt, frozen, ds, jax.random.key(0))
    assert int(opt1.step) == 1 and np.isfinite(float(m["loss"]))
    jax.tree.map(np.testing.assert_array_equal, frozen, frozen_before)
    assert jax.tree.structure(t1) == jax.tree.structure(trainable)

    def moved(a, b):
        return float(np.abs(np.asarray(a) - np.asarray(b)).max()) > 0

    assert moved(t1["acnet"]["zero"]["w"], before["acnet"]["zero"]["w"])      # Z starts at zero and moves
    assert np.abs(np.asarray(t1["acnet"]["zero"]["w"])).max() > 0
    assert moved(t1["pool"]["proj"]["w"], before["pool"]["proj"]["w"])
    assert moved(t1["pool"]["head"]["l1"]["w"], before["pool"]["head"]["l1"]["w"])
    # With Z = 0 the encoder gets no gradient at step 1 (ControlNet zero-init); after Z moves, it does.
    enc = lambda t: t["acnet"]["blocks"]["ff"]["l0"]["w"]
    np.testing.assert_array_equal(enc(t1), enc(before))
    t2, opt2, _ = epoch(t1, opt1, frozen, ds, jax.random.key(1))
    assert moved(enc(t2), enc(t1)) and moved(t2["acnet"]["pad_tokens"], t1["acnet"]["pad_tokens"])
    jax.tree.map(np.testing.assert_array_equal, frozen, frozen_before)


# ---- the backbone runs once per sample, whatever K ---------------------------------------------


def _encode_calls(jaxpr):
    """(eqn) list of jit calls named "encode", searching sub-jaxprs (scan/cond/jit bodies) too."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in ("pjit", "jit") and eqn.params.get("name") == "encode":
            found.append(eqn)
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                if hasattr(sub, "eqns"):
                    found += _encode_calls(sub)
                elif hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                    found += _encode_calls(sub.jaxpr)
    return found


@pytest.mark.parametrize("k", [1, 16])
def test_acnet_loss_encodes_once_per_sample(policy, k):
    b = 4
    acfg = ACNetConfig(heads=2)
    frozen, head = acnet.split(policy)
    trainable = {"pool": head["pool"], "acnet": _acnet_params(policy, acfg)}
    loss = lambda tr, fr, batch, key: losses.acnet_loss(tr, fr, CFG, acfg, FCFG, DelayDist(), k, 0.1, batch, key)
    for fn in (loss, jax.grad(lambda *a: loss(*a)[0])):   # forward, and the training gradient
        jaxpr = jax.make_jaxpr(fn)(trainable, frozen, _batch(b), jax.random.key(0)).jaxpr
        calls = _encode_calls(jaxpr)
        assert len(calls) == 1
        # encode(params, cfg, obs, task): the data inputs come last and are batched over B, not B * K.
        assert [v.aval.shape for v in calls[0].invars[-2:]] == [(b, CFG.obs_dim), (b,)]


def test_acnet_loss_reports_the_executable_tokens_loss(policy):
    """fm_exec: the flow-matching error on tokens i >= d only (a diagnostic); all of fm when every d is 0."""
    acfg = ACNetConfig(heads=2)
    frozen, head = acnet.split(policy)
    trainable = {"pool": head["pool"], "acnet": _acnet_params(policy, acfg)}
    batch, key = _batch(4), jax.random.key(3)
    _, m0 = losses.acnet_loss(trainable, frozen, CFG, acfg, FCFG, DelayDist("uniform", 0), 2, 0.0, batch, key)
    np.testing.assert_allclose(m0["fm_exec"], m0["fm"], rtol=1e-6)
    # d up to H - 1: recompute by hand from the same draws (d, tau, z as acnet_loss splits the key)
    dist = DelayDist("uniform", H - 1)
    _, m = losses.acnet_loss(trainable, frozen, CFG, acfg, FCFG, dist, 2, 0.0, batch, key)
    kd, kn, kp = jax.random.split(key, 3)
    d = losses.sample_delay(kd, (4, 2), dist)
    tau, z = losses._noisy(kn, batch.chunks, FCFG, (4, 2))
    latent = jax.vmap(model.encode, (None, None, 0, 0))(frozen, CFG, batch.obs, batch.task)
    pk = jax.random.split(kp, (4, 2))
    params = acnet.merge(frozen, {"pool": trainable["pool"]})

    def one(lat, x0, d, tau, z, k):
        res = acnet.residuals(trainable["acnet"], CFG, acfg, x0, d, k)
        return model.velocity(params, CFG, lat, flow.interpolate(x0, z, tau), tau, res)

    v = jax.vmap(jax.vmap(one, (None, None, 0, 0, 0, 0)))(latent, batch.chunks, d, tau, z, pk)
    err = np.sum((np.asarray(v) - np.asarray(flow.target_velocity(batch.chunks[:, None], z))) ** 2, -1)
    keep = np.asarray(batch.mask)[:, None] & (np.arange(H) >= np.asarray(d)[..., None])
    assert 0 < keep.sum() < keep.size
    np.testing.assert_allclose(m["fm_exec"], err[keep].mean(), rtol=1e-5)
    assert abs(float(m["fm_exec"]) - float(m["fm"])) > 1e-6


# ---- bad input ---------------------------------------------------------------------------------


def test_bad_shapes_raise(policy):
    latent = model.encode(policy, CFG, jnp.zeros((5,)), jnp.int32(0))
    with pytest.raises(ValueError, match="action"):
        model.velocity(policy, CFG, latent, jnp.zeros((H, A + 1)), 0.5)
    with pytest.raises(ValueError, match="action"):
        model.velocity(policy, CFG, latent, jnp.zeros((H + 1, A)), 0.5)
    with pytest.raises(ValueError, match="obs_dim"):
        model.encode(policy, CFG, jnp.zeros((6,)), jnp.int32(0))
    acfg = ACNetConfig(heads=2)
    acn = _acnet_params(policy, acfg)
    with pytest.raises(ValueError, match="delay action"):
        acnet.residuals(acn, CFG, acfg, jnp.zeros((H - 1, A)), jnp.int32(1))
    with pytest.raises(ValueError, match="delay action"):
        acnet.residuals(acn, CFG, acfg, jnp.zeros((H, A + 1)), jnp.int32(1))
    # The same errors surface through the batched losses (at trace time: jit, nothing runs).
    base = jax.jit(lambda bt: losses.base_loss(policy, CFG, FCFG, bt, jax.random.key(0)))
    with pytest.raises(ValueError, match="action"):
        base(_batch(2).replace(chunks=jnp.zeros((2, H, A + 1))))
    with pytest.raises(ValueError, match="obs_dim"):
        base(_batch(2).replace(obs=jnp.zeros((2, 7))))


def test_config_errors_name_the_value(policy):
    with pytest.raises(ValueError, match="width=33"):
        ModelConfig(obs_dim=5, action_dim=2, width=33, heads=2)
    with pytest.raises(ValueError, match="horizon"):
        ModelConfig(obs_dim=5, action_dim=2, horizon=0)
    with pytest.raises(ValueError, match="'bogus'"):
        ACNetConfig(pad="bogus")
    with pytest.raises(ValueError, match="inject block 3 out of range"):
        acnet.init(jax.random.key(0), CFG, ACNetConfig(inject=(3,), heads=2), policy["pool"])
    with pytest.raises(ValueError, match="-4"):
        ACNetConfig(inject=(-4,)).inject_blocks(3)
    with pytest.raises(ValueError, match="repeats"):
        ACNetConfig(inject=(2, -1)).inject_blocks(3)
    with pytest.raises(ValueError, match="heads must be >= 1, got 0"):
        ACNetConfig(heads=0)
    cfg30 = ModelConfig(obs_dim=5, action_dim=2, horizon=8, width=30, depth=3, heads=2)
    with pytest.raises(ValueError, match="heads=4 does not divide ModelConfig.width=30"):
        acnet.init(jax.random.key(0), cfg30, ACNetConfig(heads=4), policy["pool"])   # checked before use
    with pytest.raises(ValueError, match="'sometimes'"):
        DelayDist(kind="sometimes")
    with pytest.raises(ValueError, match="'gaussian'"):
        FlowConfig(tau_dist="gaussian")


def test_from_episodes_rejects_nan_naming_the_index():
    obs, act, valid = _tiny_episodes()
    bad = obs.copy()
    bad[1, 3, 2] = np.nan
    with pytest.raises(ValueError, match=r"observations.*\(1, 3, 2\)"):
        data.from_episodes(bad, act, valid, horizon=H)
    bad = act.copy()
    bad[0, 5, 1] = np.inf
    with pytest.raises(ValueError, match=r"actions.*\(0, 5, 1\)"):
        data.from_episodes(obs, bad, valid, horizon=H)
    # NaN in the padding after an episode's end is not data: accepted.
    pad = act.copy()
    pad[1, 10] = np.nan
    ds, _ = data.from_episodes(obs, pad, valid, horizon=H)
    assert np.isfinite(np.asarray(ds.chunks)).all()
    with pytest.raises(ValueError, match="horizon"):
        data.from_episodes(obs, act, valid, horizon=0)


def test_from_episodes_chunks_and_mask():
    obs, act, valid = _tiny_episodes()
    ds, stats = data.from_episodes(obs, act, valid, horizon=H)
    raw = np.asarray(data.unnormalize_act(stats, ds.chunks))
    # Row 9 of the dataset is episode 0, step 9: actions 9, 10, 11, then the last action repeated, masked.
    np.testing.assert_allclose(raw[9, :3], act[0, 9:12], atol=1e-5)
    np.testing.assert_allclose(raw[9, 3:], np.repeat(act[0, 11:12], H - 3, 0), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(ds.mask[9]), np.arange(H) < 3)
    # Episode 1 is 9 steps long: its step 5 (dataset row 12 + 5) sees 4 in-episode actions.
    np.testing.assert_array_equal(np.asarray(ds.mask[17]), np.arange(H) < 4)
    assert float(jnp.abs(ds.chunks).max()) <= 1.0 + 1e-6


# ---- Training-time RTC loss --------------------------------------------------------------------


def test_training_rtc_loss_excludes_the_prefix(policy):
    b = 16
    dist = DelayDist("exp", 4)
    batch = _batch(b, seed=3)
    key = jax.random.key(7)
    loss = jax.jit(lambda bt: losses.training_rtc_loss(policy, CFG, FCFG_U, dist, bt, key)[0])
    # Reproduce the loss's own draws: d from the first key half, (tau, z) from the second.
    kd, kn = jax.random.split(key)
    d = np.asarray(losses.sample_delay(kd, (b,), dist))
    assert (d > 0).sum() >= 4, d
    prefix = np.arange(H)[None] < d[:, None]

    # 1) Masking out prefix tokens changes nothing (they are already excluded) ...
    ref = float(loss(batch))
    no_prefix = batch.replace(mask=jnp.asarray(np.asarray(batch.mask) & ~prefix))
    assert float(loss(no_prefix)) == ref
    # ... while masking out one non-prefix token does change it (the check can fail).
    m = np.asarray(batch.mask).copy()
    i = int(np.argmax(d > 0))
    m[i, d[i]] = False
    assert float(loss(batch.replace(mask=jnp.asarray(m)))) != ref

    @jax.jit
    def independent(tau_tok, x):
        latent = jax.vmap(model.encode, (None, None, 0, 0))(policy, CFG, batch.obs, batch.task)
        v = jax.vmap(model.velocity, (None, None, 0, 0, 0))(policy, CFG, latent, x, tau_tok)
        # d = 0 always: the base loss on the same noise draws.
        d0 = losses.training_rtc_loss(policy, CFG, FCFG_U, DelayDist("uniform", 0), batch, key)[0]
        return v, d0, losses.base_loss(policy, CFG, FCFG_U, batch, kn)[0]

    # 2) An independent recomputation: prefix given clean at tau = 1, error only on the rest.
    kt, kz = jax.random.split(kn)
    tau = np.asarray(jax.random.uniform(kt, (b,)))
    z = np.asarray(jax.random.uniform(kz, (b, H, A), minval=-1.0, maxval=1.0))
    x0 = np.asarray(batch.chunks)
    tau_tok = np.where(prefix, 1.0, tau[:, None]).astype(np.float32)
    x = np.where(prefix[..., None], x0, (1 - tau_tok[..., None]) * z + tau_tok[..., None] * x0)
    v, d0, base = independent(jnp.asarray(tau_tok), jnp.asarray(x))
    err = ((np.asarray(v) - (x0 - z)) ** 2).sum(-1)
    assert ref == pytest.approx(err[~prefix].mean(), rel=1e-5)
    # 3) With d = 0 always, it is the base loss on the same noise draws.
    assert float(d0) == pytest.approx(float(base), rel=1e-6)


def test_split_scan_matches_single_scan_and_skips_frozen_backward(policy):
    # first_residual runs the blocks before the injection as their own scan: same values (to float
    # rounding: two programs), and the gradient w.r.t. the residual does not depend on that split.
    acfg = ACNetConfig(heads=2, inject=(2,))
    acn = _acnet_params(policy, acfg)
    acn = {**acn, "zero": jax.tree.map(lambda z: jax.random.normal(jax.random.key(7), z.shape) * 0.1, acn["zero"])}
    latent = model.encode(policy, CFG, jnp.ones((5,)) * 0.2, jnp.int32(0))
    x = jax.random.uniform(jax.random.key(8), (H, A), minval=-1, maxval=1)
    first = acnet.first_block(CFG, acfg)
    assert first == 2

    def v(a, k):
        res = acnet.residuals(a, CFG, acfg, x, jnp.int32(2))
        return model.velocity(policy, CFG, latent, x, jnp.float32(0.4), res, k)

    np.testing.assert_allclose(v(acn, first), v(acn, 0), atol=1e-5)
    g_split = jax.grad(lambda a: jnp.sum(v(a, first) ** 2))(acn)
    g_one = jax.grad(lambda a: jnp.sum(v(a, 0) ** 2))(acn)
    jax.tree.map(lambda p, q: np.testing.assert_allclose(p, q, rtol=1e-4, atol=1e-6), g_split, g_one)
    assert float(jnp.abs(g_split["zero"]["w"]).sum()) > 0
    with pytest.raises(ValueError, match="first_residual=8"):
        model.velocity(policy, CFG, latent, x, jnp.float32(0.4), None, 8)
