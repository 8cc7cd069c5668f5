"""glibc malloc settings for processes that move large payloads.

By default glibc serves an allocation above a (moving) threshold with a fresh ``mmap`` and gives
memory freed at the top of its heap back to the system. A 1.5 MB RGB-D frame is allocated afresh
several times on its way through a process (Zenoh's copy on ``put``, ``to_bytes`` on receipt,
the encoded payload), and a fresh allocation costs one page fault per 4 kB page when it is first
written: measured here, ~700 faults per frame through ``put`` + ``to_bytes``, which costs about
as much as the copies themselves. With the mmap threshold fixed at 16 MB and the trim threshold
at 32 MB, freed frame buffers are reused: no faults. The price is up to 32 MB of freed memory kept
by the process. Settings given in the environment (``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_``) are left alone; other C libraries are left alone.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameter numbers (malloc.h)
MMAP_THRESHOLD = 16 << 20  # above our largest routine payload (a raw 1280x720 RGB-D frame is 4.6 MB)
TRIM_THRESHOLD = 32 << 20  # freed memory kept for reuse before it goes back to the system
_tuned = False


def tune_for_large_payloads() -> bool:
    """Apply the settings above once per process; True if they are in force."""
    global _tuned
    if _tuned:
        return True
    if not sys.platform.startswith("linux") or any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")):
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # glibc only: musl's mallopt does nothing  # noqa: B018
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    _tuned = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    return _tuned
