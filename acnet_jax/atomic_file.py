"""Files written whole or not at all: a temp file beside the target, fsynced, then renamed over it.

A reader (a device snapshot's tar, a resume, --merge) or a crash mid-write sees the old file or the new one,
never a part of one; the directory is fsynced after the rename so that the rename, too, survives a crash.
Checkpoints, MCAP logs, the sweeps' files, figures and the other result files all write through here.

ACNET_FSYNC=0 in the environment skips both fsyncs, for outputs that need not survive a power cut (the test
suite sets it; also scratch runs on a disk where each fsync is slow): a write is still whole or absent to
every reader, it is only not forced to the disk before the call returns.
"""
from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

FSYNC_ENV = "ACNET_FSYNC"


def durable() -> bool:
    """Whether writes are fsynced: ACNET_FSYNC unset or 1 (the default), not when 0."""
    v = os.environ.get(FSYNC_ENV, "1")
    if v not in ("0", "1"):
        raise ValueError(f"{FSYNC_ENV} must be 0 or 1, got {v!r}")
    return v == "1"


@contextlib.contextmanager
def atomic_open(path, mode: str = "w"):
    """open(path, mode) for writing, but the file appears at `path` only when the block ends without error."""
    path = pathlib.Path(path)
    sync = durable()  # a bad ACNET_FSYNC fails before any file is made
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # newline="": text goes out as given (csv writes its own \r\n)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": ""})) as f:
            yield f
            f.flush()
            if sync:
                os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600: readable like any other output file
        os.replace(tmp, path)  # same directory, same filesystem: an atomic rename
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    if sync:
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
