"""What a process holds in memory, for its health levels and the soak benchmark (Linux).

RSS alone is a poor leak detector: it counts the pages the allocators keep after a burst (the
recorder's RSS swings by 10-20 MB between two readings in realtime, its heap flat), so health also
reports what the C allocator has handed out (``malloc_mb``, glibc's ``mallinfo2``) and how many
blocks Python's own allocator holds (``py_blocks``).  A leak raises those; churn does not.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
from pathlib import Path


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
                 "fordblks", "keepcost")]


def _mallinfo2():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        fn = libc.mallinfo2  # glibc >= 2.33
    except (OSError, AttributeError):
        return None
    fn.restype = _MallInfo2
    return fn


_MALLINFO2 = _mallinfo2()


def rss_bytes(pid: int | str = "self") -> int:
    """Resident set size of a process, from /proc (0 where there is none)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def malloc_in_use_bytes() -> int:
    """Bytes the C allocator has handed out and not got back (heap and mmapped; 0 off glibc)."""
    if _MALLINFO2 is None:
        return 0
    info = _MALLINFO2()
    return int(info.uordblks + info.hblkhd)


def memory_levels() -> dict[str, float]:
    """This process's memory, as health levels."""
    mb = 2 ** -20
    return {"memory/rss_mb": rss_bytes() * mb, "memory/malloc_mb": malloc_in_use_bytes() * mb,
            "memory/py_blocks": float(sys.getallocatedblocks())}
