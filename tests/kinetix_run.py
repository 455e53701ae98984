"""The `piped` fixture (registered in tests/conftest.py): the Kinetix `tiny` pipeline run once per test run.

It runs every stage once, stage by stage as on the GPU (experts; data + policies; sweep), into a directory
shared by the run's xdist workers: the first worker to ask runs the pipeline (~6 min on 2 cores beside the
other worker) while holding a file lock; a worker that asks later waits for it, then reads the same
artifacts. So the files using it (tests/test_kinetix_pipeline.py, tests/test_kinetix_sweep_reruns.py) may
run on either worker; the pipeline runs once. No test writes into it: a test that reruns a stage copies it.
"""
import csv
import fcntl
import json
import os
import traceback

import pytest

LEVELS = ("gears", "grasp_easy")


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def mtimes(run_dir):
    return {str(p.relative_to(run_dir)): p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file()}


def _run(run_dir, out):
    from acnet_jax import kinetix

    kp = kinetix.get_preset("tiny")
    assert kp.levels == LEVELS
    logs = {}
    for name, stages in (("experts", ["experts"]), ("data", ["data", "policies"]), ("sweep", ["sweep"])):
        logs[name] = []
        logs[name + "_did"] = kinetix.run(kp, run_dir, out, stages, log=logs[name].append,
                                          command=f"python -m acnet_jax.kinetix --stage {','.join(stages)}")
    return logs


@pytest.fixture(scope="session")
def piped(tmp_path_factory):
    from acnet_jax import kinetix

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the run's basetemp, above every worker's own
    base = root / "kinetix_piped"
    run_dir, out, done, failed = base / "run", base / "out", base / "done.json", base / "failed.txt"
    with open(root / "kinetix_piped.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes (or the process dies)
        if failed.exists():
            pytest.fail(f"the shared Kinetix pipeline run failed in another worker:\n{failed.read_text()}")
        if not done.exists():
            run_dir.mkdir(parents=True, exist_ok=True)
            out.mkdir(parents=True, exist_ok=True)
            try:
                logs = _run(run_dir, out)
            except BaseException:
                failed.write_text(traceback.format_exc())
                raise
            done.write_text(json.dumps({"logs": logs, "mtimes": mtimes(run_dir)}))
    res = json.loads(done.read_text())
    return {"kp": kinetix.get_preset("tiny"), "run": run_dir, "out": out, "logs": res["logs"], "mtimes": res["mtimes"]}
