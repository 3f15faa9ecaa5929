"""The process's memory: what it holds now, its peak over a run, what the
machine has left, and a guard that stops a solve before the system would
kill it.

Linux's ``/proc`` is read (``VmRSS``, ``VmHWM``, ``MemAvailable``); the
peak is reset at the start of a run by writing ``5`` to
``/proc/self/clear_refs``, so :func:`peak_rss` is the run's own peak, not
the process's since it started. Elsewhere :func:`resource.getrusage`'s
``ru_maxrss`` (the process's peak) is the fallback, and the guard checks
nothing it cannot read.
"""
from __future__ import annotations

import os


class MemoryLimitError(MemoryError):
    """A solve stopped because the process reached its memory limit."""


def _status_kb(key: str) -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def rss() -> int | None:
    """Resident memory of this process now, bytes (None where unknown)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def reset_peak() -> bool:
    """Start a new peak (Linux's ``clear_refs``); False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def peak_rss() -> int | None:
    """The peak resident memory since :func:`reset_peak` (or since the process started), bytes."""
    kb = _status_kb("VmHWM")
    if kb is not None:
        return kb * 1024
    try:
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
    except (ImportError, OSError):
        return None


def available() -> int | None:
    """Memory the machine can still give (``MemAvailable``), bytes."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def default_limit() -> int | None:
    """The resident memory a solve may reach by default: what it holds now
    plus 90% of what the machine has left."""
    a, r = available(), rss()
    if a is None or r is None:
        return None
    return int(r + 0.9 * a)


class MemoryGuard:
    """``check()`` raises :class:`MemoryLimitError` once the process's resident
    memory passes ``limit`` bytes (``None``: :func:`default_limit` at the
    guard's creation; ``0`` or ``inf``: never)."""

    def __init__(self, limit: float | None = None):
        if limit is None:
            limit = default_limit()
        self.limit = None if limit in (0, float("inf")) or limit is None else float(limit)

    def check(self) -> None:
        if self.limit is None:
            return
        now = rss()
        if now is not None and now > self.limit:
            raise MemoryLimitError(f"memory_limit: resident memory {now / 2**30:.2f} GiB passed the limit of "
                                   f"{self.limit / 2**30:.2f} GiB; the best state so far is kept")


def refuse_if_over(need: float, limit: float | None, what: str) -> None:
    """Raise :class:`MemoryLimitError` before a solve starts when what it
    would hold, ``need`` bytes on top of the process's resident memory,
    passes ``limit`` (``None``: :func:`default_limit`; ``0``: no limit)."""
    if limit == 0:
        return
    limit = default_limit() if limit is None else float(limit)
    now = rss()
    if limit is None or now is None:
        return
    if now + need > limit:
        raise MemoryLimitError(f"memory_limit: {what} needs about {need / 2**30:.2f} GiB on top of the "
                               f"{now / 2**30:.2f} GiB held, over the limit of {limit / 2**30:.2f} GiB; not started")
