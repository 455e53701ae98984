"""atomic_file: the file is fsynced, renamed over the target, then the directory is fsynced (the rename is
durable); an error in the block leaves the old file and no temp file."""
import os
import stat

import pytest

from acnet_jax import atomic_file


def test_the_file_then_the_rename_then_the_directory_are_made_durable(tmp_path, monkeypatch):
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
    atomic_file.write_text(tmp_path / "a.txt", "new")
    assert events == ["fsync file", "rename", "fsync dir"]
    assert (tmp_path / "a.txt").read_text() == "new"


def test_an_error_in_the_block_leaves_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "a.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="mid-write"):
        with atomic_file.atomic_open(target) as f:
            f.write("half")
            raise RuntimeError("mid-write")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.csv"]
