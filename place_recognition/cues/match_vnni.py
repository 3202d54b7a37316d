"""Exact SIFT matching in 8-bit integers (AVX-512 VNNI): the match kernel row's product at four times the
float32 rate, both maxima taken in registers.

OpenCV's SIFT descriptors are integers 0..255 before the package normalises them, so a frame's dot
products with the support descriptors are integer dot products, exact in int32, divided by two norms.
VPDPBUSD multiplies 64 unsigned bytes by 64 signed bytes and adds them in fours into 16 int32 lanes:
the frame's descriptors go in as unsigned bytes and the support descriptors as v - 128 (signed bytes),
and q.v = q.(v - 128) + 128 sum(q). One tile is up to 96 frame descriptors (six registers of 16) by
four support descriptors of one image: 24 int32 accumulators over the 32 groups of four dimensions, then
in registers the best dot / |v| of each frame descriptor within the image (the segmented max) and the
best dot / |q| of each support descriptor over the frame's descriptors. Each image's descriptors are
padded to a multiple of four with copies of its first one, which changes no maximum.

The integers are recovered from the unit float32 rows (scale by the integer vector's norm, round) and a
row counts only if normalising the recovered integers gives the stored row back bit for bit; a frame or
a model with any row that does not (descriptors that are not OpenCV SIFT) uses the float32 product.
The results equal the float32 product's within float32 round-off (about 1e-7): the integer products
are exact and each maximum is one float32 rounding of dot / norm from the true value.

Built only where numba targets this machine's CPU and it has AVX-512 VNNI (`AVAILABLE`); elsewhere,
with `PLACE_RECOGNITION_JIT=0` or without numba, `MatchLayout` uses the float32 product.
"""
from __future__ import annotations

import os

import numpy as np

from place_recognition.cues import compiled
from place_recognition.cues.sift import l2_normalise

QUERY_REGISTERS = 6          # frame descriptors per tile: 6 x 16 lanes
TILE_SUPPORT = 4             # support descriptors per tile (all of one image)
_GROUPS = 32                 # 128 dimensions in groups of four bytes (one int32 lane each)
_RECOVERY_ROWS = 4096        # rows per chunk of the integer recovery


def _host_has_vnni() -> bool:
    """True when numba compiles for this machine's CPU and that CPU has AVX-512 F, BW and VNNI."""
    if os.environ.get('PLACE_RECOGNITION_VNNI', '1') == '0':
        return False
    return compiled.host_has('avx512f', 'avx512bw', 'avx512vnni')


AVAILABLE = _host_has_vnni()


def integer_descriptors(rows: np.ndarray) -> np.ndarray | None:
    """The 0..255 integer vectors whose L2 normalisation gives `rows` (float32, (n, 128)) bit for bit, as
    uint8; None when any row has no such vector (descriptors that are not OpenCV SIFT)."""
    x = np.asarray(rows, np.float32)
    if x.ndim != 2 or x.shape[1] != 4 * _GROUPS:
        return None
    out = np.empty(x.shape, np.uint8)
    for a in range(0, len(x), _RECOVERY_ROWS):          # bounded float64 temporaries for large banks
        chunk = x[a:a + _RECOVERY_ROWS]
        if chunk.min() < 0 or not np.isfinite(chunk).all():
            return None
        # The integer vector's norm: about 512 (SIFT scales to 512), less where the largest entry
        # saturated at 255 (then it is 255 / max). Two refinements from the rounded vector's own norm
        # settle it.
        with np.errstate(divide='ignore'):
            scale = np.minimum(512.0, 255.0 / chunk.max(axis=1, keepdims=True).astype(np.float64))
        v = np.rint(chunk * scale)
        for _ in range(2):
            v = np.rint(chunk * np.sqrt(np.square(v).sum(axis=1, keepdims=True)))
        if v.max() > 255 or not np.array_equal(l2_normalise(v), chunk):
            return None
        out[a:a + len(chunk)] = v
    return out


def _inverse_norms(v: np.ndarray) -> np.ndarray:
    """1 / |v| per row in float32 (0 for a zero row, whose dot products are all 0)."""
    out = np.zeros(len(v), np.float32)
    for a in range(0, len(v), _RECOVERY_ROWS):
        squares = np.square(v[a:a + _RECOVERY_ROWS], dtype=np.int32).sum(axis=1)   # exact: < 2^31
        norms = np.sqrt(squares.astype(np.float64))
        np.divide(1.0, norms, out=norms, where=norms > 0)
        out[a:a + len(norms)] = np.where(squares > 0, norms, 0.0)
    return out


def aligned_empty(shape: tuple, dtype, alignment: int = 64) -> np.ndarray:
    """An empty C-ordered array whose data starts on a multiple of `alignment` bytes, so that a vector
    load from it never straddles two cache lines (NumPy aligns small arrays to 16 bytes only; the 16-bit
    pair kernel ran 1.45 times slower on Zen 3 when its frame started 16 bytes off a 32-byte boundary)."""
    dtype = np.dtype(dtype)
    size = int(np.prod(shape)) * dtype.itemsize
    raw = np.empty(size + alignment, np.uint8)
    start = -raw.ctypes.data % alignment
    return raw[start:start + size].view(dtype).reshape(shape)


class ExactTiles:
    """What every exact-product layout shares: it is built from a bank's integer descriptors (`from_bank`),
    and its kernel compiled (or read from numba's cache) when it is built, not on a robot's first frame.
    Subclasses take (integer descriptors, offsets) and give `best_matches`."""

    @classmethod
    def from_bank(cls, descriptors: np.ndarray, offsets: np.ndarray):
        """Tiles of a bank, or None when its descriptors are not integer SIFT vectors (or it is empty)."""
        integers = integer_descriptors(descriptors)
        if integers is None or len(integers) == 0:
            return None
        tiles = cls(integers, np.asarray(offsets, np.int64))
        tiles.best_matches(np.asarray(descriptors[:1], np.float32))   # compile (or load) now, not on a frame
        return tiles


class MatchTiles(ExactTiles):
    """A bank's support descriptors as signed-byte tiles for `best_matches`."""

    def __init__(self, integers: np.ndarray, offsets: np.ndarray):
        lengths = np.diff(offsets)
        self.nonempty = np.flatnonzero(lengths > 0)
        padded = -(-lengths[self.nonempty] // TILE_SUPPORT) * TILE_SUPPORT
        starts = np.zeros(len(padded) + 1, np.int64)
        np.cumsum(padded, out=starts[1:])
        # Padded slot -> original row: each image's rows, then copies of its first row.
        slot_image = np.repeat(np.arange(len(padded)), padded)
        within = np.arange(int(starts[-1])) - starts[slot_image]
        rows = offsets[self.nonempty][slot_image] + np.where(within < lengths[self.nonempty][slot_image], within, 0)
        v = integers[rows]
        self.support = (v ^ np.uint8(0x80)).view(np.int8).view(np.int32)     # v - 128 as signed bytes
        self.inverse_norms = _inverse_norms(v)
        self.tile_image = np.ascontiguousarray(slot_image[::TILE_SUPPORT], np.int64)
        first_slot = np.full(len(integers), -1, np.int64)
        real = within < lengths[self.nonempty][slot_image]
        first_slot[rows[real]] = np.flatnonzero(real)
        self.first_slot = first_slot          # original row -> its slot (every row has one)

    def best_matches(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(best_ab, best_ba) as the float32 product gives them: for each query row its largest cosine with
        each non-empty image, (n, images); for each support row its largest cosine with the query rows,
        (total,). None when the query rows are not integer SIFT vectors."""
        q = integer_descriptors(query)
        if q is None or len(q) == 0:
            return None
        n = len(q)
        lanes = -(-n // 16) * 16
        padded = np.concatenate([q, np.repeat(q[:1], lanes - n, axis=0)])   # copies change no maximum
        # (registers, 32 groups, 16 lanes): lane l of register z holds bytes 4g..4g+3 of row 16z + l.
        packed = np.ascontiguousarray(padded.view(np.int32).reshape(lanes // 16, 16, _GROUPS).transpose(0, 2, 1))
        correction = (128 * padded.sum(axis=1, dtype=np.int64)).astype(np.int32).reshape(-1, 16)
        query_inverse = _inverse_norms(padded)
        rowbest = np.full((len(self.nonempty), lanes), -np.inf, np.float32)
        colbest = np.full(len(self.inverse_norms), -np.inf, np.float32)
        _best_matches(packed, correction, query_inverse.reshape(-1, 16), self.support, self.inverse_norms,
                      self.tile_image, rowbest, colbest)
        best_ab = (rowbest[:, :n].T * query_inverse[:n, None]).astype(np.float32)
        best_ba = (colbest * self.inverse_norms)[self.first_slot]
        return best_ab, best_ba


if AVAILABLE:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    _I32, _I64, _F32 = ir.IntType(32), ir.IntType(64), ir.FloatType()
    _V16I, _V16F = ir.VectorType(_I32, 16), ir.VectorType(_F32, 16)

    def _tile_kernel(registers: int):
        """The tile of `registers` x 16 frame descriptors by TILE_SUPPORT support descriptors, as a numba
        intrinsic: tile(query, correction, query_inverse, support, support_inverse, rowbest, colbest,
        register0, tile, row_offset) updates rowbest[row_offset + 16 r + l] and colbest[4 tile + s]."""

        @intrinsic
        def tile(typingctx, query, correction, query_inverse, support, support_inverse, rowbest, colbest,
                 register0, tile_index, row_offset):
            sig = types.void(query, correction, query_inverse, support, support_inverse, rowbest, colbest,
                             register0, tile_index, row_offset)

            def codegen(context, builder, signature, args):
                arrays = [context.make_array(t)(context, builder, v) for t, v in zip(signature.args[:7], args[:7])]
                z0, t, row0 = (context.cast(builder, v, ty, types.int64)
                               for v, ty in zip(args[7:], signature.args[7:]))
                kinds = (_I32, _I32, _F32, _I32, _F32, _F32, _F32)
                q_ptr, c_ptr, qi_ptr, s_ptr, si_ptr, rb_ptr, cb_ptr = (
                    builder.bitcast(a.data, k.as_pointer()) for a, k in zip(arrays, kinds))

                def at(ptr, *terms):
                    offset = ir.Constant(_I64, 0)
                    for scale, value in terms:
                        offset = builder.add(offset, builder.mul(value, ir.Constant(_I64, scale)))
                    return builder.gep(ptr, [offset])

                def vector(ptr, kind):
                    return builder.load(builder.bitcast(ptr, kind.as_pointer()), align=4)

                def splat(value, kind):
                    v = builder.insert_element(ir.Constant(kind, None), value, ir.Constant(_I32, 0))
                    return builder.shuffle_vector(v, ir.Constant(kind, None), ir.Constant(_V16I, [0] * 16))

                module = builder.module
                dot = cgutils.get_or_insert_function(module, ir.FunctionType(_V16I, [_V16I] * 3),
                                                     'llvm.x86.avx512.vpdpbusd.512')
                vmax = cgutils.get_or_insert_function(module, ir.FunctionType(_V16F, [_V16F] * 2),
                                                      'llvm.maxnum.v16f32')
                hmax = cgutils.get_or_insert_function(module, ir.FunctionType(_F32, [_V16F]),
                                                      'llvm.vector.reduce.fmax.v16f32')
                one = ir.Constant(_I64, 1)
                q_base = at(q_ptr, (_GROUPS * 16, z0))
                s_base = at(s_ptr, (TILE_SUPPORT * _GROUPS, t))
                accumulators = [[cgutils.alloca_once_value(builder, ir.Constant(_V16I, [0] * 16))
                                 for _ in range(TILE_SUPPORT)] for _ in range(registers)]
                with cgutils.for_range(builder, ir.Constant(_I64, _GROUPS)) as loop:
                    g = loop.index
                    lanes = [vector(at(q_base, (_GROUPS * 16 * z, one), (16, g)), _V16I) for z in range(registers)]
                    for s in range(TILE_SUPPORT):
                        b = splat(builder.load(at(s_base, (_GROUPS * s, one), (1, g))), _V16I)
                        for z in range(registers):
                            acc = accumulators[z][s]
                            builder.store(builder.call(dot, [builder.load(acc), lanes[z], b]), acc)
                support_inv = [splat(builder.load(at(si_ptr, (TILE_SUPPORT, t), (s, one))), _V16F)
                               for s in range(TILE_SUPPORT)]
                column = [None] * TILE_SUPPORT
                for z in range(registers):
                    corr = vector(at(c_ptr, (16, z0), (16 * z, one)), _V16I)
                    q_inv = vector(at(qi_ptr, (16, z0), (16 * z, one)), _V16F)
                    row = None
                    for s in range(TILE_SUPPORT):
                        value = builder.sitofp(builder.add(builder.load(accumulators[z][s]), corr), _V16F)
                        r = builder.fmul(value, support_inv[s])
                        row = r if row is None else builder.call(vmax, [row, r])
                        c = builder.fmul(value, q_inv)
                        column[s] = c if column[s] is None else builder.call(vmax, [column[s], c])
                    rb = at(rb_ptr, (1, row0), (16, z0), (16 * z, one))
                    builder.store(builder.call(vmax, [vector(rb, _V16F), row]),
                                  builder.bitcast(rb, _V16F.as_pointer()), align=4)
                for s in range(TILE_SUPPORT):
                    cb = at(cb_ptr, (TILE_SUPPORT, t), (s, one))
                    best = builder.call(hmax, [column[s]])
                    old = builder.load(cb)
                    builder.store(builder.select(builder.fcmp_ordered('>', best, old), best, old), cb)
                return context.get_dummy_value()

            return sig, codegen

        return tile

    _tile6, _tile5, _tile4, _tile3, _tile2, _tile1 = (_tile_kernel(r) for r in range(6, 0, -1))

    @compiled._compiled
    def _best_matches(query, correction, query_inverse, support, support_inverse, tile_image, rowbest,
                      colbest):  # pragma: no cover - compiled
        """rowbest[image, l] = max dot / |v| over the image's rows v, colbest[slot] = max dot / |q| over the
        query rows q (both start at -inf). query: (registers, 32, 16) int32 of unsigned bytes; support:
        (slots, 32) int32 of signed bytes, v - 128; tile_image: the image of each tile of 4 slots."""
        registers = query.shape[0]
        lanes = rowbest.shape[1]
        flat_rows = rowbest.reshape(rowbest.size)
        z0 = 0
        while z0 < registers:
            r = min(QUERY_REGISTERS, registers - z0)
            for t in range(tile_image.size):
                row0 = tile_image[t] * lanes
                if r == 6:
                    _tile6(query, correction, query_inverse, support, support_inverse, flat_rows, colbest, z0, t, row0)
                elif r == 5:
                    _tile5(query, correction, query_inverse, support, support_inverse, flat_rows, colbest, z0, t, row0)
                elif r == 4:
                    _tile4(query, correction, query_inverse, support, support_inverse, flat_rows, colbest, z0, t, row0)
                elif r == 3:
                    _tile3(query, correction, query_inverse, support, support_inverse, flat_rows, colbest, z0, t, row0)
                elif r == 2:
                    _tile2(query, correction, query_inverse, support, support_inverse, flat_rows, colbest, z0, t, row0)
                else:
                    _tile1(query, correction, query_inverse, support, support_inverse, flat_rows, colbest, z0, t, row0)
            z0 += r
