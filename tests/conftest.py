"""Session setup for `make test` (pytest -n 2 --dist loadfile on 2 cores): it cuts the suite's CPU time and
keeps both workers busy (measured on 2 cores when it came, commit 52ddcda: 15.0 -> 9.0 min; the suite has
grown since). The suite's wall time, run by run, and where it goes: experiments/results/suite_timing.md. In
short, the piped Kinetix setup holds one worker for ~2/3 of the run, and a shorter suite needs fewer distinct
Kinetix/MJX programs, not a better split.

- Run order: the slowest files first, in this order (xdist's default, files by test count, is turned off).
  The Kinetix pipeline file (the shared `piped` run of tests/kinetix_run.py, then the level-group test) is
  the longest and goes to one worker; the other takes the rest and, last, tests/test_kinetix_sweep_reruns.py,
  which reuses the same run (made once per test run, on whichever worker asks first).
- Devices: 2 CPU devices per process (XLA's host device count), so the Kinetix stages shard their level axis
  as on a multi-GPU machine (nothing else tested does), and a one-level group is padded to the pipeline
  run's two levels: the same programs, so the level-group test loads them from the cache (below) and must
  reproduce the run's level bit for bit. Code that is not sharded runs on device 0, as before.
- Threads: each xdist worker runs XLA's CPU executables on cores // workers threads (PJRT_NPROC: 1 on 2
  cores): the workers are the parallelism. Two workers' default pools (a thread per core each) oversubscribe
  the cores, and small Kinetix programs run faster on one thread anyway (env-only stepping: 11.9 s on one
  thread, 13.6 s and 1.3x the CPU time on two). XLA's compiles keep their own threads.
- Compilation cache: one persistent XLA cache per run (under the run's pytest basetemp, shared by the workers,
  removed at the end; a killed run's goes with its basetemp, by pytest's own retention), so a program
  compiled again by a later test (the same HLO from a new closure: e.g. the testbed e2e file's ACNet-gap
  variants retrain with its fixture's programs) is loaded, not recompiled. A hit is the
  executable the first compile produced: the same results as a fresh compile.
- GC: tracing a Kinetix program allocates millions of short-lived objects, and Python's default thresholds
  collect every 700 net allocations (tracing + lowering the env-only program: 8.1 s default, 5.8 s raised).
- No fsync (ACNET_FSYNC=0, acnet_jax/atomic_file.py): the suite's ~420 fsyncs guard files that are thrown away
  at the end. Writes still go through the temp file and the rename (tests/test_atomic_file.py checks both
  settings). Why: where an fsync is slow, the suite waits on the disk for nothing. It was not the cause of the
  tracker's higher CI times since session 42: CI took as long with it (experiments/results/suite_timing.md).
- Not used: XLA's CPU compile flags. `--xla_backend_optimization_level=0` compiles faster but runs slower
  (session 20, 2 cores, code d58410c: tests/test_kinetix.py 58.2 -> 47.3 s, but the whole suite 875 s against
  729-734 s, the piped Kinetix setup 709 s against 531 s); `--xla_llvm_disable_expensive_passes=true` saved
  nothing (tests/test_kinetix.py 57.4 s).
Set the device count in XLA_FLAGS, PJRT_NPROC, JAX_COMPILATION_CACHE_DIR or ACNET_FSYNC yourself to override
the second, third, fourth and sixth.
"""
import gc
import os
import shutil

import pytest

from acnet_jax.atomic_file import FSYNC_ENV  # stdlib only: imports no JAX
from tests.kinetix_run import piped  # noqa: F401  (the Kinetix pipeline run, shared by the workers)

SLOW_FIRST = ("test_kinetix_pipeline.py", "test_e2e_testbed.py", "test_model_acnet.py", "test_kinetix.py")
LAST = ("test_kinetix_sweep_reruns.py",)  # waits for the pipeline run when on the other worker
_CACHE_ENV = "ACNET_TEST_XLA_CACHE"  # the run's cache dir, made by the controller, inherited by the workers

# Before JAX makes its CPU client (the first computation, after this file is imported).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _workers > 1:
    os.environ.setdefault("PJRT_NPROC", str(max(1, len(os.sched_getaffinity(0)) // _workers)))
gc.set_threshold(100_000, 50, 100)
os.environ.setdefault(FSYNC_ENV, "0")  # inherited by the xdist workers and any subprocess


@pytest.hookimpl(trylast=True)  # after the tmpdir plugin made config._tmp_path_factory
def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # xdist would send files in order of test count instead
        config.option.loadscopereorder = False
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    if not os.environ.get(_CACHE_ENV):
        cache = config._tmp_path_factory.getbasetemp() / "acnet-jax-xla-cache"
        cache.mkdir(exist_ok=True)
        os.environ[_CACHE_ENV] = config._acnet_xla_cache = str(cache)
    if getattr(config.option, "dist", "no") != "no" and "PYTEST_XDIST_WORKER" not in os.environ:
        return  # the xdist controller runs no test; its workers start after this and inherit the dir
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)  # default 1 s


def pytest_unconfigure(config):
    if getattr(config, "_acnet_xla_cache", None):
        shutil.rmtree(config._acnet_xla_cache, ignore_errors=True)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    rank.update({name: len(SLOW_FIRST) + 1 + i for i, name in enumerate(LAST)})
    items.sort(key=lambda it: rank.get(it.path.name, len(SLOW_FIRST)))  # stable: file order kept otherwise
