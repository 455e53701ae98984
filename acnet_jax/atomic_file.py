"""Files written whole or not at all: a temp file beside the target, fsynced, then renamed over it.

A reader (a device snapshot's tar, a resume, --merge) or a crash mid-write sees the old file or the new one,
never a part of one; the directory is fsynced after the rename so that the rename, too, survives a crash.
Checkpoints, MCAP logs, the sweeps' files, figures and the other result files all write through here.
"""
from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile


@contextlib.contextmanager
def atomic_open(path, mode: str = "w"):
    """open(path, mode) for writing, but the file appears at `path` only when the block ends without error."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # newline="": text goes out as given (csv writes its own \r\n)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600: readable like any other output file
        os.replace(tmp, path)  # same directory, same filesystem: an atomic rename
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(d: pathlib.Path) -> None:
    """Make a rename in `d` durable (the new name lives in the directory's own data)."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems don't support fsync on directories
    finally:
        os.close(fd)


def write_text(path, text: str) -> None:
    with atomic_open(path) as f:
        f.write(text)
