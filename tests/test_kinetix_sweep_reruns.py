"""The Kinetix sweep stage rerun on a copy of the `tiny` pipeline run (the `piped` fixture, tests/kinetix_run.py,
which tests/test_kinetix_pipeline.py checks): resumed cell by cell, cut by its time budget, and only with the
same policies. (Batched over d against one cell per call: the level-group test in that file.)

A file of its own so that under `pytest -n 2 --dist loadfile` it can run on the other worker. Collected last
(tests/conftest.py): that worker gets here after its other files, by when the pipeline run is done (else it
waits for it).
"""
import json
import shutil

import pytest

from acnet_jax import kinetix
from acnet_jax import kinetix_sweep as kw
from tests.kinetix_run import read_csv


def test_sweep_resumes_cell_by_cell(piped, tmp_path):
    """Finished (scheme, e, d) cells come back from sweep_cells.jsonl; nothing is recompiled or rerun. The run
    dir lacks base24_opt.ckpt, as a carry to a fresh machine may (no stage after the base reads it)."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    (run_dir / "base24_opt.ckpt").unlink()
    (run_dir / "sweep.csv").unlink()
    (run_dir / "sweep_meta.json").unlink()
    kp = kinetix.get_preset("tiny", ["env_bench_steps=0"])  # a knob that changes no result
    logs = []
    assert kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)["sweep"] == "evaluated"
    n_cells = len(kw.work_items(kp))
    assert n_cells == 7  # sync e=1; naive, rtc, acnet at (e, d) = (1, 0), (1, 1)
    assert any(f"resuming: {n_cells} cells" in ln for ln in logs) and not any("compiling" in ln for ln in logs)
    # the headline was finished before this call: no headline time of its own
    assert not any("headline done" in ln for ln in logs)
    assert json.loads((tmp_path / "out" / "stages.json").read_text())["sweep"]["headline_at_s"] is None
    assert read_csv(tmp_path / "out" / "sweep.csv") == read_csv(piped["out"] / "sweep.csv")


def test_sweep_cut_by_its_budget_writes_a_partial_table_then_resumes(piped, tmp_path):
    """A sweep out of time leaves csv + table of its finished cells, marked incomplete; a later call completes."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    (run_dir / "sweep.csv").unlink()
    (run_dir / "sweep_meta.json").unlink()
    cells = (run_dir / "sweep_cells.jsonl").read_text().splitlines()
    (run_dir / "sweep_cells.jsonl").write_text("\n".join(cells[:3]) + "\n")
    kp = kinetix.get_preset("tiny", ["sweep_budget_s=1e-9", "env_bench_steps=0"])  # spent before any new cell
    logs = []
    did = kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)
    assert did["sweep"] == "partial (4 cells left)"
    assert json.loads((tmp_path / "out" / "stages.json").read_text())["sweep"]["headline_s"] is None
    assert not (run_dir / "sweep.csv").exists()
    assert json.loads((run_dir / "sweep_meta.json").read_text())["complete"] is False
    table = (tmp_path / "out" / "table.md").read_text()
    assert "**Incomplete sweep**: 4 cells not evaluated" in table
    first3 = {(json.loads(c)["scheme"], json.loads(c)["e"], json.loads(c)["d"]) for c in cells[:3]}
    assert {(r["scheme"], int(r["e"]), int(r["d"]) if r["scheme"] != "sync" else 0)
            for r in read_csv(tmp_path / "out" / "sweep.csv")} == first3
    # the cells arrive (here: restored, as a later call would have written them): the sweep completes
    (run_dir / "sweep_cells.jsonl").write_text("\n".join(cells) + "\n")
    did = kinetix.run(kinetix.get_preset("tiny", ["env_bench_steps=0"]), run_dir, tmp_path / "out", ["sweep"],
                      log=logs.append)
    assert did["sweep"] == "evaluated" and (run_dir / "sweep.csv").exists()
    assert "Incomplete" not in (tmp_path / "out" / "table.md").read_text()
    assert read_csv(tmp_path / "out" / "sweep.csv") == read_csv(piped["out"] / "sweep.csv")


def test_sweep_resumes_only_cells_of_the_same_policies(piped, tmp_path):
    """Each finished cell carries its policies' fingerprint (stages.json's too); a cell swept with other
    policies (as on a fresh machine whose retraining did not reproduce them) is swept again, not reused."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    (run_dir / "sweep.csv").unlink()
    (run_dir / "sweep_meta.json").unlink()
    cells = [json.loads(c) for c in (run_dir / "sweep_cells.jsonl").read_text().splitlines()]
    fp = json.loads((piped["out"] / "stages.json").read_text())["policies"]["fingerprint"]
    assert len(cells) == 7 and {c["policies"] for c in cells} == {fp}
    cells[2]["policies"] = "0123456789abcdef"
    (run_dir / "sweep_cells.jsonl").write_text("".join(json.dumps(c) + "\n" for c in cells))
    kp = kinetix.get_preset("tiny", ["sweep_budget_s=1e-9", "env_bench_steps=0"])  # no new cell: only resumes
    logs = []
    assert kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)["sweep"] == "partial (1 cells left)"
    assert any("swept with other policies (fingerprint 0123456789abcdef, this run's " + fp in ln for ln in logs)
    assert any("resuming: 6 cells" in ln for ln in logs)
    c2 = (cells[2]["scheme"], cells[2]["e"], cells[2]["d"])
    assert {(r["scheme"], int(r["e"]), int(r["d"]) if r["scheme"] != "sync" else 0)
            for r in read_csv(tmp_path / "out" / "sweep.csv")} == {(c["scheme"], c["e"], c["d"]) for c in cells} - {c2}


def test_sweep_resumes_past_a_torn_last_cell(piped, tmp_path):
    """A run stopped mid-append leaves half a line at the end of sweep_cells.jsonl: the finished cells resume,
    the torn one is dropped (and swept again), and the file is rewritten whole; a bad line before the last is
    refused by file and line."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    (run_dir / "sweep.csv").unlink()
    (run_dir / "sweep_meta.json").unlink()
    cells = (run_dir / "sweep_cells.jsonl").read_text().splitlines()
    (run_dir / "sweep_cells.jsonl").write_text("".join(c + "\n" for c in cells[:6]) + cells[6][:40])
    kp = kinetix.get_preset("tiny", ["sweep_budget_s=1e-9", "env_bench_steps=0"])  # no new cell: only resumes
    logs = []
    assert kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)["sweep"] == "partial (1 cells left)"
    assert any("dropped its torn last line" in ln for ln in logs) and any("resuming: 6 cells" in ln for ln in logs)
    assert (run_dir / "sweep_cells.jsonl").read_text() == "".join(c + "\n" for c in cells[:6])
    (run_dir / "sweep_cells.jsonl").write_text(cells[0][:40] + "\n" + "".join(c + "\n" for c in cells[1:]))
    with pytest.raises(ValueError, match=r"sweep_cells.jsonl: line 1 is not a sweep cell"):
        kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)
