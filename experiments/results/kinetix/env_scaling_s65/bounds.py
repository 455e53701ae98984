"""Bounds on the 12-level sweep's minutes at 2048 episodes (BID 512), no compile, from this directory's
measured rates (one H200): env_scaling.md and sweep_rest.md (every scheme at e = 1), sweep_e4.md (naive, rtc
and bid at e = 4). Upper: every call at its scheme's e = 1 rate. Lower: the calls with e >= 2 at the e = 4
rate of the scheme they cost like; a lower bound if the rate only grows with e (fewer chunks to infer).

    PYTHONPATH=. python experiments/results/kinetix/env_scaling_s65/bounds.py
"""
import pathlib
import re

from acnet_jax import kinetix_sweep as kw
from acnet_jax.kinetix import get_preset
from acnet_jax.kinetix_stages import padded
from experiments import env_scaling as es

HERE = pathlib.Path(__file__).parent
LIKE = {"naive": "naive", "sync": "naive", "training_rtc": "naive", "acnet": "naive", "naive_base24": "naive",
        "rtc": "rtc", "acnet_rtc": "rtc", "bid": "bid"}


def rates(*names: str) -> dict[str, float]:
    """scheme -> env-steps/s from the reports' per-scheme tables ("| scheme | 188,018 | ..."), reached only."""
    out = {}
    for n in names:
        for s, r in re.findall(r"^\| (\w+) \| ([0-9,]+) \|", (HERE / n).read_text(), re.M):
            if s in LIKE:  # not the env-only or projection rows
                out[s] = float(r.replace(",", ""))
    return out


r1, r4 = rates("env_scaling.md", "sweep_rest.md"), rates("sweep_e4.md")
assert set(r1) == set(LIKE) and set(r4) == set(LIKE.values()), (sorted(r1), sorted(r4))
kp = get_preset("full", es.ISSUE_SET)
for name, p in (("grid", kp), ("headline", es.headline(kp))):
    lp, hi, lo = padded(len(p.levels)), 0.0, 0.0
    for c in kw.plan_calls(p, kw.work_items(p)):
        if c.run:
            n = c.env_steps(lp, p.max_steps)
            hi += n / r1[c.scheme]
            lo += n / (r1[c.scheme] if c.e == 1 else r4[LIKE[c.scheme]])
    print(f"{name}: {lo / 60:.1f} - {hi / 60:.1f} min")
