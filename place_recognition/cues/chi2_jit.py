"""Compiled inner loops (numba), with NumPy / OpenCV as the fallback: the chi-square kernel row and the
CRFH pass from image to bin keys.

Chi-square row: NumPy needs one pass over memory per operation: a chi-square kernel row costs a lookup,
a gather, an add, a reciprocal and a sum over about 1.5 million (bin, support vector) entries per frame
with a large model. Fused into one loop, the same arithmetic (IEEE division in the layout's dtype; only
the order of the float sums differs, within round-off) takes about half the time (`chi2_common_row`,
training's float64 layout). A frame's classification row (`chi2_count_row`, `chi2_count_kernel_row`)
reads 8-bit pixel counts instead of float32 reciprocals, finds bins through a hash table, and where
the CPU has AVX-512 takes 16 rows per pass with a reciprocal estimate and one Newton step.

CRFH: illumination, the two Gaussian passes per scale, the six derivatives, the binning and the keys in
one pass, with the reference's float64 operations in the reference's order, so the keys equal the exact
(oracle) path's bit for bit, at under half the cost of the OpenCV filter2D passes.

numba is optional: without it (or with `PLACE_RECOGNITION_JIT=0`) `kernels.py` uses its NumPy
formulation and `cues/crfh.py` its filter2D passes, which give the same values. Compiled code is cached
on disk (numba's cache, beside the module or in the user's cache folder), so a new process loads it
instead of compiling.

The match kernel's compiled product (8-bit integers, AVX-512 VNNI) is in `vnni.py`."""
from __future__ import annotations

import numpy as np

from place_recognition.cues.compiled import AVAILABLE, AVX2, AVX512, _compiled

# Rows of a chi-square block summed in the layout's dtype before they are added to the float64 row
# (float32 sums of at most this many terms, as in the NumPy path's chunks); a multiple of 4.
FOLD_ROWS = 128


# Rows of an 8-bit count block taken per pass over the columns (AVX-512 `chi2_count_row_avx512`), the next
# group's lines prefetched meanwhile: after SIFT work, 16 ran faster than 8, 24 or 32 (and than prefetching
# two groups ahead). FOLD_ROWS is a multiple.
COUNT_GROUP = 16


# Columns of a count block come in whole cache lines (64 one-byte counts); the padding columns are zero.
COUNT_LINE = 64


# Query values x below 1 / COUNT_HUGE add less than that to any term (x y / (x + y) <= x): the count rows
# skip them (u = 1/x above COUNT_HUGE, or infinite for x = 0), so every term stays finite.
COUNT_HUGE = 1e30


# Sparse ranges of a count row prefetched ahead of the one being summed, and query keys whose hash-table
# record is prefetched ahead of the one being looked up (each is a cache miss once SIFT work has run).
PREFETCH_AHEAD = 8


LOOKUP_AHEAD = 24


if AVAILABLE:
    @_compiled
    def chi2_common_row(layout_keys, slot, dense, sparse_offsets, sparse_owners, sparse_recip,
                        keys, u, one, out):  # pragma: no cover - compiled
        """out[j] += sum over bins held by the query and by laid-out histogram j of 1 / (u + 1/y).

        keys: the query's bin keys (ascending, as histograms hold them: the lookup walks forward);
        u = 1/x in the layout's dtype (inf for x = 0); `one` is 1 in that dtype, so every term is
        computed in it. Sparse entries (1/y) go to the float64 row directly; dense rows (1/y, inf
        where y = 0) are summed in the layout's dtype over at most FOLD_ROWS rows, then added to it.
        """
        n = dense.shape[1]
        n_keys = layout_keys.size
        dense_rows = np.empty(keys.size, np.int64)
        dense_u = np.empty(keys.size, u.dtype)
        n_dense = 0
        p = 0
        for i in range(keys.size):
            # Both key lists ascend: gallop forward from the last position, then bisect (cache-friendly
            # where a binary search over all the layout's keys would miss the cache at every probe).
            key = keys[i]
            if i > 0 and key < keys[i - 1]:
                p = 0                   # not ascending (never from CRFH): search from the start again
            step = 1
            while p + step < n_keys and layout_keys[p + step] <= key:
                step *= 2
            lo, hi = p, min(p + step, n_keys)
            while lo < hi:
                mid = (lo + hi) // 2
                if layout_keys[mid] < key:
                    lo = mid + 1
                else:
                    hi = mid
            p = lo
            if p >= n_keys:
                break
            if layout_keys[p] != key:
                continue
            s = slot[p]
            if s >= 0:
                dense_rows[n_dense] = s
                dense_u[n_dense] = u[i]
                n_dense += 1
            else:
                r = -1 - s
                ui = u[i]
                for t in range(sparse_offsets[r], sparse_offsets[r + 1]):
                    out[sparse_owners[t]] += one / (ui + sparse_recip[t])
        # Four rows at a time: the rows a query holds are scattered over the block, so a single stream
        # waits on memory at every row start; four streams keep more loads in flight (15-25 % faster
        # per frame once extraction has evicted the block from the cache) and a quarter of the
        # accumulator traffic.
        acc = np.zeros(n, u.dtype)
        i = 0
        while i < n_dense:
            if i + 4 <= n_dense:
                r0, r1, r2, r3 = (dense[dense_rows[i]], dense[dense_rows[i + 1]], dense[dense_rows[i + 2]],
                                  dense[dense_rows[i + 3]])
                u0, u1, u2, u3 = dense_u[i], dense_u[i + 1], dense_u[i + 2], dense_u[i + 3]
                for j in range(n):
                    acc[j] += ((one / (u0 + r0[j]) + one / (u1 + r1[j]))
                               + (one / (u2 + r2[j]) + one / (u3 + r3[j])))
                i += 4
            else:
                row, ui = dense[dense_rows[i]], dense_u[i]
                for j in range(n):
                    acc[j] += one / (ui + row[j])
                i += 1
            if i % FOLD_ROWS == 0 or i == n_dense:
                for j in range(n):
                    out[j] += acc[j]
                    acc[j] = 0.0

    def warm_up(dtype) -> None:
        """Compile (or load from numba's cache) the loop for the argument types a layout passes."""
        dtype = np.dtype(dtype)
        i64 = np.zeros(1, np.int64)
        chi2_common_row(i64, i64, np.ones((1, 2), dtype), np.array([0, 1], np.int64), np.zeros(1, np.intp),
                        np.ones(1, dtype), i64, np.ones(1, dtype), dtype.type(1.0), np.zeros(2, np.float64))


if AVAILABLE:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def prefetch(typingctx, array, index):
        """Hint the cache to load array[index] (llvm.prefetch: read, keep in all levels); never faults."""
        sig = types.void(array, index)

        def codegen(context, builder, signature, args):
            data = context.make_array(signature.args[0])(context, builder, args[0]).data
            i = context.cast(builder, args[1], signature.args[1], types.int64)
            address = builder.bitcast(builder.gep(data, [i]), ir.IntType(8).as_pointer())
            hint = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), [address.type] + [ir.IntType(32)] * 3),
                'llvm.prefetch.p0i8')
            builder.call(hint, [address] + [ir.Constant(ir.IntType(32), v) for v in (0, 3, 1)])
            return context.get_dummy_value()

        return sig, codegen

    _HASH_MULTIPLIER = np.uint64(0x9E3779B97F4A7C15)      # Fibonacci hashing: 2^64 / golden ratio

    @_compiled
    def _hash_shape(slots):  # pragma: no cover - compiled
        """(mask, shift) of a table of `slots` = 2^bits slots."""
        bits = 0
        while (1 << bits) < slots:
            bits += 1
        return slots - 1, np.uint64(64 - bits)

    @_compiled
    def _slot(key, shift):  # pragma: no cover - compiled
        """A key's first slot: the top bits of key * 2^64 / golden ratio (Fibonacci hashing)."""
        return np.int64((np.uint64(key) * _HASH_MULTIPLIER) >> shift)

    @_compiled
    def key_table(keys, dense_row, sparse_offsets, table):  # pragma: no cover - compiled
        """Fills `table` ((2^bits, 4), int32 or int64) with a count layout's bins as an open-addressing
        table (linear probing): one record per slot, (key, dense row or -1, start, end of its sparse
        range), end = -1 where the slot is empty, so a lookup reads one record (one cache line) instead
        of four arrays. The caller sizes it (at most 80 % full) and picks int32 where every value fits."""
        mask, shift = _hash_shape(table.shape[0])
        table[:, :] = 0
        table[:, 3] = -1
        for p in range(keys.size):
            h = _slot(keys[p], shift)
            while table[h, 3] >= 0:
                h = (h + 1) & mask
            table[h, 0] = keys[p]
            table[h, 1] = dense_row[p]
            table[h, 2] = sparse_offsets[p]
            table[h, 3] = sparse_offsets[p + 1]

    @_compiled
    def _count_lookup(table, keys, u, rows, us, starts, ends, sparse_us, zero_row):  # pragma: no cover - compiled
        """The query's bins in an 8-bit count layout, found in its hash table (`key_table`: no
        data-dependent search; the record LOOKUP_AHEAD keys on is prefetched). The dense rows the query
        holds and its u = 1/x there go to rows / us, padded with the zero row (u = 1) to a multiple of
        COUNT_GROUP, and the group after it filled with it too (the dense loop prefetches one group
        ahead); the sparse ranges and their u to starts / ends / sparse_us. Returns (padded rows, ranges)."""
        mask, shift = _hash_shape(table.shape[0])
        m = 0
        n_sparse = 0
        for i in range(keys.size):
            if i + LOOKUP_AHEAD < keys.size:         # the record of a key further on: misses overlap
                prefetch(table, _slot(keys[i + LOOKUP_AHEAD], shift) * table.shape[1])
            ui = u[i]
            if not ui <= COUNT_HUGE:            # x = 0 (u = inf) adds nothing; so does a denormal x
                continue
            key = keys[i]
            h = _slot(key, shift)
            while table[h, 3] >= 0 and table[h, 0] != key:
                h = (h + 1) & mask
            end = table[h, 3]
            if end < 0:
                continue
            if table[h, 1] >= 0:
                rows[m] = table[h, 1]
                us[m] = ui
                m += 1
            if end > table[h, 2]:
                starts[n_sparse] = table[h, 2]
                ends[n_sparse] = end
                sparse_us[n_sparse] = ui
                n_sparse += 1
        while m % COUNT_GROUP:
            rows[m] = zero_row
            us[m] = 1.0
            m += 1
        for k in range(m, min(m + COUNT_GROUP, rows.size)):
            rows[k] = zero_row
            us[k] = 1.0
        return m, n_sparse

    @_compiled
    def _sparse_terms(out, sparse_owners, sparse_recip, starts, ends, sparse_us,
                      n_sparse):  # pragma: no cover - compiled
        """out[owner] += 1 / (u + 1/y) over the query's sparse ranges, prefetching the range PREFETCH_AHEAD
        places on: each range starts at a cache miss, and this keeps several in flight."""
        for k in range(n_sparse):
            if k + PREFETCH_AHEAD < n_sparse:
                prefetch(sparse_owners, starts[k + PREFETCH_AHEAD])
                prefetch(sparse_recip, starts[k + PREFETCH_AHEAD])
            ui = sparse_us[k]
            for t in range(starts[k], ends[k]):
                out[sparse_owners[t]] += np.float32(1.0) / (ui + sparse_recip[t])

    @_compiled
    def chi2_count_row(table, sparse_owners, sparse_recip, block, totals, keys, u,
                       out):  # pragma: no cover - compiled
        """out[j] += sum over bins held by the query and by histogram j of x y / (x + y). With y = b / N_j
        (the block's 8-bit count b, the histogram's total N_j in `totals`) and u = 1/x (float32, inf
        where x = 0) the term is b / (b u + N_j): a float32 division per term, four rows at a time."""
        rows = np.empty(keys.size + 2 * COUNT_GROUP, np.int64)
        us = np.empty(keys.size + 2 * COUNT_GROUP, np.float32)
        starts, ends, sparse_us = (np.empty(keys.size, np.int64), np.empty(keys.size, np.int64),
                                   np.empty(keys.size, np.float32))
        m, n_sparse = _count_lookup(table, keys, u, rows, us, starts, ends, sparse_us, block.shape[0] - 1)
        _sparse_terms(out, sparse_owners, sparse_recip, starts, ends, sparse_us, n_sparse)
        n = out.size
        acc = np.zeros(block.shape[1], np.float32)
        for i in range(0, m, 4):
            r0, r1, r2, r3 = block[rows[i]], block[rows[i + 1]], block[rows[i + 2]], block[rows[i + 3]]
            u0, u1, u2, u3 = us[i], us[i + 1], us[i + 2], us[i + 3]
            for j in range(n):
                c = totals[j]
                b0, b1, b2, b3 = np.float32(r0[j]), np.float32(r1[j]), np.float32(r2[j]), np.float32(r3[j])
                acc[j] += ((b0 / (b0 * u0 + c) + b1 / (b1 * u1 + c)) + (b2 / (b2 * u2 + c) + b3 / (b3 * u3 + c)))
            if (i + 4) % FOLD_ROWS == 0 or i + 4 == m:
                for j in range(n):
                    out[j] += acc[j]
                    acc[j] = 0.0

    @_compiled
    def _count_reciprocals(values, divisor, u):  # pragma: no cover - compiled
        """u = 1/x in float32 (inf where x = 0) and the query's L1 mass, x = values / divisor (float64:
        a CRFH histogram's counts / n_pixels, as its `.values` computes them, or values / 1)."""
        mass = 0.0
        for i in range(values.size):
            x = values[i] / divisor
            mass += x
            u[i] = np.float32(1.0 / x) if x > 0 else np.float32(np.inf)
        return mass

    @_compiled
    def _count_to_kernel(out, mass, masses, gamma):  # pragma: no cover - compiled
        """Common terms -> exp(-gamma chi2), chi2 = |x|_1 + |y_j|_1 - 4 common_j (>= 0), in place."""
        for j in range(out.size):
            d = (mass + masses[j]) - 4.0 * out[j]
            out[j] = np.exp(-gamma * max(d, 0.0))

    @_compiled
    def chi2_count_kernel_row(table, sparse_owners, sparse_recip, block, totals, masses, keys, values, divisor,
                              gamma, out):  # pragma: no cover - compiled
        """The kernel row exp(-gamma chi2) of one query (values / divisor) against a count layout, in one
        call (a robot's frame: NumPy's per-call overhead would cost a fifth of the row)."""
        u = np.empty(values.size, np.float32)
        mass = _count_reciprocals(values, divisor, u)
        out[:] = 0.0
        chi2_count_row(table, sparse_owners, sparse_recip, block, totals, keys, u, out)
        _count_to_kernel(out, mass, masses, gamma)

    def warm_up_counts(row, kernel_row) -> None:
        """Compile (or load from numba's cache) a layout's chosen count loops for the arguments it passes
        most: packed banks (`row`) and a CRFH histogram, read-only keys and int64 counts (`kernel_row`).
        Other argument types (a pair of writable arrays, an int64 table) compile on first use. Without a
        writable cache each process compiles these two, about 2 s with AVX-512."""
        i64, f32 = np.zeros(1, np.int64), np.ones(1, np.float32)
        table = np.empty((2, 4), np.int32)
        key_table(i64, np.full(1, -1, np.int64), np.zeros(2, np.int64), table)
        args = (table, np.zeros(0, np.int32), np.zeros(0, np.float32), np.zeros((1, COUNT_LINE), np.uint8),
                np.ones(COUNT_LINE, np.float32), i64, f32, np.zeros(1, np.float64))
        row(*args)
        keys, counts = i64.copy(), np.ones(1, np.int64)
        keys.flags.writeable = counts.flags.writeable = False      # as `cues.crfh.Histogram` holds them
        kernel_row(*args[:5], np.ones(1), keys, counts, 1.0, 1.0, np.zeros(1, np.float64))


if AVAILABLE and AVX512:
    _I8, _I16, _I32, _I64, _F32 = ir.IntType(8), ir.IntType(16), ir.IntType(32), ir.IntType(64), ir.FloatType()
    _F64 = ir.DoubleType()
    _V16I, _V16F, _V16B = ir.VectorType(_I32, 16), ir.VectorType(_F32, 16), ir.VectorType(_I8, 16)

    @intrinsic
    def _count_group(typingctx, block, acc, totals, rows, us, first):
        """acc[j] += sum over rows[first:first + COUNT_GROUP] (with their u) of b / (b u + N_j), 64
        columns (a cache line of each row) per step while the next group's lines are prefetched (locality
        hint 2, to the L2 cache: a little faster after SIFT work than 3, to L1).

        1 / d comes from VRCP14PS (relative error below 2^-14) and one Newton step, r (2 - d r), taken
        into the sum as an FMA of b r0 and (2 - d r0): a few float32 ulps, where a division would cost
        several times more. d = b u + N_j >= 1 (u <= COUNT_HUGE, N_j >= 1): no infinity or NaN."""
        sig = types.void(block, acc, totals, rows, us, first)

        def codegen(context, builder, signature, args):
            blk, acc_a, tot_a, rows_a, us_a = (context.make_array(t)(context, builder, v)
                                               for t, v in zip(signature.args[:5], args[:5]))
            first_index = context.cast(builder, args[5], signature.args[5], types.int64)
            stride = builder.extract_value(blk.strides, 0)
            block_ptr = builder.bitcast(blk.data, _I8.as_pointer())
            acc_ptr, tot_ptr = (builder.bitcast(acc_a.data, _F32.as_pointer()),
                                builder.bitcast(tot_a.data, _F32.as_pointer()))
            rows_ptr, us_ptr = (builder.bitcast(rows_a.data, _I64.as_pointer()),
                                builder.bitcast(us_a.data, _F32.as_pointer()))

            def splat(value):
                v = builder.insert_element(ir.Constant(_V16F, None), value, ir.Constant(_I32, 0))
                return builder.shuffle_vector(v, ir.Constant(_V16F, None), ir.Constant(_V16I, [0] * 16))

            def vector_at(ptr, offset, kind, align):
                return builder.load(builder.bitcast(builder.gep(ptr, [offset]), kind.as_pointer()), align=align)

            module = builder.module
            rcp = cgutils.get_or_insert_function(module, ir.FunctionType(_V16F, [_V16F, _V16F, _I16]),
                                                 'llvm.x86.avx512.rcp14.ps.512')
            fma = cgutils.get_or_insert_function(module, ir.FunctionType(_V16F, [_V16F] * 3), 'llvm.fma.v16f32')
            prefetch_hint = cgutils.get_or_insert_function(
                module, ir.FunctionType(ir.VoidType(), [_I8.as_pointer(), _I32, _I32, _I32]), 'llvm.prefetch.p0i8')

            def row_start(i):
                return builder.gep(block_ptr, [builder.mul(builder.load(builder.gep(rows_ptr, [i])), stride)])

            starts, inverses, following = [], [], []
            for k in range(COUNT_GROUP):
                i = builder.add(first_index, ir.Constant(_I64, k))
                starts.append(row_start(i))
                inverses.append(splat(builder.load(builder.gep(us_ptr, [i]))))
                following.append(row_start(builder.add(i, ir.Constant(_I64, COUNT_GROUP))))
            two, zeros, all_lanes = (ir.Constant(_V16F, [2.0] * 16), ir.Constant(_V16F, [0.0] * 16),
                                     ir.Constant(_I16, -1))
            lines = builder.udiv(builder.extract_value(blk.shape, 1), ir.Constant(_I64, COUNT_LINE))
            with cgutils.for_range(builder, lines) as loop:
                line = builder.mul(loop.index, ir.Constant(_I64, COUNT_LINE))
                for k in range(COUNT_GROUP):
                    builder.call(prefetch_hint, [builder.gep(following[k], [line])]
                                 + [ir.Constant(_I32, v) for v in (0, 2, 1)])
                for quarter in range(COUNT_LINE // 16):
                    j = builder.add(line, ir.Constant(_I64, 16 * quarter))
                    total_n = vector_at(tot_ptr, j, _V16F, 4)
                    partial = [None] * 4        # four sums of four rows: short chains, small round-off
                    for k in range(COUNT_GROUP):
                        b = builder.uitofp(vector_at(starts[k], j, _V16B, 1), _V16F)
                        d = builder.call(fma, [b, inverses[k], total_n])
                        r = builder.call(rcp, [d, zeros, all_lanes])
                        newton = builder.call(fma, [builder.fneg(d), r, two])
                        q = k % 4
                        partial[q] = (builder.fmul(builder.fmul(b, r), newton) if partial[q] is None
                                      else builder.call(fma, [builder.fmul(b, r), newton, partial[q]]))
                    total = builder.fadd(builder.fadd(partial[0], partial[1]), builder.fadd(partial[2], partial[3]))
                    p = builder.bitcast(builder.gep(acc_ptr, [j]), _V16F.as_pointer())
                    builder.store(builder.fadd(builder.load(p, align=4), total), p, align=4)
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def _sparse_chunks(typingctx, out, owners, recip, start, chunks, u):
        """out[owners[t]] += 1 / (u + recip[t]) for t in start .. start + 16 chunks, 16 at a time: the
        reciprocal as in `_count_group`, then a gather and a scatter of the 16 float64 sums. The owners of
        one range are distinct histograms, so the scatter never writes one place twice. u + recip is
        finite and positive: u <= COUNT_HUGE and the layout keeps no infinite 1/y (`Chi2CountLayout`)."""
        sig = types.void(out, owners, recip, start, chunks, u)

        def codegen(context, builder, signature, args):
            out_a, owners_a, recip_a = (context.make_array(t)(context, builder, v)
                                        for t, v in zip(signature.args[:3], args[:3]))
            first, n_chunks = (context.cast(builder, v, t, types.int64) for v, t in zip(args[3:5], signature.args[3:5]))
            _V16D, _V16L = ir.VectorType(_F64, 16), ir.VectorType(_I64, 16)
            _V16P, _V16M = ir.VectorType(_F64.as_pointer(), 16), ir.VectorType(ir.IntType(1), 16)
            owners_ptr = builder.bitcast(owners_a.data, _I32.as_pointer())
            recip_ptr = builder.bitcast(recip_a.data, _F32.as_pointer())
            module = builder.module
            rcp = cgutils.get_or_insert_function(module, ir.FunctionType(_V16F, [_V16F, _V16F, _I16]),
                                                 'llvm.x86.avx512.rcp14.ps.512')
            fma = cgutils.get_or_insert_function(module, ir.FunctionType(_V16F, [_V16F] * 3), 'llvm.fma.v16f32')
            gather = cgutils.get_or_insert_function(module, ir.FunctionType(_V16D, [_V16P, _I32, _V16M, _V16D]),
                                                    'llvm.masked.gather.v16f64.v16p0')
            scatter = cgutils.get_or_insert_function(
                module, ir.FunctionType(ir.VoidType(), [_V16D, _V16P, _I32, _V16M]), 'llvm.masked.scatter.v16f64.v16p0')

            def splat(value, kind):
                v = builder.insert_element(ir.Constant(kind, None), value, ir.Constant(_I32, 0))
                return builder.shuffle_vector(v, ir.Constant(kind, None), ir.Constant(_V16I, [0] * 16))

            u16 = splat(args[5], _V16F)
            out_base = splat(builder.ptrtoint(out_a.data, _I64), _V16L)
            all_lanes, align = ir.Constant(_V16M, [1] * 16), ir.Constant(_I32, 8)
            with cgutils.for_range(builder, n_chunks) as loop:
                t = builder.add(first, builder.mul(loop.index, ir.Constant(_I64, 16)))
                owner = builder.load(builder.bitcast(builder.gep(owners_ptr, [t]), _V16I.as_pointer()), align=4)
                d = builder.fadd(u16, builder.load(builder.bitcast(builder.gep(recip_ptr, [t]), _V16F.as_pointer()),
                                                   align=4))
                r = builder.call(rcp, [d, ir.Constant(_V16F, [0.0] * 16), ir.Constant(_I16, -1)])
                r = builder.fmul(r, builder.call(fma, [builder.fneg(d), r, ir.Constant(_V16F, [2.0] * 16)]))
                offsets = builder.mul(builder.sext(owner, _V16L), ir.Constant(_V16L, [8] * 16))
                places = builder.inttoptr(builder.add(out_base, offsets), _V16P)
                sums = builder.call(gather, [places, align, all_lanes, ir.Constant(_V16D, [0.0] * 16)])
                builder.call(scatter, [builder.fadd(sums, builder.fpext(r, _V16D)), places, align, all_lanes])
            return context.get_dummy_value()

        return sig, codegen

    @_compiled
    def _sparse_terms_avx512(out, sparse_owners, sparse_recip, starts, ends, sparse_us,
                             n_sparse):  # pragma: no cover - compiled
        """`_sparse_terms` with whole runs of 16 entries by `_sparse_chunks`, the rest one by one."""
        for k in range(n_sparse):
            if k + PREFETCH_AHEAD < n_sparse:
                prefetch(sparse_owners, starts[k + PREFETCH_AHEAD])
                prefetch(sparse_recip, starts[k + PREFETCH_AHEAD])
            ui = sparse_us[k]
            chunks = (ends[k] - starts[k]) // 16
            if chunks > 0:
                _sparse_chunks(out, sparse_owners, sparse_recip, starts[k], chunks, ui)
            for t in range(starts[k] + 16 * chunks, ends[k]):
                out[sparse_owners[t]] += np.float32(1.0) / (ui + sparse_recip[t])

    @_compiled
    def chi2_count_row_avx512(table, sparse_owners, sparse_recip, block, totals, keys, u,
                              out):  # pragma: no cover - compiled
        """`chi2_count_row` with COUNT_GROUP rows per pass and the AVX-512 reciprocal (`_count_group`)."""
        rows = np.empty(keys.size + 2 * COUNT_GROUP, np.int64)
        us = np.empty(keys.size + 2 * COUNT_GROUP, np.float32)
        starts, ends, sparse_us = (np.empty(keys.size, np.int64), np.empty(keys.size, np.int64),
                                   np.empty(keys.size, np.float32))
        m, n_sparse = _count_lookup(table, keys, u, rows, us, starts, ends, sparse_us, block.shape[0] - 1)
        _sparse_terms_avx512(out, sparse_owners, sparse_recip, starts, ends, sparse_us, n_sparse)
        acc = np.zeros(block.shape[1], np.float32)
        for i in range(0, m, COUNT_GROUP):
            _count_group(block, acc, totals, rows, us, i)
            if (i + COUNT_GROUP) % FOLD_ROWS == 0 or i + COUNT_GROUP == m:
                for j in range(out.size):
                    out[j] += acc[j]
                    acc[j] = 0.0

    @_compiled
    def chi2_count_kernel_row_avx512(table, sparse_owners, sparse_recip, block, totals, masses, keys, values,
                                     divisor, gamma, out):  # pragma: no cover - compiled
        """`chi2_count_kernel_row` with the AVX-512 dense loop."""
        u = np.empty(values.size, np.float32)
        mass = _count_reciprocals(values, divisor, u)
        out[:] = 0.0
        chi2_count_row_avx512(table, sparse_owners, sparse_recip, block, totals, keys, u, out)
        _count_to_kernel(out, mass, masses, gamma)


if AVAILABLE and AVX2 and not AVX512:
    _I8, _I32, _I64, _F32 = ir.IntType(8), ir.IntType(32), ir.IntType(64), ir.FloatType()
    _V8I, _V8F, _V8B = ir.VectorType(_I32, 8), ir.VectorType(_F32, 8), ir.VectorType(_I8, 8)

    AVX2_ROWS = 8         # rows per pass in 256-bit vectors: their pointers, u and the next rows' pointers
                          # stay in registers (16 rows spill on AVX2's 16 vector registers)

    @intrinsic
    def _count_group_avx2(typingctx, block, acc, totals, rows, us, first):
        """`_count_group` in 256-bit vectors: acc[j] += sum over rows[first:first + AVX2_ROWS] of
        b / (b u + N_j), 64 columns (a cache line of each row) per step while the next AVX2_ROWS rows'
        lines are prefetched. 1 / d comes from VRCPPS (relative error below 1.5 2^-12) and one Newton step, r (2 - d r),
        taken into the sum as an FMA of b r0 and (2 - d r0): a few float32 ulps where VDIVPS, a quarter of
        the rate, would round exactly. d = b u + N_j >= 1: no infinity or NaN."""
        sig = types.void(block, acc, totals, rows, us, first)

        def codegen(context, builder, signature, args):
            blk, acc_a, tot_a, rows_a, us_a = (context.make_array(t)(context, builder, v)
                                               for t, v in zip(signature.args[:5], args[:5]))
            first_index = context.cast(builder, args[5], signature.args[5], types.int64)
            stride = builder.extract_value(blk.strides, 0)
            block_ptr = builder.bitcast(blk.data, _I8.as_pointer())
            acc_ptr = builder.bitcast(acc_a.data, _F32.as_pointer())
            tot_ptr = builder.bitcast(tot_a.data, _F32.as_pointer())
            rows_ptr = builder.bitcast(rows_a.data, _I64.as_pointer())
            us_ptr = builder.bitcast(us_a.data, _F32.as_pointer())

            def splat(value):
                v = builder.insert_element(ir.Constant(_V8F, None), value, ir.Constant(_I32, 0))
                return builder.shuffle_vector(v, ir.Constant(_V8F, None), ir.Constant(_V8I, [0] * 8))

            def vector_at(ptr, offset, kind, align):
                return builder.load(builder.bitcast(builder.gep(ptr, [offset]), kind.as_pointer()), align=align)

            module = builder.module
            rcp = cgutils.get_or_insert_function(module, ir.FunctionType(_V8F, [_V8F]), 'llvm.x86.avx.rcp.ps.256')
            fma = cgutils.get_or_insert_function(module, ir.FunctionType(_V8F, [_V8F] * 3), 'llvm.fma.v8f32')
            prefetch_hint = cgutils.get_or_insert_function(
                module, ir.FunctionType(ir.VoidType(), [_I8.as_pointer(), _I32, _I32, _I32]), 'llvm.prefetch.p0i8')

            def row_start(i):
                return builder.gep(block_ptr, [builder.mul(builder.load(builder.gep(rows_ptr, [i])), stride)])

            starts, inverses, following = [], [], []
            for k in range(AVX2_ROWS):
                i = builder.add(first_index, ir.Constant(_I64, k))
                starts.append(row_start(i))
                inverses.append(splat(builder.load(builder.gep(us_ptr, [i]))))
                following.append(row_start(builder.add(i, ir.Constant(_I64, AVX2_ROWS))))
            two = ir.Constant(_V8F, [2.0] * 8)
            lines = builder.udiv(builder.extract_value(blk.shape, 1), ir.Constant(_I64, COUNT_LINE))
            with cgutils.for_range(builder, lines) as loop:
                line = builder.mul(loop.index, ir.Constant(_I64, COUNT_LINE))
                for k in range(AVX2_ROWS):
                    builder.call(prefetch_hint, [builder.gep(following[k], [line])]
                                 + [ir.Constant(_I32, v) for v in (0, 2, 1)])
                for eighth in range(COUNT_LINE // 8):
                    j = builder.add(line, ir.Constant(_I64, 8 * eighth))
                    total_n = vector_at(tot_ptr, j, _V8F, 4)
                    partial = [None] * 4        # four sums of two rows: short chains, small round-off
                    for k in range(AVX2_ROWS):
                        b = builder.uitofp(vector_at(starts[k], j, _V8B, 1), _V8F)
                        d = builder.call(fma, [b, inverses[k], total_n])
                        r = builder.call(rcp, [d])
                        newton = builder.call(fma, [builder.fneg(d), r, two])
                        q = k % 4
                        partial[q] = (builder.fmul(builder.fmul(b, r), newton) if partial[q] is None
                                      else builder.call(fma, [builder.fmul(b, r), newton, partial[q]]))
                    total = builder.fadd(builder.fadd(partial[0], partial[1]), builder.fadd(partial[2], partial[3]))
                    p = builder.bitcast(builder.gep(acc_ptr, [j]), _V8F.as_pointer())
                    builder.store(builder.fadd(builder.load(p, align=4), total), p, align=4)
            return context.get_dummy_value()

        return sig, codegen

    @_compiled
    def chi2_count_row_avx2(table, sparse_owners, sparse_recip, block, totals, keys, u,
                            out):  # pragma: no cover - compiled
        """`chi2_count_row` with AVX2_ROWS rows per pass and the AVX2 reciprocal (`_count_group_avx2`)."""
        rows = np.empty(keys.size + 2 * COUNT_GROUP, np.int64)
        us = np.empty(keys.size + 2 * COUNT_GROUP, np.float32)
        starts, ends, sparse_us = (np.empty(keys.size, np.int64), np.empty(keys.size, np.int64),
                                   np.empty(keys.size, np.float32))
        m, n_sparse = _count_lookup(table, keys, u, rows, us, starts, ends, sparse_us, block.shape[0] - 1)
        _sparse_terms(out, sparse_owners, sparse_recip, starts, ends, sparse_us, n_sparse)
        acc = np.zeros(block.shape[1], np.float32)
        for i in range(0, m, AVX2_ROWS):          # m and FOLD_ROWS are multiples of COUNT_GROUP = 2 AVX2_ROWS
            _count_group_avx2(block, acc, totals, rows, us, i)
            if (i + AVX2_ROWS) % FOLD_ROWS == 0 or i + AVX2_ROWS == m:
                for j in range(out.size):
                    out[j] += acc[j]
                    acc[j] = 0.0

    @_compiled
    def chi2_count_kernel_row_avx2(table, sparse_owners, sparse_recip, block, totals, masses, keys, values,
                                   divisor, gamma, out):  # pragma: no cover - compiled
        """`chi2_count_kernel_row` with the AVX2 dense loop."""
        u = np.empty(values.size, np.float32)
        mass = _count_reciprocals(values, divisor, u)
        out[:] = 0.0
        chi2_count_row_avx2(table, sparse_owners, sparse_recip, block, totals, keys, u, out)
        _count_to_kernel(out, mass, masses, gamma)
