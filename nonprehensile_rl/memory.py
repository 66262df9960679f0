"""The learner's memory allocator on Linux: keep the freed blocks of one update for the next.

A CPU update allocates and frees tens of tensors of 1-15 MB (the tiny net's (64, 400, 128) float32
activations are 13 MB). glibc serves blocks above its mmap threshold (128 KiB at first, raised
dynamically to the size of the largest block freed, at most 32 MiB) with fresh mmaps and trims the
heap top above twice that; every fresh page of such a block is then a page fault on first touch,
a kernel-side zero fill: 3-8 thousand faults per backbone pass, a quarter of a float32 forward
(docs/design.md has the measurement). ``keep_freed_memory`` fixes both thresholds so that the
update's blocks come from and go back to the heap, which is never trimmed below what an update
needs: the same arithmetic, none of the faults. It changes no number; the cost is that the
learner's resident memory stays at its peak (a few hundred MB for the CPU preset).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
MMAP_THRESHOLD = 64 << 20  # blocks above it (a paper-net ragged message tensor) are still mmapped
TRIM_THRESHOLD = 1 << 30  # free heap kept at the top before it is returned to the OS


def keep_freed_memory() -> bool:
    """Set glibc's thresholds (this process, from now on); False where there is no glibc (macOS,
    musl, Windows): nothing is changed there."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
