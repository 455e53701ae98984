"""A pytest plugin that counts the suite's fsyncs (experiments/results/suite_timing.md): it wraps os.fsync
and, at the end of each process's session (the xdist controller and each worker), appends one line to
$FSYNC_PROBE_OUT (default fsync_probe.txt): the worker, file and directory fsync counts and their seconds.

    PYTHONPATH=experiments FSYNC_PROBE_OUT=/tmp/fsync.txt JAX_PLATFORMS=cpu .venv/bin/python -m pytest -q \
        -n 2 --dist loadfile -p fsync_probe
"""
import os
import stat
import time

_real_fsync = os.fsync
_stats = {"file": [0, 0.0], "dir": [0, 0.0]}


def _fsync(fd):
    t = time.perf_counter()
    try:
        return _real_fsync(fd)
    finally:
        dt = time.perf_counter() - t
        try:
            kind = "dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"
        except OSError:
            kind = "file"
        _stats[kind][0] += 1
        _stats[kind][1] += dt


os.fsync = _fsync


def pytest_unconfigure(config):  # a hook, not atexit: an xdist worker may exit without running atexit
    with open(os.environ.get("FSYNC_PROBE_OUT", "fsync_probe.txt"), "a") as f:
        (nf, tf), (nd, td) = _stats["file"], _stats["dir"]
        who = os.environ.get("PYTEST_XDIST_WORKER", "controller")
        f.write(f"{who} file {nf} {tf:.3f}s dir {nd} {td:.3f}s\n")
