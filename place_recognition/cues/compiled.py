"""Compiled inner loops (numba) are optional: whether they are on, what the CPU has, the one njit wrapper every
compiled loop uses, and a watch that says when numba compiles (a first start after an install takes tens of
seconds for it: without a word it looks like a hang)."""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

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


CACHED = True            # every compiled loop is cached on disk (False: some found no writable cache folder)

# The count rows' loops with a reciprocal estimate plus one Newton step instead of a division: AVX-512
# (16 lanes), or AVX2 with FMA (8 lanes) where the CPU has no AVX-512. PLACE_RECOGNITION_CRFH_ROWS=exact
# keeps the portable loop (IEEE division) on every CPU.
_EXACT_ROWS = os.environ.get('PLACE_RECOGNITION_CRFH_ROWS', 'auto') == 'exact'
AVX512 = host_has('avx512f') and not _EXACT_ROWS
AVX2 = host_has('avx2', 'fma') and not AVX512 and not _EXACT_ROWS


class VectorCode:
    """The address, load and broadcast steps every hand-written vector kernel's codegen uses (an llvmlite IR
    builder and its vectors of `lanes` 32-bit lanes): written once for the AVX2 and the 16-bit-pair SIFT products
    (the AVX-512 VNNI kernel keeps its own copy: no CPU here can compile it, so a change there is untested)."""

    def __init__(self, builder, lanes: int):
        from llvmlite import ir
        self._ir, self._builder = ir, builder
        self._i64 = ir.IntType(64)
        self._mask = ir.Constant(ir.VectorType(ir.IntType(32), lanes), [0] * lanes)

    def at(self, ptr, *terms):
        """ptr + sum of scale * value over (scale, value) terms (values are i64), as a GEP."""
        ir, builder = self._ir, self._builder
        offset = ir.Constant(self._i64, 0)
        for scale, value in terms:
            offset = builder.add(offset, builder.mul(value, ir.Constant(self._i64, scale)))
        return builder.gep(ptr, [offset])

    def vector(self, ptr, kind):
        """A vector of `kind` loaded from ptr (4-byte alignment: no alignment is assumed)."""
        return self._builder.load(self._builder.bitcast(ptr, kind.as_pointer()), align=4)

    def splat(self, value, kind):
        """`value` in every lane of a vector of `kind`."""
        ir, builder = self._ir, self._builder
        v = builder.insert_element(ir.Constant(kind, None), value, ir.Constant(ir.IntType(32), 0))
        return builder.shuffle_vector(v, ir.Constant(kind, None), self._mask)


def _compiled(function):
    """njit with numba's on-disk cache; without it where numba finds no writable cache folder (a
    read-only install and no writable home), rather than failing at import: then each process compiles
    once, about a second, when its first layout is built."""
    global CACHED
    options = dict(nogil=True, boundscheck=False, error_model='numpy')
    try:
        return njit(cache=True, **options)(function)
    except RuntimeError:         # numba: "cannot cache function ...: no locator available"
        CACHED = False
        return njit(cache=False, **options)(function)


@dataclass
class Compiles:
    """What numba compiled while `watch_compiles` watched: loops not found in its cache, and the seconds spent."""

    count: int = 0
    seconds: float = 0.0


@contextmanager
def watch_compiles(announce: Callable[[str], None]) -> Iterator[Compiles]:
    """While inside, call `announce(name of the loop)` once, the moment numba starts compiling a loop it found
    in no cache (a first start after an install, another CPU, an unwritable cache folder); yields the
    `Compiles` of the block. Loading a cached loop is no compile. Without numba nothing is compiled."""
    compiles = Compiles()
    if not AVAILABLE:
        yield compiles
        return
    from numba.core import event
    lock, depth, started = threading.Lock(), [0], [0.0]

    class Listener(event.Listener):
        def on_start(self, ev) -> None:
            with lock:
                depth[0] += 1
                compiles.count += 1
                first = compiles.count == 1
                if depth[0] == 1:
                    started[0] = time.perf_counter()
            if first:
                dispatcher = ev.data.get('dispatcher')
                announce(getattr(getattr(dispatcher, 'py_func', None), '__name__', 'a compiled loop'))

        def on_end(self, ev) -> None:
            with lock:
                depth[0] -= 1
                if depth[0] == 0:
                    compiles.seconds += time.perf_counter() - started[0]

    with event.install_listener('numba:compile', Listener()):
        yield compiles
