"""Keep freed memory in the process for reuse instead of handing it back to the kernel (glibc malloc).

OpenCV's interest point detector and NumPy allocate and free multi-megabyte buffers on every frame.
By default glibc serves large blocks with fresh mmap() calls and returns the freed top of the heap to
the kernel until its thresholds have adapted (they only rise once a large block has been freed), so
in a fresh process, such as a training extraction worker, every frame pays its buffers again in page
faults: about 7,400 faults and 11 ms of system time per 320x180 frame for CRFH + SIFT extraction on
this machine, more than half the arithmetic. Raising the mmap and trim thresholds up front lets freed
blocks be reused; the process keeps its peak footprint instead of shrinking between frames.
Elsewhere than glibc this does nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD_MAX = 32 << 20      # glibc's upper limit on 64-bit systems
_TRIM_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Make glibc reuse freed blocks of up to 32 MB (True if the settings were applied)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))
