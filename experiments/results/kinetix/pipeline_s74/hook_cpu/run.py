# times the on_host_free hook (abstract_run + compile_ahead) inside the tiny pipeline, CPU
import time, sys
from acnet_jax import kinetix, kinetix_stages as ks, kinetix_sweep as kw
t_hook = []
orig_ca, orig_ar = kw.compile_ahead, ks.abstract_run
def ar(*a, **k):
    t = time.perf_counter(); r = orig_ar(*a, **k); t_hook.append(("abstract_run", time.perf_counter() - t)); return r
def ca(*a, **k):
    t = time.perf_counter(); r = orig_ca(*a, **k); t_hook.append(("compile_ahead", time.perf_counter() - t)); return r
ks.abstract_run, kw.compile_ahead = ar, ca
t0 = time.perf_counter()
def log(s):
    print(f"{time.perf_counter() - t0:8.2f} {s}", flush=True)
kp = kinetix.get_preset("tiny", [])
kinetix.run(kp, "runs/hook_cpu/run", "runs/hook_cpu/out", ["experts", "data", "policies", "sweep"], log=log)
print("hook parts:", t_hook)
