"""Flow-matching convention (data at tau = 1) and the Euler sampler, then an end-to-end check that the
real model + base loss + optimiser learn a bimodal 2-D target."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import data, flow, model, optim, train
from acnet_jax.config import FlowConfig, ModelConfig

H, A = 8, 2


def _xz(seed=0):
    k0, k1 = jax.random.split(jax.random.key(seed))
    return jax.random.normal(k0, (H, A)), jax.random.uniform(k1, (H, A), minval=-1.0, maxval=1.0)


# ---- convention -------------------------------------------------------------------------------


def test_interpolate_endpoints_and_target():
    x0, z = _xz()
    np.testing.assert_array_equal(flow.interpolate(x0, z, 1.0), x0)   # data at tau = 1
    np.testing.assert_array_equal(flow.interpolate(x0, z, 0.0), z)    # noise at tau = 0
    np.testing.assert_allclose(flow.interpolate(x0, z, 0.25), 0.75 * z + 0.25 * x0, rtol=1e-6)
    np.testing.assert_array_equal(flow.target_velocity(x0, z), x0 - z)
    # The target is the time derivative of the path.
    eps = 1e-2
    fd = (flow.interpolate(x0, z, 0.5 + eps) - flow.interpolate(x0, z, 0.5 - eps)) / (2 * eps)
    np.testing.assert_allclose(fd, flow.target_velocity(x0, z), atol=1e-4)


def test_per_token_tau_broadcasts_over_action_dims():
    x0, z = _xz(1)
    tau = jnp.linspace(0.0, 1.0, H)
    x = flow.interpolate(x0, z, tau)
    assert x.shape == (H, A)
    for i in range(H):  # row i uses its own tau_i, on every action dim
        np.testing.assert_allclose(x[i], flow.interpolate(x0[i], z[i], tau[i]), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(x[-1], x0[-1])
    np.testing.assert_array_equal(x[0], z[0])
    # One-step estimate x + (1 - tau) v is exact on the straight path, scalar or per-token tau.
    v = flow.target_velocity(x0, z)
    np.testing.assert_allclose(flow.denoised_estimate(x, tau, v), x0, atol=1e-6)
    np.testing.assert_allclose(flow.denoised_estimate(flow.interpolate(x0, z, 0.3), 0.3, v), x0, atol=1e-6)


# ---- Euler sampler ----------------------------------------------------------------------------


@pytest.mark.parametrize("num_steps", [1, 3, 10])
def test_euler_constant_field_is_exact(num_steps):
    x0, z = _xz(2)
    out = flow.euler_sample(lambda x, t: x0 - z, z, num_steps)
    np.testing.assert_allclose(out, x0, atol=1e-5)


@pytest.mark.parametrize("num_steps", [2, 5, 10])
def test_euler_straight_path_field_lands_on_data(num_steps):
    # v(x, t) = (x0 - x) / (1 - t): Euler from t_k = k/n moves x_k exactly along (1 - t) z + t x0,
    # and the last step (1 - t = 1/n) lands on x0.
    x0, z = _xz(3)
    out = flow.euler_sample(lambda x, t: (x0 - x) / (1.0 - t), z, num_steps)
    np.testing.assert_allclose(out, x0, atol=1e-5)


def test_euler_linear_field_matches_closed_form():
    # v = c x: every Euler step multiplies by (1 + c dt), so n steps give z (1 + c/n)^n.
    _, z = _xz(4)
    for n in (1, 4, 7):
        out = flow.euler_sample(lambda x, t: -0.7 * x, z, n)
        np.testing.assert_allclose(out, z * (1.0 - 0.7 / n) ** n, rtol=1e-5)


def test_euler_hook_called_once_per_step_with_the_right_times():
    _, z = _xz(5)
    n = 7
    zero_field = lambda x, t: jnp.zeros_like(x)

    # The hook sees the times 0, 1/n, ..., (n-1)/n: returning v = tau adds dt * sum_k k/n.
    out = flow.euler_sample(zero_field, z, n, hook=lambda v_fn, x, tau: (x, v_fn(x, tau) + tau))
    np.testing.assert_allclose(out, z + (1.0 / n) * sum(k / n for k in range(n)), rtol=1e-5)

    # The hook's state change is used: +1 per call, the velocity adds nothing.
    out = flow.euler_sample(zero_field, z, n, hook=lambda v_fn, x, tau: (x + 1.0, v_fn(x, tau)))
    np.testing.assert_allclose(out, z + n, rtol=1e-6)

    # The update uses the hook's x, not the pre-hook one: pinning x to 0 leaves only dt * v of the last step.
    out = flow.euler_sample(lambda x, t: jnp.ones_like(x), z, n,
                            hook=lambda v_fn, x, tau: (jnp.zeros_like(x), v_fn(x, tau)))
    np.testing.assert_allclose(out, jnp.full_like(z, 1.0 / n), rtol=1e-6)


def test_euler_sample_jits_and_vmaps():
    x0, z = _xz(6)
    f = jax.jit(jax.vmap(lambda zz: flow.euler_sample(lambda x, t: x0 - zz, zz, 4)))
    out = f(jnp.stack([z, -z]))
    np.testing.assert_allclose(out, jnp.stack([x0, x0]), atol=1e-5)


def test_sample_tau_and_noise_ranges():
    k = jax.random.key(0)
    tb = flow.sample_tau(k, (20000,), FlowConfig(tau_dist="beta"))
    assert float(tb.min()) >= 0.0 and float(tb.max()) <= 1.0
    assert abs(float(tb.mean()) - 0.5) < 0.01 and abs(float(tb.var()) - 0.05) < 0.005  # Beta(2,2): var 1/20
    tu = flow.sample_tau(k, (20000,), FlowConfig(tau_dist="uniform"))
    assert abs(float(tu.var()) - 1 / 12) < 0.005
    zu = flow.sample_noise(k, (20000, 2), FlowConfig(noise="uniform"))
    assert float(zu.min()) >= -1.0 and float(zu.max()) <= 1.0 and float(jnp.abs(zu).max()) > 0.99
    zn = flow.sample_noise(k, (20000, 2), FlowConfig(noise="normal"))
    assert abs(float(zn.std()) - 1.0) < 0.03


# ---- the real model learns a bimodal target ---------------------------------------------------

CENTRES = np.array([[-0.6, -0.6], [0.6, 0.6]], np.float32)
TRAIN_EPOCHS, N_DATA, BATCH = 80, 2048, 128   # 80 x 16 = 1280 AdamW steps
RADIUS = 0.25


def test_flow_matching_learns_two_modes():
    """Measured (seed 0, CPU): mode shares 0.46 / 0.54 and 98.4-98.6% of samples within 0.25 of a
    centre over three sampling seeds (p95 distance 0.18). Uniform noise alone would put ~10% there."""
    cfg = ModelConfig(obs_dim=5, action_dim=2, horizon=1, width=32, depth=3, heads=2, latent_tokens=2,
                      backbone_hidden=32)
    fcfg = FlowConfig(num_steps=10)
    rng = np.random.default_rng(0)
    which = rng.integers(0, 2, N_DATA)
    chunks = CENTRES[which][:, None, :] + 0.05 * rng.standard_normal((N_DATA, 1, 2)).astype(np.float32)
    ds = data.ChunkDataset(obs=jnp.zeros((N_DATA, 5)), task=jnp.zeros((N_DATA,), jnp.int32),
                           chunks=jnp.asarray(chunks), mask=jnp.ones((N_DATA, 1), bool))

    ocfg = optim.OptimConfig(lr=1e-3, weight_decay=0.0, warmup_steps=20, schedule="constant")
    epoch = train.make_epoch(train.base_loss_fn(cfg, fcfg), ocfg, BATCH)
    params = jax.jit(model.init, static_argnums=1)(jax.random.key(0), cfg)
    opt = optim.init(params)
    key = jax.random.key(1)
    losses_seen = []
    for _ in range(TRAIN_EPOCHS):
        key, k = jax.random.split(key)
        params, opt, m = epoch(params, opt, {}, ds, k)
        losses_seen.append(float(m["loss"]))
    assert int(opt.step) == TRAIN_EPOCHS * (N_DATA // BATCH)
    assert np.mean(losses_seen[-10:]) < np.mean(losses_seen[:3])

    latent = model.encode(params, cfg, jnp.zeros(5), jnp.int32(0))

    @jax.jit
    def sample(keys):
        def one(k):
            z = flow.sample_noise(k, (1, 2), fcfg)
            return flow.euler_sample(lambda x, t: model.velocity(params, cfg, latent, x, t), z, 10)
        return jax.vmap(one)(keys)

    s = np.asarray(sample(jax.random.split(jax.random.key(2), 512)))[:, 0]   # (512, 2)
    dist = np.linalg.norm(s[:, None] - CENTRES[None], axis=-1)              # (512, 2)
    share = np.bincount(dist.argmin(-1), minlength=2) / len(s)
    near = (dist.min(-1) < RADIUS).mean()
    assert share.min() >= 0.25, share
    assert near >= 0.90, near
