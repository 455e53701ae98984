"""The Kinetix pipeline's start, by parts: imports, the `full` preset's 12 levels built, stacked (what
`acnet_jax.kinetix.run` does before its first stage). From the repository root:
    PYTHONPATH=. python experiments/results/kinetix/pipeline_s70/start_time.py
"""
import time; t0 = time.perf_counter()
import jax
from acnet_jax import kinetix as kx, kinetix_stages as ks
from envs.kinetix import KinetixEnv, stack_levels
t1 = time.perf_counter(); kp = kx.get_preset("full")
envs = [KinetixEnv(lv, action_noise=kp.action_noise, max_steps=kp.max_steps) for lv in kp.levels]
t2 = time.perf_counter(); jax.block_until_ready(ks.shard_leading(stack_levels(envs), ks.padded(len(envs))))
t3 = time.perf_counter(); print(f"imports {t1 - t0:.1f} s, 12 levels {t2 - t1:.1f} s, stacked {t3 - t2:.1f} s")
