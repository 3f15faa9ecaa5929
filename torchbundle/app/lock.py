"""One live run per output folder.

A run holds an exclusive lock on ``<folder>/.torchbundle.lock``
(``fcntl.flock``) while it writes there, so a second run into the same
folder stops with one line instead of mixing its files and log with the
first's. The operating system drops the lock when its process ends, killed
or not, so a lock file left behind never blocks a later run. The file is
left in place: deleting it would let a third run lock a new file while the
second still holds the old one. Without ``fcntl`` (Windows) runs are not
locked.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

LOCK_NAME = ".torchbundle.lock"
#: Folders this process holds: resolved path -> the lock file's descriptor.
_HELD: dict[Path, int] = {}


class FolderInUse(RuntimeError):
    """Another live run holds the output folder."""

    def __init__(self, folder: Path, pid: str):
        self.folder = folder
        who = f"pid {pid}" if pid else "another process"
        super().__init__(f"{folder}: another run ({who}) is writing in this folder; wait for it to end, or give "
                         f"this run its own folder (hydra.run.dir=... or outdir=...)")


def acquire(folder) -> bool:
    """Hold ``folder``'s lock (making the folder) until :func:`release` or
    the end of the process. False if this process holds it already; raises
    :class:`FolderInUse` if another live process does."""
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    if folder in _HELD or fcntl is None:
        return False
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
        os.close(fd)
        raise FolderInUse(folder, pid) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _HELD[folder] = fd
    return True


def release(folder) -> None:
    fd = _HELD.pop(Path(folder).resolve(), None)
    if fd is not None:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextlib.contextmanager
def holding(folder) -> Iterator[None]:
    """Hold ``folder``'s lock for the block (kept if it was held before)."""
    taken = acquire(folder)
    try:
        yield
    finally:
        if taken:
            release(folder)
