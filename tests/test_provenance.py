"""pipeline.provenance: "+dirty" marks a code change, not the committed results a run rewrites."""
import subprocess

from acnet_jax import pipeline


def _git(*args, cwd):
    subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=cwd, check=True,
                   capture_output=True)


def test_dirty_means_the_code_changed_not_the_results(tmp_path, monkeypatch):
    res, code = tmp_path / pipeline.RESULTS_DIR / "testbed", tmp_path / "acnet_jax"
    res.mkdir(parents=True)
    code.mkdir()
    (res / "sweep.csv").write_text("a\n")
    (code / "m.py").write_text("x = 1\n")
    _git("init", "-q", cwd=tmp_path)
    _git("add", "-A", cwd=tmp_path)
    _git("commit", "-qm", "init", cwd=tmp_path)
    monkeypatch.delenv("ACNET_COMMIT", raising=False)
    monkeypatch.chdir(code)  # from a subdirectory too: the whole tree counts
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path, capture_output=True,
                          text=True).stdout.strip()
    assert pipeline.provenance()["commit"] == head
    (res / "sweep.csv").write_text("b\n")  # make demo rewriting the committed table
    assert pipeline.provenance()["commit"] == head
    (code / "m.py").write_text("x = 2\n")
    assert pipeline.provenance()["commit"] == head + "+dirty"
    monkeypatch.setenv("ACNET_COMMIT", "abc1234")  # the GPU machine's copy: the launcher names the commit
    assert pipeline.provenance()["commit"] == "abc1234"
