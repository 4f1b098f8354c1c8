"""Keep freed memory in the process instead of handing it back to the system after every training step.

A training step at batch 64 allocates and frees some 60 MB of activations and gradients in tensors of
0.1-13 MB. glibc's malloc serves such sizes with mmap (or grows and trims its heap), so every step touches
fresh pages and the kernel zero-fills each one: 2,000-5,000 page faults per step (tests/train/test_allocator.py)
and 10-30% of the step's time (`linetracer-bench train --roofline`, measured with and without). Raising glibc's mmap and trim
thresholds keeps the memory mapped and reused. Other C libraries are left as they are.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_THRESHOLD_BYTES = 512 << 20  # below this, allocations come from the heap; freed, they stay for the next step

_done = False


def keep_freed_memory() -> bool:
    """Set glibc's thresholds once per process; False where the C library is not glibc."""
    global _done
    if _done:
        return True
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        log.debug("no mallopt in the C library (%s): allocator left as it is", name)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    _done = bool(mallopt(_M_MMAP_THRESHOLD, _THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, 2 * _THRESHOLD_BYTES))
    return _done
