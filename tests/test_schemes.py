"""Deployment schemes: RTC masks and guidance weight (REFERENCE.md §4), the guidance hook, prefix
reproduction, Training-time RTC's prefix, BID's selection, errors, and jit with a traced delay."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import acnet, flow, model, schemes
from acnet_jax.config import ACNetConfig, FlowConfig, ModelConfig

CFG = ModelConfig(obs_dim=5, action_dim=2, horizon=8, width=32, depth=3, heads=2, latent_tokens=2,
                  backbone_hidden=32)
FCFG = FlowConfig()          # 5 Euler steps, as the Kinetix protocol
ACFG = ACNetConfig(heads=2)
H, A, E = CFG.horizon, CFG.action_dim, 3


@pytest.fixture(scope="module")
def setup():
    policy = jax.jit(model.init, static_argnums=1)(jax.random.key(0), CFG)
    params = {"policy": policy, "acnet": acnet.init(jax.random.key(1), CFG, ACFG, policy["pool"])}
    latent = model.encode(policy, CFG, jnp.full((5,), 0.2), jnp.int32(0))
    return params, latent


_TRACES: dict = {}


@functools.cache
def _scheme(name):
    """One jitted scheme per name; d is a traced argument, so one compile serves every d."""
    fn = schemes.make_scheme(name, CFG, FCFG, E, acfg=ACFG)

    def counted(*args):
        _TRACES[name] = _TRACES.get(name, 0) + 1   # runs at trace time only
        return fn(*args)

    return jax.jit(counted)


def _prev(seed):
    return jax.random.uniform(jax.random.key(100 + seed), (H, A), minval=-1.0, maxval=1.0)


# ---- masks and the guidance weight -------------------------------------------------------------


def test_soft_mask_matches_reference_example():
    np.testing.assert_allclose(schemes.soft_mask(8, 3, 2), [1, 1, .488, .189, .041, 0, 0, 0], atol=1e-3)


def test_soft_mask_against_formula():
    for h, e, d in [(8, 3, 0), (8, 4, 4), (8, 1, 3), (50, 25, 10)]:
        i = np.arange(h)
        w = np.clip((d - 1 - i) / (h - e - d + 1) + 1, 0, 1)
        ref = np.where(i < d, 1.0, np.where(i < h - e, w * np.expm1(w) / (np.e - 1), 0.0))
        np.testing.assert_allclose(schemes.soft_mask(h, e, d), ref, atol=1e-6)
        assert np.all(np.diff(np.asarray(schemes.soft_mask(h, e, d))) <= 1e-7)   # non-increasing
    # d traced
    np.testing.assert_allclose(jax.jit(lambda d: schemes.soft_mask(8, 3, d))(2), schemes.soft_mask(8, 3, 2))


def test_hard_mask():
    np.testing.assert_array_equal(schemes.hard_mask(8, 3), [1, 1, 1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(schemes.hard_mask(8, 0), np.zeros(8))
    np.testing.assert_array_equal(jax.jit(lambda d: schemes.hard_mask(8, d))(5), np.arange(8) < 5)


@pytest.mark.parametrize("beta", [5.0, 100.0])
def test_guidance_weight(beta):
    assert float(schemes.guidance_weight(jnp.float32(0.0), beta)) == beta
    for t in (0.1, 0.3, 0.5, 0.7, 0.9):
        formula = (1 - t) / t * ((1 - t) ** 2 + t ** 2) / (1 - t) ** 2
        assert float(schemes.guidance_weight(jnp.float32(t), beta)) == pytest.approx(min(beta, formula), rel=1e-5)
    assert float(schemes.guidance_weight(jnp.float32(0.5), beta)) == pytest.approx(2.0)
    assert float(schemes.guidance_weight(jnp.float32(1.0), beta)) == beta


# ---- the hooks, against closed forms ------------------------------------------------------------


def test_rtc_hook_equals_closed_form_for_a_linear_field():
    # v(x) = x M + c: x1_hat = x + (1-t) v, so J^T err = err + (1-t) err M^T exactly.
    k = jax.random.split(jax.random.key(0), 4)
    m = jax.random.normal(k[0], (A, A))
    c = jax.random.normal(k[1], (A,))
    x = jax.random.normal(k[2], (H, A))
    y = jax.random.normal(k[3], (H, A))
    w = schemes.soft_mask(H, E, 2)
    v_fn = lambda x_, t: x_ @ m + c
    for t in (0.0, 0.4, 0.8):
        x_used, v = schemes.rtc_hook(y, w, 5.0)(v_fn, x, jnp.float32(t))
        np.testing.assert_array_equal(x_used, x)
        err = (y - (x + (1 - t) * v_fn(x, t))) * w[:, None]
        g = err + (1 - t) * err @ m.T
        ref = v_fn(x, t) + float(schemes.guidance_weight(jnp.float32(t), 5.0)) * g
        np.testing.assert_allclose(v, ref, rtol=1e-5, atol=1e-5)


def test_prefix_hook_overwrites_prefix_at_time_one():
    y = jnp.full((H, A), 7.0)
    x = jnp.zeros((H, A))
    seen_tau = lambda x_, t: jnp.broadcast_to(jnp.asarray(t)[..., None], x_.shape)   # v = the time it got
    for d in range(5):
        x_used, v = schemes.prefix_hook(y, d)(seen_tau, x, jnp.float32(0.4))
        np.testing.assert_array_equal(x_used[:d], y[:d])
        np.testing.assert_array_equal(x_used[d:], x[d:])
        np.testing.assert_array_equal(v[:d], 1.0)
        np.testing.assert_allclose(v[d:], 0.4)


# ---- schemes on a randomly initialised model ---------------------------------------------------


def test_rtc_reproduces_the_prefix(setup):
    """Measured (seed 0, 5 steps, beta 5, 64 prevs): prefix |new - prev| mean 0.009-0.014 (max 0.07-0.15)
    for rtc / rtc_hard at d = 1, 3, 5; naive mean 0.69-0.73 (max 2.3).

    A huge beta does not help: at tau = 0 the weight *is* beta (the formula is infinite there), and an Euler
    step with weight w is only stable for w * dt < 2; beta = 1e4 diverges (errors ~ 10 to 60). The
    reference beta = 5 = 1 / dt jumps straight to the prefix at the first step."""
    params, latent = setup
    for d in (1, 3, 5):
        errs = {n: [] for n in ("naive", "rtc", "rtc_hard")}
        for s in range(8):
            prev = _prev(s)
            for n in errs:
                out = _scheme(n)(params, latent, prev, jnp.int32(d), jax.random.key(s))
                errs[n].append(np.abs(np.asarray(out[:d] - prev[:d])))
        e = {n: np.stack(v) for n, v in errs.items()}
        for n in ("rtc", "rtc_hard"):
            assert e[n].mean() < 0.05 and e[n].max() < 0.4, (n, d, e[n].mean(), e[n].max())
        assert e["naive"].mean() > 0.3, e["naive"].mean()


def test_rtc_hard_with_no_prefix_is_naive(setup):
    params, latent = setup
    prev, key = _prev(0), jax.random.key(3)
    a = _scheme("rtc_hard")(params, latent, prev, jnp.int32(0), key)
    b = _scheme("naive")(params, latent, prev, jnp.int32(0), key)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_training_rtc_prefix_is_exactly_prev(setup):
    params, latent = setup
    prev = _prev(1)
    naive = _scheme("naive")(params, latent, prev, jnp.int32(0), jax.random.key(4))
    for d in range(5):
        out = _scheme("training_rtc")(params, latent, prev, jnp.int32(d), jax.random.key(4))
        np.testing.assert_array_equal(out[:d], prev[:d])
        if d == 0:   # nothing to overwrite: the plain sample
            np.testing.assert_allclose(out, naive, atol=1e-6)
        else:
            assert float(jnp.abs(out[d:] - naive[d:]).max()) > 1e-4   # the prefix conditions the rest


def test_bid_returns_the_minimum_cost_candidate(setup):
    params, latent = setup
    n = schemes.SchemeConfig().bid_samples
    naive = schemes.make_scheme("naive", CFG, FCFG, E)
    cand_fn = jax.jit(lambda key: jax.vmap(lambda kk: naive(params, latent, None, 0, kk))(jax.random.split(key, n)))
    for d, seed in [(1, 0), (2, 1), (3, 2)]:
        prev, key = _prev(seed), jax.random.key(50 + seed)
        cands = np.asarray(cand_fn(key))                              # (N, H, A), BID's own key split
        w = np.asarray(schemes.soft_mask(H, E, d))
        cost = (w * np.linalg.norm(cands - np.asarray(prev), axis=-1)).sum(-1)
        assert len(np.unique(np.round(cost, 5))) == n                # candidates differ: argmin is meaningful
        out = np.asarray(_scheme("bid")(params, latent, prev, jnp.int32(d), key))
        np.testing.assert_allclose(out, cands[np.argmin(cost)], atol=1e-5)
        assert np.abs(out - cands[np.argsort(cost)[1]]).max() > 1e-3


def test_make_scheme_errors():
    with pytest.raises(ValueError, match=r"'bogus'.*naive.*acnet_rtc"):
        schemes.make_scheme("bogus", CFG, FCFG, E)
    for name in ("acnet", "acnet_rtc"):
        with pytest.raises(ValueError, match=f"'{name}'.*ACNetConfig"):
            schemes.make_scheme(name, CFG, FCFG, E)


@pytest.mark.parametrize("name", schemes.SCHEMES)
def test_every_scheme_jits_with_a_traced_delay(setup, name):
    params, latent = setup
    prev = _prev(2)
    f = _scheme(name)
    outs = [f(params, latent, prev, jnp.int32(d), jax.random.key(7)) for d in (0, 2, 4)]
    for o in outs:
        assert o.shape == (H, A) and bool(jnp.all(jnp.isfinite(o)))
    assert _TRACES[name] == 1            # traced once for every d
    # Also under vmap over d (the rollout sweeps do this); two representatives, compiles are slow on CPU.
    if name in ("naive", "acnet"):
        many = jax.jit(jax.vmap(schemes.make_scheme(name, CFG, FCFG, E, acfg=ACFG), (None, None, None, 0, None)))
        out = many(params, latent, prev, jnp.array([0, 2, 4]), jax.random.key(7))
        np.testing.assert_allclose(out, jnp.stack(outs), atol=1e-5)
