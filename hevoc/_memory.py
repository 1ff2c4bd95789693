"""Memory estimates before large allocations: a method's tables or mesh that cannot fit are an error
that says how much they need and what to reduce, before anything is allocated.

The limit is ``hevoc.settings.memory_limit_MB`` when set, else what the machine has available now:
``MemAvailable`` of ``/proc/meminfo``, lowered by a cgroup memory limit (containers) and by the
process's address-space limit (``ulimit -v``). Where none of these can be read nothing is refused.
The estimates count the arrays a method allocates by construction (their sizes are known before it
runs); what they do not count (Python objects, the model's temporaries) makes them low, never high,
so a problem that fits is not refused.

Examples
--------
>>> from hevoc.settings import settings
>>> with settings.override(memory_limit_MB=100.0):
...     check_fits(2 * 2**30, "dynamic programming", "grid_soe", {"cost-to-go": 2 * 2**30})
Traceback (most recent call last):
...
hevoc.errors.InsufficientMemoryError: dynamic programming needs about 2 GiB (cost-to-go 2 GiB), more than the 100 MiB allowed (hevoc.settings.memory_limit_MB); reduce grid_soe
"""

from __future__ import annotations

import os
import resource

from .errors import InsufficientMemoryError

__all__ = ["available_bytes", "check_fits", "format_bytes"]


def format_bytes(n: float) -> str:
    """``n`` bytes in the largest binary unit that keeps it >= 1 (``'1.5 GiB'``, ``'100 MiB'``)."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            v = n / size
            return f"{v:.0f} {unit}" if v >= 100 else f"{v:.3g} {unit}"
    return f"{int(n)} B"


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as fh:
            text = fh.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_room() -> int | None:
    """What a cgroup memory limit leaves (v2, else v1), or None without one."""
    limit = _read_int("/sys/fs/cgroup/memory.max")
    used = _read_int("/sys/fs/cgroup/memory.current")
    if limit is None:
        limit = _read_int("/sys/fs/cgroup/memory/memory.limit_in_bytes")
        used = _read_int("/sys/fs/cgroup/memory/memory.usage_in_bytes")
    if limit is None or limit >= 2**60:  # "max" or the v1 "unlimited" sentinel
        return None
    return max(0, limit - (used or 0))


def available_bytes() -> tuple[int | None, str]:
    """``(bytes, where the figure comes from)``: the memory an allocation may take now, or
    ``(None, ...)`` when it cannot be told."""
    from .settings import settings

    if settings.memory_limit_MB is not None:
        return int(float(settings.memory_limit_MB) * 2**20), "allowed (hevoc.settings.memory_limit_MB)"
    found = []
    mem = _meminfo_available()
    if mem is not None:
        found.append((mem, "available (MemAvailable)"))
    room = _cgroup_room()
    if room is not None:
        found.append((room, "left by the cgroup memory limit"))
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY and soft > 0:
        try:
            with open(f"/proc/{os.getpid()}/statm", encoding="ascii") as fh:
                vsize = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError, IndexError):
            vsize = 0
        found.append((max(0, soft - vsize), "left by the address-space limit (ulimit -v)"))
    if not found:
        return None, "unknown"
    return min(found)


def check_fits(need: float, what: str, reduce: str, parts: dict | None = None) -> None:
    """Raise :class:`~hevoc.errors.InsufficientMemoryError` if ``need`` bytes exceed what is
    available (:func:`available_bytes`); the message gives ``need`` (with ``parts``, its largest
    items) and the options to reduce."""
    avail, source = available_bytes()
    if avail is None or need <= avail:
        return
    detail = ""
    if parts:
        big = sorted(parts.items(), key=lambda kv: -kv[1])[:3]
        detail = " (" + ", ".join(f"{k} {format_bytes(v)}" for k, v in big if v > 0) + ")"
    raise InsufficientMemoryError(f"{what} needs about {format_bytes(need)}{detail}, more than the "
                                  f"{format_bytes(avail)} {source}; reduce {reduce}")
