"""Host memory this process can still allocate (:func:`available_memory_bytes`): the least of what the
kernel reports free (/proc/meminfo), the cgroup v2 limit and the address-space limit (``ulimit -v``)."""
from __future__ import annotations

import os
from typing import Optional

__all__ = ["available_memory_bytes"]


def _read_int(path: str) -> Optional[int]:
    try:
        with open(path) as f:
            txt = f.read().strip()
        return int(txt) if txt.isdigit() else None
    except OSError:
        return None


def available_memory_bytes() -> int:
    """Bytes this process can still allocate: the least of ``MemAvailable`` (/proc/meminfo, else
    ``os.sysconf`` free pages), the cgroup v2 limit minus its usage, and the address-space limit
    (``ulimit -v``) minus the current virtual size."""
    avail = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail.append(int(line.split()[1]) * 1024)
    except OSError:
        pass
    if not avail:
        try:
            avail.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            avail.append(8 << 30)
    limit, used = _read_int("/sys/fs/cgroup/memory.max"), _read_int("/sys/fs/cgroup/memory.current")
    if limit is not None and used is not None:
        avail.append(max(0, limit - used))
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY:
            with open("/proc/self/statm") as f:
                vsize = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            avail.append(max(0, soft - vsize))
    except (ImportError, OSError, ValueError):
        pass
    return int(min(avail))
