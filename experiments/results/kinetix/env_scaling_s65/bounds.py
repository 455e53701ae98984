# Sweep minutes at 2048 episodes (BID 512) from env_scaling_s65's measured rates (H200): every call at its
# scheme's e = 1 rate (upper), and calls with e >= 2 at the e = 4 rate of the scheme they cost like (lower,
# if the rate grows with e: fewer chunks to infer). No compile.
from acnet_jax import kinetix_sweep as kw
from acnet_jax.kinetix import get_preset
from acnet_jax.kinetix_stages import padded
from experiments import env_scaling as es
import dataclasses
r1 = {"naive": 188018, "sync": 184393, "training_rtc": 184217, "acnet": 183408, "rtc": 80763,
      "acnet_rtc": 80216, "bid": 30186, "naive_base24": 187983}
r4 = {"naive": 281355, "rtc": 188773, "bid": 87365}
like = {"naive": "naive", "sync": "naive", "training_rtc": "naive", "acnet": "naive", "naive_base24": "naive",
        "rtc": "rtc", "acnet_rtc": "rtc", "bid": "bid"}
kp = get_preset("full", es.ISSUE_SET)
for name, p in (("grid", kp), ("headline", es.headline(kp))):
    lp, hi, lo = padded(len(p.levels)), 0.0, 0.0
    for c in kw.plan_calls(p, kw.work_items(p)):
        if not c.run:
            continue
        n = c.env_steps(lp, p.max_steps)
        hi += n / r1[c.scheme]
        lo += n / (r1[c.scheme] if c.e == 1 else r4[like[c.scheme]])
    print(f"{name}: {lo / 60:.1f} - {hi / 60:.1f} min")
