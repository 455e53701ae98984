"""experiments/env_scaling.py: the sweep's calls and their projected time, on hand-counted presets."""
import pytest

from acnet_jax.kinetix import get_preset
from experiments import env_scaling as es


def test_projection_sums_each_calls_steps_over_the_rate_at_its_batch():
    # 2 levels x 64 steps; naive's d = 0, 1 in one call of 2 x 16 envs, BID's in one of 2 x 4
    kp = get_preset("tiny", ("schemes=naive,bid", "max_delay_batch=2", "eval_envs=16", "bid_eval_envs=4"))
    assert es.call_shapes(kp) == [(32, 2 * 32 * 64), (8, 2 * 8 * 64)]
    got = es.projection(kp, {32: 1024.0, 8: 256.0})
    assert got["headline"] == got["grid"] == {"calls": 2, "env_steps": 5120, "seconds": 8.0}
    assert es.scheme_steps(kp) == {"naive": 4096, "bid": 1024}
    assert es.scheme_envs(kp) == {"naive": 2 * 32, "bid": 2 * 8}  # the plot's x: envs of both levels at once
    # one cell per call: twice the calls, the same steps, each at the smaller batch's rate
    one = es.projection(get_preset("tiny", ("schemes=naive,bid", "max_delay_batch=1", "eval_envs=16",
                                            "bid_eval_envs=4")), {16: 512.0, 4: 128.0})
    assert one["grid"] == {"calls": 4, "env_steps": 5120, "seconds": 16.0}
    with pytest.raises(ValueError, match=r"no rate measured at \[8\] envs per level"):
        es.projection(kp, {32: 1.0})


def test_the_full_grid_counts_every_e_and_main_refuses_sizes_short_of_the_sweeps():
    kp = get_preset("tiny", ("schemes=naive", "grid=full", "max_delay_batch=1", "eval_envs=16"))
    # d = 0: e = 1..8, d = 1: e = 1..7 (d + e <= H = 8); each cell 2 levels x 16 envs x ceil(64 / e) * e steps
    cells = [e for e in range(1, 9)] + [e for e in range(1, 8)]
    assert es.call_shapes(kp) == [(16, 2 * 16 * -(-64 // e) * e) for e in sorted(cells)]
    assert es.projection(kp, {16: 1.0})["headline"]["calls"] == 2
    with pytest.raises(ValueError, match=r"lacks the sweep's batches \[1536, 2048, 4096, 6144, 8192\]"):
        es.main(["--sizes", "512,1024"])
    with pytest.raises(ValueError, match=r"--plot 'p.png' has nothing to draw"):
        es.main(["--sizes", "0", "--plot", "p.png"])
