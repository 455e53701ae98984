"""atomic_file: the file is fsynced, renamed over the target, then the directory is fsynced (the rename is
durable); ACNET_FSYNC=0 (set for the suite by tests/conftest.py) skips the fsyncs, not the rename; an error
in the block leaves the old file and no temp file."""
import os
import stat

import pytest

from acnet_jax import atomic_file


def _record(monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append("fsync dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync file")
        real_fsync(fd)

    def replace(src, dst):
        events.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    return events


@pytest.mark.parametrize("value", [None, "1"])
def test_the_file_then_the_rename_then_the_directory_are_made_durable(tmp_path, monkeypatch, value):
    if value is None:
        monkeypatch.delenv(atomic_file.FSYNC_ENV, raising=False)  # the default, outside the suite
    else:
        monkeypatch.setenv(atomic_file.FSYNC_ENV, value)
    events = _record(monkeypatch)
    atomic_file.write_text(tmp_path / "a.txt", "new")
    assert events == ["fsync file", "rename", "fsync dir"]
    assert (tmp_path / "a.txt").read_text() == "new"


def test_fsync_off_still_renames_a_whole_file(tmp_path, monkeypatch):
    monkeypatch.setenv(atomic_file.FSYNC_ENV, "0")
    events = _record(monkeypatch)
    (tmp_path / "a.txt").write_text("old")
    atomic_file.write_text(tmp_path / "a.txt", "new")
    assert events == ["rename"]
    assert (tmp_path / "a.txt").read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_a_bad_fsync_setting_is_named_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv(atomic_file.FSYNC_ENV, "no")
    with pytest.raises(ValueError, match="ACNET_FSYNC must be 0 or 1, got 'no'"):
        atomic_file.write_text(tmp_path / "a.txt", "new")
    assert list(tmp_path.iterdir()) == []


def test_an_error_in_the_block_leaves_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "a.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="mid-write"):
        with atomic_file.atomic_open(target) as f:
            f.write("half")
            raise RuntimeError("mid-write")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.csv"]
