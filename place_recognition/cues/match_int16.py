"""Exact SIFT matching in 16-bit integer pairs on CPUs without AVX-512 VNNI (AVX2, AVX-VNNI, ARM NEON):
one kernel written in portable LLVM vector IR that LLVM specialises for the CPU it compiles on.

OpenCV's SIFT descriptors are integers 0..255 (`match_vnni.integer_descriptors` recovers them from the
unit rows), so a frame's dot products with the support descriptors are integer dot products, exact in
int32. The kernel takes them in Winograd's inner-product form (1968), which needs half the
multiplications: for each group of four dimensions,

    (q0 + v1)(q1 + v0) + (q2 + v3)(q3 + v2) = q.v (the four dimensions) + (q0 q1 + q2 q3) + (v0 v1 + v2 v3),

and the last two sums, xi(q) and eta(v) over the 32 groups, are one number per frame descriptor and per
support descriptor, subtracted once. Each int32 lane holds, as two int16, (q0, q2) of one frame
descriptor in one vector and (q1, q3) in another; the support descriptor's (v1, v3) and (v0, v2) are
broadcast and added (16-bit adds: at most 510), and the two sums are multiplied, sign-extended to int32,
and their even and odd products added into the lane's accumulator (at most 32 * 2 * 510^2 < 2^31). That
multiply-add is what LLVM turns into VPMADDWD + VPADDD on AVX2, into one VPDPWSSD where the CPU has
AVX-VNNI (or AVX-512 VNNI), and into SMULL / SMULL2 / ADDP on ARM NEON (`test_match_int16.py` compiles
it for each). No saturating instruction is involved (VPMADDUBSW saturates int16 on SIFT's 8-bit values
unless the sums it adds are bounded, as `match_avx2` bounds them). On this machine's Zen 3 cores the form
ran in 0.72 of the plain pair product's time (both exact; the multiplies share two of the four vector
pipes with the adds).

A pass takes up to REGISTERS x 8 frame descriptors (REGISTERS accumulators of 8 lanes) against every
support descriptor, one at a time: 32 groups, then in registers the best dot / |v| of each frame
descriptor within the support descriptor's image (`rowbest`) and the best dot / |q| of the support
descriptor over the frame's descriptors (`colbest`). A frame of up to 96 descriptors is one pass over the
support descriptors (256 bytes each); more descriptors are split into passes of equal size.

The float arithmetic after the integer product is `match_vnni`'s (float32(dot) / |v| and / |q|, the
maxima, then the other norm), so both kernels give the same values bit for bit, and they equal the
float32 product's within float32 round-off (about 1e-7).

Built where numba compiles for this machine's CPU and it has AVX2 or NEON and no AVX-512 (`AVAILABLE`;
an AVX-512 CPU keeps `match_vnni`'s kernel where it has VNNI, else the float32 product, as before). It is
the product on ARM; on AVX2, `match_avx2`'s byte chunks take fewer instructions and go first, and this
kernel runs with `PLACE_RECOGNITION_MATCH=int16`. `PLACE_RECOGNITION_MATCH=float32` (or
`PLACE_RECOGNITION_JIT=0`, or no numba) leaves the float32 product.
"""
from __future__ import annotations

import os

import numpy as np

from place_recognition.cues import compiled
from place_recognition.cues.match_vnni import ExactTiles, _inverse_norms, aligned_empty, integer_descriptors

LANES = 8                    # int32 lanes per vector (256 bits: AVX2; NEON splits it in two)
REGISTERS = 12               # frame-descriptor vectors per pass: 12 accumulators, the two broadcasts and
                             # the sums fit AVX2's 16 vector registers (llvm-mca: no spill)
GROUPS = 32                  # 128 dimensions as 32 groups of four (two int32 lanes of two int16 each)
REGISTER_STRIDE = 2 * GROUPS + 1  # 32-byte vectors per frame register in memory, one unused: loads 2048
                                  # bytes apart ran at 0.79 per cycle on Zen 3, 2080 apart at 2 (measured)

# Each group's dimensions in the order they are packed: the frame's (q0, q2), (q1, q3) and the support
# descriptor's (v1, v3), (v0, v2), as consecutive int16 pairs.
_QUERY_ORDER = (np.array([0, 2, 1, 3]) + 4 * np.arange(GROUPS)[:, None]).reshape(-1)
_SUPPORT_ORDER = (np.array([1, 3, 0, 2]) + 4 * np.arange(GROUPS)[:, None]).reshape(-1)


def _host_has_int16_simd() -> bool:
    """True when numba compiles for this machine's CPU, it has AVX2 (x86) or NEON (ARM), no AVX-512, and
    the kernel is not switched off (`PLACE_RECOGNITION_MATCH=float32`)."""
    if os.environ.get('PLACE_RECOGNITION_MATCH', 'auto') == 'float32':
        return False
    if compiled.host_has('avx512f'):
        return False          # AVX-512: match_vnni's kernel (VNNI) or the float32 product, unchanged
    return compiled.host_has('avx2') or compiled.host_has('neon')


AVAILABLE = _host_has_int16_simd()


class PairTiles(ExactTiles):
    """A bank's support descriptors as int16 pairs for `best_matches`."""

    def __init__(self, integers: np.ndarray, offsets: np.ndarray):
        lengths = np.diff(offsets)
        self.nonempty = np.flatnonzero(lengths > 0)
        self.size = len(integers)
        self.support = np.ascontiguousarray(integers[:, _SUPPORT_ORDER].astype(np.int16)).view(np.int32)  # (rows, 64)
        self.eta = pair_products(integers)
        self.inverse_norms = _inverse_norms(integers)
        image_of_row = np.repeat(np.arange(len(lengths)), lengths)
        position = np.full(len(lengths), -1, np.int64)
        position[self.nonempty] = np.arange(len(self.nonempty))
        self.row_image = np.ascontiguousarray(position[image_of_row], np.int64)   # row -> its non-empty image

    def best_matches(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(best_ab, best_ba) as the float32 product gives them: for each query row its largest cosine with
        each non-empty image, (n, images); for each support row its largest cosine with the query rows,
        (total,). None when the query rows are not integer SIFT vectors."""
        q = integer_descriptors(query)
        if q is None or len(q) == 0:
            return None
        packed, xi, query_inverse, n = pack_query(q)
        rowbest = np.full((len(self.nonempty), packed.shape[0] * LANES), -np.inf, np.float32)
        colbest = np.full(self.size, -np.inf, np.float32)
        best_matches(packed, xi, query_inverse, self.support, self.eta, self.inverse_norms, self.row_image,
                     rowbest, colbest)
        best_ab = (rowbest[:, :n].T * query_inverse.reshape(-1)[:n, None]).astype(np.float32)
        best_ba = colbest * self.inverse_norms
        return best_ab, best_ba


def pair_products(v: np.ndarray) -> np.ndarray:
    """xi / eta of Winograd's form: the sum of v[2j] v[2j + 1] over the 64 pairs of each row, int32."""
    w = v.astype(np.int32)
    return np.ascontiguousarray((w[:, 0::2] * w[:, 1::2]).sum(axis=1, dtype=np.int32))


def pack_query(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The frame's integer rows as (registers, REGISTER_STRIDE, 8) int32, 64-byte aligned: lane l of
    register z holds row 8z + l, at index 2g its (q0, q2) of group g and at 2g + 1 its (q1, q3), as two
    int16; padded with copies of the first row (they change no maximum). With xi and 1 / |q| per lane,
    (registers, 8)."""
    n = len(q)
    lanes = -(-n // LANES) * LANES
    padded = np.concatenate([q, np.repeat(q[:1], lanes - n, axis=0)])
    ordered = np.ascontiguousarray(padded[:, _QUERY_ORDER].astype(np.int16)).view(np.int32)
    packed = aligned_empty((lanes // LANES, REGISTER_STRIDE, LANES), np.int32)
    packed[:, :2 * GROUPS] = ordered.reshape(lanes // LANES, LANES, 2 * GROUPS).transpose(0, 2, 1)
    packed[:, 2 * GROUPS:] = 0
    return packed, pair_products(padded).reshape(-1, LANES), _inverse_norms(padded).reshape(-1, LANES), n


def pair_dot(builder, acc, a, b):
    """acc + (even + odd) of sext(a) * sext(b) in llvmlite IR, a and b 2 x LANES int16 seen as LANES int32:
    the portable form of a 16-bit multiply-add (VPMADDWD + VPADDD, VPDPWSSD with VNNI, SMULL + ADDP on
    NEON; `test_match_int16.py` compiles it for each)."""
    from llvmlite import ir
    i16, i32 = ir.IntType(16), ir.IntType(32)
    lanes = ir.VectorType(i32, LANES)
    wide, halves = ir.VectorType(i32, 2 * LANES), ir.VectorType(i16, 2 * LANES)
    p = builder.mul(builder.sext(builder.bitcast(a, halves), wide), builder.sext(builder.bitcast(b, halves), wide))
    even = builder.shuffle_vector(p, p, ir.Constant(lanes, list(range(0, 2 * LANES, 2))))
    odd = builder.shuffle_vector(p, p, ir.Constant(lanes, list(range(1, 2 * LANES, 2))))
    return builder.add(acc, builder.add(even, odd))


if AVAILABLE:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    _I16, _I32, _I64, _F32 = ir.IntType(16), ir.IntType(32), ir.IntType(64), ir.FloatType()
    _VI, _VF, _VH = ir.VectorType(_I32, LANES), ir.VectorType(_F32, LANES), ir.VectorType(_I16, 2 * LANES)

    def _pass_kernel(registers: int):
        """`registers` x 8 frame descriptors against one support descriptor, as a numba intrinsic:
        step(query, xi, query_inverse, support, eta, support_inverse, rowbest, colbest, register0, row,
        row_offset) updates rowbest[row_offset + 8 z + l] (the row's image) and colbest[row]."""

        @intrinsic
        def step(typingctx, query, xi, query_inverse, support, eta, support_inverse, rowbest, colbest, register0,
                 row, row_offset):
            sig = types.void(query, xi, query_inverse, support, eta, support_inverse, rowbest, colbest, register0,
                             row, row_offset)

            def codegen(context, builder, signature, args):
                arrays = [context.make_array(t)(context, builder, v) for t, v in zip(signature.args[:8], args[:8])]
                z0, t, row0 = (context.cast(builder, v, ty, types.int64)
                               for v, ty in zip(args[8:], signature.args[8:]))
                kinds = (_I32, _I32, _F32, _I32, _I32, _F32, _F32, _F32)
                q_ptr, xi_ptr, qi_ptr, s_ptr, eta_ptr, si_ptr, rb_ptr, cb_ptr = (
                    builder.bitcast(a.data, k.as_pointer()) for a, k in zip(arrays, kinds))

                code = compiled.VectorCode(builder, LANES)
                at, vector, splat = code.at, code.vector, code.splat

                def add16(a, b):          # lane-wise int16 adds of two vectors of int16 pairs
                    return builder.bitcast(builder.add(builder.bitcast(a, _VH), builder.bitcast(b, _VH)), _VI)

                module = builder.module
                vmax = cgutils.get_or_insert_function(module, ir.FunctionType(_VF, [_VF] * 2),
                                                      f'llvm.maxnum.v{LANES}f32')
                hmax = cgutils.get_or_insert_function(module, ir.FunctionType(_F32, [_VF]),
                                                      f'llvm.vector.reduce.fmax.v{LANES}f32')
                one = ir.Constant(_I64, 1)
                q_base = at(q_ptr, (REGISTER_STRIDE * LANES, z0))
                s_base = at(s_ptr, (2 * GROUPS, t))
                accumulators = [cgutils.alloca_once_value(builder, ir.Constant(_VI, [0] * LANES))
                                for _ in range(registers)]
                with cgutils.for_range(builder, ir.Constant(_I64, GROUPS)) as loop:
                    g = loop.index
                    v13 = splat(builder.load(at(s_base, (2, g))), _VI)
                    v02 = splat(builder.load(at(s_base, (2, g), (1, one))), _VI)
                    for z in range(registers):
                        q02 = vector(at(q_base, (REGISTER_STRIDE * LANES * z, one), (2 * LANES, g)), _VI)
                        q13 = vector(at(q_base, (REGISTER_STRIDE * LANES * z + LANES, one), (2 * LANES, g)), _VI)
                        acc = accumulators[z]
                        builder.store(pair_dot(builder, builder.load(acc), add16(q02, v13), add16(q13, v02)), acc)
                support_inv = splat(builder.load(at(si_ptr, (1, t))), _VF)
                support_eta = splat(builder.load(at(eta_ptr, (1, t))), _VI)
                column = None
                for z in range(registers):
                    xi_z = vector(at(xi_ptr, (LANES, z0), (LANES * z, one)), _VI)
                    dot = builder.sub(builder.sub(builder.load(accumulators[z]), xi_z), support_eta)
                    value = builder.sitofp(dot, _VF)
                    q_inv = vector(at(qi_ptr, (LANES, z0), (LANES * z, one)), _VF)
                    c = builder.fmul(value, q_inv)
                    column = c if column is None else builder.call(vmax, [column, c])
                    rb = at(rb_ptr, (1, row0), (LANES, z0), (LANES * z, one))
                    builder.store(builder.call(vmax, [vector(rb, _VF), builder.fmul(value, support_inv)]),
                                  builder.bitcast(rb, _VF.as_pointer()), align=4)
                cb = at(cb_ptr, (1, t))
                best = builder.call(hmax, [column])
                old = builder.load(cb)
                builder.store(builder.select(builder.fcmp_ordered('>', best, old), best, old), cb)
                return context.get_dummy_value()

            return sig, codegen

        return step

    (_step1, _step2, _step3, _step4, _step5, _step6, _step7, _step8, _step9, _step10, _step11,
     _step12) = (_pass_kernel(r) for r in range(1, REGISTERS + 1))

    @compiled._compiled
    def _support_pass(r, query, xi, query_inverse, support, eta, support_inverse, row_image, rowbest, colbest,
                      z0):  # pragma: no cover - compiled
        """Registers z0 .. z0 + r of the query against every support row (r <= REGISTERS)."""
        lanes = rowbest.shape[1]
        flat_rows = rowbest.reshape(rowbest.size)
        for t in range(row_image.size):
            row0 = row_image[t] * lanes
            if r == 12:
                _step12(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 11:
                _step11(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 10:
                _step10(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 9:
                _step9(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 8:
                _step8(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 7:
                _step7(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 6:
                _step6(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 5:
                _step5(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 4:
                _step4(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 3:
                _step3(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 2:
                _step2(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)
            else:
                _step1(query, xi, query_inverse, support, eta, support_inverse, flat_rows, colbest, z0, t, row0)

    @compiled._compiled
    def best_matches(query, xi, query_inverse, support, eta, support_inverse, row_image, rowbest,
                     colbest):  # pragma: no cover - compiled
        """rowbest[image, l] = max dot / |v| over the image's rows v, colbest[row] = max dot / |q| over the
        query rows q (both start at -inf). query: (registers, REGISTER_STRIDE, 8) int32 of int16 pairs (`pack_query`),
        xi: (registers, 8); support: (rows, 64) int32 of int16 pairs in _SUPPORT_ORDER, eta: (rows,);
        row_image: each support row's non-empty image. Passes of equal size."""
        registers = query.shape[0]
        passes = (registers + REGISTERS - 1) // REGISTERS
        z0 = 0
        for p in range(passes):
            r = registers // passes + (1 if p < registers % passes else 0)
            _support_pass(r, query, xi, query_inverse, support, eta, support_inverse, row_image, rowbest, colbest,
                          z0)
            z0 += r
