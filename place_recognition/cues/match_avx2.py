"""Exact SIFT matching on AVX2 with VPMADDUBSW: byte products summed in 16-bit chunks that cannot saturate.

OpenCV's SIFT descriptors are integers 0..255 (`match_vnni.integer_descriptors` recovers them from the
unit rows), so a frame's dot products with the support descriptors are integer dot products. VPMADDUBSW
multiplies 32 unsigned bytes by 32 signed bytes and adds adjacent products into 16 int16, saturating;
VPMADDWD with ones adds adjacent int16 into 8 int32. The frame's descriptors go in as signed bytes
q - 128 and the support descriptor's bytes, broadcast, as the unsigned operand, so q.v = (q - 128).v +
128 sum(v), the last term one integer per support descriptor (the accumulators start at it).

No sum saturates or wraps, whatever the frame: an int16 that adds products over dimensions whose support
bytes add up to w lies in [-128 w, 127 w], within int16 while w <= 256 (CAPACITY). So each support
descriptor is cut once, when the model loads (`pack_support`), into chunks of one to three steps; a step
is one group of four dimensions and the four support bytes multiplied there, and the bytes of a chunk's
steps add up to at most 256 in the first two dimensions of their groups and at most 256 in the last two.
A chunk costs one VPMADDUBSW per step, the steps added in int16 (exact: the sum is in range), then one
VPMADDWD with ones and one VPADDD into the int32 accumulator. A group whose four bytes are zero takes no
step; a group with more than 256 in one half is split into two steps of half its bytes. Steps go into
chunks first-fit in decreasing order of weight. No support descriptor needs a fallback: any bytes pack.

On the model of every multifloor frame (56,826 support descriptors, 69 % of them with entries above 127,
3 to 13 such entries each): 29.9 steps in 10.7 chunks per descriptor, so 40.7 multiplying instructions
and 29.9 adds per 8 frame descriptors x 128 dimensions, where `match_int16` takes 32 VPMADDWD and 96 adds.
VPMADDUBSW and VPMADDWD run on the same two of Zen 3's four vector pipes (measured: two per cycle each,
two per cycle mixed) and the adds on all four, so the chunks need about 0.64 of the 16-bit pairs' cycles.
The plain form (one VPMADDUBSW, VPMADDWD and VPADDD per group of every descriptor, with the support
bytes clipped to 127 and a sparse correction for the rest) would need 64 multiplying instructions plus the
corrections: no faster than the 16-bit pairs on these pipes.

A pass takes up to REGISTERS x 8 frame descriptors (one int32 accumulator each) against every support
descriptor, one at a time: the descriptor's chunks of 3, then of 2, then of 1 step, each size a
branch-free block (the descriptors are ordered by their three chunk counts, so the loops' counts repeat
for long runs of descriptors and their branches are predicted); then, in registers, the best dot / |v|
of each frame descriptor within the support descriptor's image (`rowbest`) and the best dot / |q| of the
support descriptor over the frame's descriptors (`colbest`). More frame descriptors are split into passes
of equal size. The float steps are `match_vnni`'s, so every integer kernel gives the same values bit for
bit.

Built where numba compiles for this machine's CPU and it has AVX2 and no AVX-512 (`AVAILABLE`; an AVX-512
CPU keeps `match_vnni`'s kernel where it has VNNI, else the float32 product). `PLACE_RECOGNITION_MATCH=int16`
takes `match_int16`'s kernel instead, `PLACE_RECOGNITION_MATCH=float32` the float32 product.
"""
from __future__ import annotations

import os

import numpy as np

from place_recognition.cues import compiled
from place_recognition.cues.banks import _ragged_arange
from place_recognition.cues.match_vnni import ExactTiles, _inverse_norms, aligned_empty, integer_descriptors

LANES = 8                    # int32 lanes per vector (256 bits)
REGISTERS = 12               # frame-descriptor vectors per pass: 12 int32 accumulators, three broadcast
                             # steps, the ones and two products (two accumulators spill: one load and
                             # one store per chunk)
GROUPS = 32                  # 128 dimensions in groups of four bytes (one int32 lane each)
REGISTER_STRIDE = GROUPS + 1  # 32-byte vectors per frame register in memory, one unused: loads 1024 bytes
                              # apart ran at 1.63 per cycle on Zen 3, 1056 apart at 2 (measured)
CAPACITY = 256               # support weight of one int16 sum: 128 * 256 = 2^15, no saturation
MAX_STEPS = 3                # steps per chunk: 3, 2 or 1, each size a branch-free block of code


def _host_has_avx2() -> bool:
    """True when numba compiles for this machine's CPU, it has AVX2 and no AVX-512, and neither of the
    other products is asked for (`PLACE_RECOGNITION_MATCH=int16` or `float32`)."""
    if os.environ.get('PLACE_RECOGNITION_MATCH', 'auto') in ('float32', 'int16'):
        return False
    return compiled.host_has('avx2') and not compiled.host_has('avx512f')


AVAILABLE = _host_has_avx2()


class ChunkTiles(ExactTiles):
    """A bank's support descriptors as chunks of byte steps for `best_matches`, in the kernel's order: by
    their counts of chunks of 3, 2 and 1 steps."""

    def __init__(self, integers: np.ndarray, offsets: np.ndarray):
        lengths = np.diff(offsets)
        self.nonempty = np.flatnonzero(lengths > 0)
        self.size = len(integers)
        groups, words, counts, row_steps = pack_support(integers)
        order = np.lexsort(counts.T[::-1])                      # kernel position -> support row
        steps = _ragged_arange(row_steps[order], np.diff(row_steps)[order])
        self.groups, self.words = groups[steps], words[steps]
        self.chunk_counts = np.ascontiguousarray(counts[order]).reshape(-1)     # MAX_STEPS per position
        self.row_steps = np.zeros(len(order) + 1, np.int64)
        np.cumsum(np.diff(row_steps)[order], out=self.row_steps[1:])
        self.correction = (128 * integers[order].sum(axis=1, dtype=np.int64)).astype(np.int32)
        self.inverse_norms = _inverse_norms(integers[order])
        image_of_row = np.repeat(np.arange(len(lengths)), lengths)
        position = np.full(len(lengths), -1, np.int64)
        position[self.nonempty] = np.arange(len(self.nonempty))
        self.row_image = np.ascontiguousarray(position[image_of_row][order], np.int64)  # non-empty image
        self.rank = np.empty(len(order), np.int64)              # support row -> kernel position
        self.rank[order] = np.arange(len(order))

    def best_matches(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(best_ab, best_ba) as the float32 product gives them: for each query row its largest cosine with
        each non-empty image, (n, images); for each support row its largest cosine with the query rows,
        (total,). None when the query rows are not integer SIFT vectors."""
        q = integer_descriptors(query)
        if q is None or len(q) == 0:
            return None
        packed, query_inverse, n = pack_query(q)
        rowbest = np.full((len(self.nonempty), packed.shape[0] * LANES), -np.inf, np.float32)
        colbest = np.full(self.size, -np.inf, np.float32)
        best_matches(packed, query_inverse, self.groups, self.words, self.chunk_counts, self.row_steps,
                     self.correction, self.inverse_norms, self.row_image, rowbest, colbest)
        best_ab = (rowbest[:, :n].T * query_inverse.reshape(-1)[:n, None]).astype(np.float32)
        best_ba = (colbest * self.inverse_norms)[self.rank]
        return best_ab, best_ba


def pack_query(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The frame's integer rows as signed bytes q - 128 in (registers, REGISTER_STRIDE, 8) int32, 64-byte
    aligned: lane l of register z holds bytes 4g..4g+3 of row 8z + l at index g < 32; padded with copies of
    the first row (they change no maximum). With 1 / |q| per lane, (registers, 8)."""
    n = len(q)
    lanes = -(-n // LANES) * LANES
    padded = np.concatenate([q, np.repeat(q[:1], lanes - n, axis=0)])
    signed = (padded ^ np.uint8(0x80)).view(np.int32)                    # q - 128 as signed bytes
    packed = aligned_empty((lanes // LANES, REGISTER_STRIDE, LANES), np.int32)
    packed[:, :GROUPS] = signed.reshape(lanes // LANES, LANES, GROUPS).transpose(0, 2, 1)
    packed[:, GROUPS:] = 0
    return packed, _inverse_norms(padded).reshape(-1, LANES), n


def chunk_sums(groups: np.ndarray, words: np.ndarray, counts: np.ndarray, row_steps: np.ndarray,
               row: int) -> list[tuple[np.ndarray, int, int]]:
    """The chunks of `pack_support`'s row `row` as (the bytes its steps add to each of the 128 dimensions,
    its weight in dimensions 0-1, in dimensions 2-3 of the groups): what the packing promises, for tests."""
    out, j = [], int(row_steps[row])
    step_bytes = words.view(np.uint8).reshape(-1, 4).astype(np.int64)
    for size, count in zip(range(MAX_STEPS, 0, -1), counts[row]):
        for _ in range(int(count)):
            total = np.zeros(4 * GROUPS, np.int64)
            for s in range(j, j + size):
                total[4 * int(groups[s]):4 * int(groups[s]) + 4] += step_bytes[s]
            b = step_bytes[j:j + size]
            out.append((total, int(b[:, :2].sum()), int(b[:, 2:].sum())))
            j += size
    return out


def _compiled_if_numba(function):
    """`compiled._compiled` where numba is on; else the plain function (the packing is then never run: no
    kernel uses it)."""
    return compiled._compiled(function) if compiled.AVAILABLE else function


def pack_support(integers: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The support rows' chunks: groups uint8 and words int32, each step's group and its four support
    bytes; counts (rows, MAX_STEPS) int64, each row's numbers of chunks of 3, 2 and 1 steps, whose steps
    follow each other in that order from row_steps[row] (int64, one more entry at the end)."""
    v = np.ascontiguousarray(integers, np.uint8)
    n = len(v)
    groups = np.zeros(n * 2 * GROUPS, np.uint8)
    words = np.zeros(n * 2 * GROUPS, np.uint32)
    counts = np.zeros((n, MAX_STEPS), np.int64)
    row_steps = np.zeros(n + 1, np.int64)
    _pack_rows(v, groups, words, counts, row_steps)
    steps = int(row_steps[-1])
    return groups[:steps].copy(), words[:steps].view(np.int32).copy(), counts, row_steps


@_compiled_if_numba
def _pack_rows(v, groups, words, counts, row_steps):  # pragma: no cover - compiled
    """Each row's steps first-fit in decreasing order of weight into chunks of at most MAX_STEPS steps and
    CAPACITY per half (see the module), written out by chunk size, largest first."""
    item_group = np.empty(2 * GROUPS, np.int64)
    item_bytes = np.empty((2 * GROUPS, 4), np.int64)
    key = np.empty(2 * GROUPS, np.int64)
    item_bin = np.empty(2 * GROUPS, np.int64)
    bin_lo = np.empty(2 * GROUPS, np.int64)
    bin_hi = np.empty(2 * GROUPS, np.int64)
    bin_steps = np.empty(2 * GROUPS, np.int64)
    step = 0
    for r in range(v.shape[0]):
        items = 0
        for g in range(GROUPS):
            b0, b1, b2, b3 = (np.int64(v[r, 4 * g]), np.int64(v[r, 4 * g + 1]), np.int64(v[r, 4 * g + 2]),
                              np.int64(v[r, 4 * g + 3]))
            if b0 + b1 + b2 + b3 == 0:
                continue
            if b0 + b1 > CAPACITY or b2 + b3 > CAPACITY:      # two steps of half the bytes each
                h0, h1, h2, h3 = b0 // 2, b1 // 2, b2 // 2, b3 // 2
                item_group[items] = g
                item_bytes[items, 0], item_bytes[items, 1] = h0, h1
                item_bytes[items, 2], item_bytes[items, 3] = h2, h3
                items += 1
                b0, b1, b2, b3 = b0 - h0, b1 - h1, b2 - h2, b3 - h3
            item_group[items] = g
            item_bytes[items, 0], item_bytes[items, 1] = b0, b1
            item_bytes[items, 2], item_bytes[items, 3] = b2, b3
            items += 1
        for i in range(items):
            key[i] = -max(item_bytes[i, 0] + item_bytes[i, 1], item_bytes[i, 2] + item_bytes[i, 3])
        order = np.argsort(key[:items], kind='mergesort')
        bins = 0
        for i in order:
            lo, hi = item_bytes[i, 0] + item_bytes[i, 1], item_bytes[i, 2] + item_bytes[i, 3]
            b = 0
            while b < bins and (bin_steps[b] == MAX_STEPS or bin_lo[b] + lo > CAPACITY
                                or bin_hi[b] + hi > CAPACITY):
                b += 1
            if b == bins:
                bin_lo[b], bin_hi[b], bin_steps[b] = 0, 0, 0
                bins += 1
            bin_lo[b] += lo
            bin_hi[b] += hi
            bin_steps[b] += 1
            item_bin[i] = b
        row_steps[r] = step
        for size in range(MAX_STEPS, 0, -1):
            for b in range(bins):
                if bin_steps[b] != size:
                    continue
                counts[r, MAX_STEPS - size] += 1
                for i in order:
                    if item_bin[i] == b:
                        groups[step] = item_group[i]
                        words[step] = np.uint32(item_bytes[i, 0] | (item_bytes[i, 1] << 8)
                                                | (item_bytes[i, 2] << 16) | (item_bytes[i, 3] << 24))
                        step += 1
    row_steps[v.shape[0]] = step


def chunk_product(builder, acc, words, frames):
    """acc + VPMADDWD(VPMADDUBSW(words[0], frames[0]) + ..., ones) in llvmlite IR: one chunk's steps
    (`words`: the support bytes broadcast, unsigned; `frames`: the frame's bytes q - 128, signed; both 8
    x int32) added in int16, then into the 8 int32 lanes of `acc`. The x86 intrinsics, because LLVM
    forms no saturating multiply-add from portable IR (`test_match_avx2.py` compiles it for each CPU)."""
    from llvmlite import ir
    from numba.core import cgutils
    i8, i16, i32 = ir.IntType(8), ir.IntType(16), ir.IntType(32)
    vb, vh = ir.VectorType(i8, 4 * LANES), ir.VectorType(i16, 2 * LANES)
    ubsw = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vh, [vb, vb]), 'llvm.x86.avx2.pmadd.ub.sw')
    wd = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VectorType(i32, LANES), [vh, vh]),
                                        'llvm.x86.avx2.pmadd.wd')
    narrow = None
    for u, q in zip(words, frames):
        p = builder.call(ubsw, [builder.bitcast(u, vb), builder.bitcast(q, vb)])
        narrow = p if narrow is None else builder.add(narrow, p)          # wrapping int16 adds: exact, in range
    return builder.add(acc, builder.call(wd, [narrow, ir.Constant(vh, [1] * (2 * LANES))]))


if AVAILABLE:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    _I8, _I32, _I64, _F32 = ir.IntType(8), ir.IntType(32), ir.IntType(64), ir.FloatType()
    _VI, _VF = ir.VectorType(_I32, LANES), ir.VectorType(_F32, LANES)
    _V4F = ir.VectorType(_F32, 4)

    def _pass_kernel(registers: int):
        """`registers` x 8 frame descriptors against the support row at one kernel position, as a numba
        intrinsic: step(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
        support_inverse, rowbest, colbest, register0, position, row_offset) updates
        rowbest[row_offset + 8 z + l] (the row's image) and colbest[position]."""

        @intrinsic
        def step(typingctx, query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                 support_inverse, rowbest, colbest, register0, position, row_offset):
            sig = types.void(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                             support_inverse, rowbest, colbest, register0, position, row_offset)

            def codegen(context, builder, signature, args):
                arrays = [context.make_array(t)(context, builder, v) for t, v in zip(signature.args[:10], args[:10])]
                z0, t, row0 = (context.cast(builder, v, ty, types.int64)
                               for v, ty in zip(args[10:], signature.args[10:]))
                kinds = (_I32, _F32, _I8, _I32, _I64, _I64, _I32, _F32, _F32, _F32)
                q_ptr, qi_ptr, g_ptr, w_ptr, cc_ptr, rs_ptr, corr_ptr, si_ptr, rb_ptr, cb_ptr = (
                    builder.bitcast(a.data, k.as_pointer()) for a, k in zip(arrays, kinds))

                code = compiled.VectorCode(builder, LANES)
                at, vector, splat = code.at, code.vector, code.splat

                module = builder.module
                maxps = cgutils.get_or_insert_function(module, ir.FunctionType(_VF, [_VF] * 2),
                                                       'llvm.x86.avx.max.ps.256')
                maxps4 = cgutils.get_or_insert_function(module, ir.FunctionType(_V4F, [_V4F] * 2),
                                                        'llvm.x86.sse.max.ps')
                one = ir.Constant(_I64, 1)

                def vmax(a, b):
                    """VMAXPS: no NaN here, so maxnum's value in one instruction (a select would let LLVM
                    store rowbest with VMASKMOVPS, which Zen 3 runs slowly)."""
                    return builder.call(maxps, [a, b])

                def hmax(v):
                    """The largest lane, in a tree of three VMAXPS (LLVM's reduction is a chain of seven
                    scalar maxima with NaN checks)."""
                    def lanes(x, order):
                        return builder.shuffle_vector(x, x, ir.Constant(ir.VectorType(_I32, 4), order))
                    m = builder.call(maxps4, [lanes(v, [0, 1, 2, 3]), lanes(v, [4, 5, 6, 7])])
                    m = builder.call(maxps4, [m, lanes(m, [2, 3, 0, 1])])
                    m = builder.call(maxps4, [m, lanes(m, [1, 0, 3, 2])])
                    return builder.extract_element(m, ir.Constant(_I32, 0))

                q_base = at(q_ptr, (REGISTER_STRIDE * LANES, z0))
                start = splat(builder.load(at(corr_ptr, (1, t))), _VI)        # 128 sum(v)
                wide = [cgutils.alloca_once_value(builder, start) for _ in range(registers)]
                next_step = cgutils.alloca_once_value(builder, builder.load(at(rs_ptr, (1, t))))
                for slot, size in enumerate(range(MAX_STEPS, 0, -1)):
                    count = builder.load(at(cc_ptr, (MAX_STEPS, t), (slot, one)))
                    with cgutils.for_range(builder, count):
                        j = builder.load(next_step)
                        words = [splat(builder.load(at(w_ptr, (1, j), (k, one))), _VI) for k in range(size)]
                        g = [builder.zext(builder.load(at(g_ptr, (1, j), (k, one))), _I64) for k in range(size)]
                        for z, acc in enumerate(wide):
                            frames = [vector(at(q_base, (REGISTER_STRIDE * LANES * z, one), (LANES, g[k])), _VI)
                                      for k in range(size)]
                            builder.store(chunk_product(builder, builder.load(acc), words, frames), acc)
                        builder.store(builder.add(j, ir.Constant(_I64, size)), next_step)
                support_inv = splat(builder.load(at(si_ptr, (1, t))), _VF)
                column = None
                for z in range(registers):
                    value = builder.sitofp(builder.load(wide[z]), _VF)
                    q_inv = vector(at(qi_ptr, (LANES, z0), (LANES * z, one)), _VF)
                    cz = builder.fmul(value, q_inv)
                    column = cz if column is None else vmax(column, cz)
                    rb = at(rb_ptr, (1, row0), (LANES, z0), (LANES * z, one))
                    builder.store(vmax(vector(rb, _VF), builder.fmul(value, support_inv)),
                                  builder.bitcast(rb, _VF.as_pointer()), align=4)
                cb = at(cb_ptr, (1, t))
                best = hmax(column)
                old = builder.load(cb)
                builder.store(builder.select(builder.fcmp_ordered('>', best, old), best, old), cb)
                return context.get_dummy_value()

            return sig, codegen

        return step


    (_step1, _step2, _step3, _step4, _step5, _step6, _step7, _step8, _step9, _step10, _step11,
     _step12) = (_pass_kernel(r) for r in range(1, 13))

    @compiled._compiled
    def _support_pass(r, query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                      support_inverse, row_image, rowbest, colbest, z0):  # pragma: no cover - compiled
        """Registers z0 .. z0 + r of the query against every support row (r <= REGISTERS)."""
        lanes = rowbest.shape[1]
        flat_rows = rowbest.reshape(rowbest.size)
        for t in range(row_image.size):
            row0 = row_image[t] * lanes
            if r == 12:
                _step12(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                        support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 11:
                _step11(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                        support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 10:
                _step10(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                        support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 9:
                _step9(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 8:
                _step8(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 7:
                _step7(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 6:
                _step6(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 5:
                _step5(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 4:
                _step4(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 3:
                _step3(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            elif r == 2:
                _step2(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)
            else:
                _step1(query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                       support_inverse, flat_rows, colbest, z0, t, row0)

    @compiled._compiled
    def best_matches(query, query_inverse, groups, words, chunk_counts, row_steps, correction, support_inverse,
                     row_image, rowbest, colbest):  # pragma: no cover - compiled
        """rowbest[image, l] = max dot / |v| over the image's rows v, colbest[position] = max dot / |q| over
        the query rows q (both start at -inf). query: (registers, REGISTER_STRIDE, 8) int32 of signed bytes
        q - 128 (`pack_query`); the support rows' chunks in kernel order (`ChunkTiles`), correction: 128
        sum(v) per row; row_image: each row's non-empty image. Passes of equal size."""
        registers = query.shape[0]
        passes = (registers + REGISTERS - 1) // REGISTERS
        z0 = 0
        for p in range(passes):
            r = registers // passes + (1 if p < registers % passes else 0)
            _support_pass(r, query, query_inverse, groups, words, chunk_counts, row_steps, correction,
                          support_inverse, row_image, rowbest, colbest, z0)
            z0 += r
