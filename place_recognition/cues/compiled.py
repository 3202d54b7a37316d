"""Compiled inner loops (numba) are optional: whether they are on, what the CPU has, and the one njit wrapper every
compiled loop uses."""
from __future__ import annotations

import os

AVAILABLE = False


if os.environ.get('PLACE_RECOGNITION_JIT', '1') != '0':
    try:
        from numba import njit
        AVAILABLE = True
    except ImportError:          # optional accelerator: the NumPy paths are used
        pass


def host_has(*features: str) -> bool:
    """True when numba compiles for this machine's CPU (not cross-compiling) and that CPU has `features`
    (LLVM's names, e.g. 'avx512f')."""
    if not AVAILABLE:
        return False
    try:
        import llvmlite.binding as llvm
        from numba.core import config
    except ImportError:
        return False
    if config.CPU_NAME not in (None, 'host'):          # NUMBA_CPU_NAME: the target's features are unknown
        return False
    found = llvm.get_host_cpu_features()
    return all(found.get(f, False) for f in features)


# The count rows' loops with a reciprocal estimate plus one Newton step instead of a division: AVX-512
# (16 lanes), or AVX2 with FMA (8 lanes) where the CPU has no AVX-512. PLACE_RECOGNITION_CRFH_ROWS=exact
# keeps the portable loop (IEEE division) on every CPU.
_EXACT_ROWS = os.environ.get('PLACE_RECOGNITION_CRFH_ROWS', 'auto') == 'exact'
AVX512 = host_has('avx512f') and not _EXACT_ROWS
AVX2 = host_has('avx2', 'fma') and not AVX512 and not _EXACT_ROWS


def _compiled(function):
    """njit with numba's on-disk cache; without it where numba finds no writable cache folder (a
    read-only install and no writable home), rather than failing at import: then each process compiles
    once, about a second, when its first layout is built."""
    options = dict(nogil=True, boundscheck=False, error_model='numpy')
    try:
        return njit(cache=True, **options)(function)
    except RuntimeError:         # numba: "cannot cache function ...: no locator available"
        return njit(cache=False, **options)(function)
