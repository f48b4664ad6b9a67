"""glibc's malloc told to keep the memory a process frees for its next allocations.

A PPO update allocates and frees hundreds of activations of 2 MB (8,192 rows x 64 floats) per minibatch. By
default glibc returns freed memory at the top of its heap to the system once more than a few MB are free, and
maps each block over its (dynamic) threshold afresh: every such tensor is then 512 new pages, each a page fault
and a page zeroed by the kernel. On fleet_n8 IPPO's update took about 45,000 page faults and a tenth of its
time that way (2026-12-24, one core: 2.45 -> 2.19 s). Keeping up to 1 GiB free (M_TRIM_THRESHOLD) and mapping
only blocks over 32 MiB (M_MMAP_THRESHOLD, glibc's largest) makes those pages reused instead. What a process
holds at its peak is unchanged; it keeps what it freed. The arithmetic is the same, bit for bit.

Elsewhere (macOS, musl: no mallopt) the allocator is left as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
TRIM_BYTES, MMAP_BYTES = 1 << 30, 32 << 20

_kept = False


def keep_freed_memory() -> bool:
    """Set glibc's thresholds once per process; whether they are set."""
    global _kept
    if not _kept:
        try:
            mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
        except (OSError, AttributeError):
            return False
        mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        _kept = bool(mallopt(M_MMAP_THRESHOLD, MMAP_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_BYTES))
    return _kept
