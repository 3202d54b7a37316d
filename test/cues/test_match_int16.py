"""The exact 16-bit-pair SIFT product (AVX2, AVX-VNNI, NEON): integer products and maxima equal to an int64
NumPy reference bit for bit, and to the float64 cosines within float32 round-off; the code LLVM makes of
its multiply-add on each CPU family; which kernel each stage reports; the forced fallbacks."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from test_match_vnni import reference_best, sift_like, sift_sets  # the SIFT-like rows and float64 reference

from place_recognition.cues import compiled, kernel_paths, match
from place_recognition.cues import match_avx2 as avx2
from place_recognition.cues import match_int16 as int16
from place_recognition.cues import match_vnni as vnni
from place_recognition.cues.match import DescriptorBank


def need_int16() -> None:
    if not int16.AVAILABLE:
        reason = ('numba missing or PLACE_RECOGNITION_JIT=0' if not compiled.AVAILABLE
                  else 'this CPU has AVX-512 (it keeps the VNNI kernel or the float32 product)'
                  if compiled.host_has('avx512f') else 'no AVX2 or NEON here, or PLACE_RECOGNITION_MATCH=float32')
        pytest.skip(f'the 16-bit-pair product is not built here ({reason})')


@pytest.fixture
def rng():
    return np.random.default_rng(2025)


def exact_reference(query: np.ndarray, sets: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The integer kernels' values from int64 NumPy products: float32(q.v) / |v| maximised per image then
    / |q|, and float32(q.v) / |q| maximised over the query then / |v| (float32 throughout)."""
    q = vnni.integer_descriptors(query)
    nonempty = [s for s in sets if len(s)]
    v = vnni.integer_descriptors(np.concatenate(nonempty))
    dots = (q.astype(np.int64) @ v.astype(np.int64).T).astype(np.float32)
    qi, vi = vnni._inverse_norms(q), vnni._inverse_norms(v)
    bounds = np.cumsum([0] + [len(s) for s in nonempty])
    best_ab = np.stack([(dots[:, a:b] * vi[a:b]).max(axis=1) for a, b in zip(bounds[:-1], bounds[1:])], axis=1)
    return (best_ab * qi[:, None]).astype(np.float32), (dots * qi[:, None]).max(axis=0) * vi


@pytest.mark.parametrize('n_query', [1, 7, 8, 9, 64, 96, 97, 130, 200])
def test_pairs_equal_the_int64_reference_bit_for_bit(rng, n_query):
    """Every register count per pass (1..12) and passes of equal size above 96 rows, images of any length:
    the same float32 values as the exact integer reference, and the float64 cosines within round-off."""
    need_int16()
    sets = sift_sets(rng, [1, 3, 4, 5, 0, 9, 2, 17, 0, 8, 33])
    bank = DescriptorBank.from_sets(sets)
    tiles = int16.PairTiles.from_bank(bank.descriptors, bank.offsets)
    assert tiles is not None
    query = sift_like(rng, n_query)
    best_ab, best_ba = tiles.best_matches(query)
    exact_ab, exact_ba = exact_reference(query, sets)
    np.testing.assert_array_equal(best_ab, exact_ab)
    np.testing.assert_array_equal(best_ba, exact_ba)
    ref_ab, ref_ba = reference_best(query, sets)
    np.testing.assert_allclose(best_ab, ref_ab, rtol=0, atol=3e-7)
    np.testing.assert_allclose(best_ba, ref_ba, rtol=0, atol=3e-7)


def test_pairs_hold_the_largest_sift_values(rng):
    """Entries of 255 (saturated rows) in every dimension: int16 products never saturate, int32 sums never
    overflow (128 * 255^2 < 2^31)."""
    need_int16()
    full = np.full((3, 128), 255.0, np.float32)
    full[1, ::2] = 0.0
    rows = full / np.linalg.norm(full, axis=1, keepdims=True)
    sets = [rows[:2], rows[2:]]
    bank = DescriptorBank.from_sets(sets)
    tiles = int16.PairTiles.from_bank(bank.descriptors, bank.offsets)
    best_ab, best_ba = tiles.best_matches(rows)
    exact_ab, exact_ba = exact_reference(rows, sets)
    np.testing.assert_array_equal(best_ab, exact_ab)
    np.testing.assert_array_equal(best_ba, exact_ba)
    assert best_ab[0, 0] == pytest.approx(1.0, abs=1e-6)


def test_pairs_handle_zero_rows_and_repeated_rows(rng):
    need_int16()
    sets = sift_sets(rng, [4, 6])
    sets[0][1] = 0.0
    sets[1][2] = sets[1][0]
    bank = DescriptorBank.from_sets(sets)
    tiles = int16.PairTiles.from_bank(bank.descriptors, bank.offsets)
    query = sift_like(rng, 11)
    query[3] = 0.0
    best_ab, best_ba = tiles.best_matches(query)
    ref_ab, ref_ba = reference_best(query, sets)
    np.testing.assert_allclose(best_ab, ref_ab, rtol=0, atol=3e-7)
    np.testing.assert_allclose(best_ba, ref_ba, rtol=0, atol=3e-7)
    assert best_ba[1] == 0.0 and np.all(best_ab[3] == 0.0)


def test_pairs_give_the_vnni_kernels_values(rng):
    """Where AVX-512 VNNI runs too, both integer kernels give the same values bit for bit."""
    need_int16()
    if not vnni.AVAILABLE:
        pytest.skip('no AVX-512 VNNI here: the 8-bit kernel cannot run beside the 16-bit one')
    sets = sift_sets(rng, [5, 12, 3, 40])
    bank = DescriptorBank.from_sets(sets)
    query = sift_like(rng, 50)
    a = int16.PairTiles.from_bank(bank.descriptors, bank.offsets).best_matches(query)
    b = vnni.MatchTiles.from_bank(bank.descriptors, bank.offsets).best_matches(query)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize('gamma', [0.5, 2.0])
def test_kernel_rows_with_and_without_pairs_agree(rng, gamma, monkeypatch):
    """MatchLayout.kernel_row with the 16-bit pairs (the AVX2 chunks switched off, as
    PLACE_RECOGNITION_MATCH=int16 does) against the float32 reference product."""
    need_int16()
    monkeypatch.setattr(avx2, 'AVAILABLE', False)
    sets = sift_sets(rng, [5, 0, 12, 3, 40, 1])
    layout = match.MatchLayout(DescriptorBank.from_sets(sets))
    assert isinstance(layout.tiles, int16.PairTiles)
    for n in (1, 33, 120):
        query = sift_like(rng, n)
        fast = layout.kernel_row(query, gamma)
        tiles, layout.tiles = layout.tiles, None
        slow = layout.kernel_row(query, gamma)
        layout.tiles = tiles
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-6)
        assert fast[1] == 0.0


def test_queries_that_are_not_sift_take_the_float32_product(rng, monkeypatch):
    need_int16()
    monkeypatch.setattr(avx2, 'AVAILABLE', False)
    sets = sift_sets(rng, [3, 7])
    layout = match.MatchLayout(DescriptorBank.from_sets(sets))
    other = np.abs(rng.normal(size=(6, 128))).astype(np.float32)
    other /= np.linalg.norm(other, axis=1, keepdims=True)
    assert layout.tiles.best_matches(other) is None
    row = layout.kernel_row(other, 1.0)
    for j, s in enumerate(sets):
        sim = np.exp(-1.0 * (2.0 - 2.0 * other.astype(np.float64) @ s.astype(np.float64).T))
        assert row[j] == pytest.approx(0.5 * (sim.max(axis=1).mean() + sim.max(axis=0).mean()), abs=1e-6)


# --------------------------------------------------------------------------- what LLVM makes of it
def compiled_pair_dot(triple: str, cpu: str, features: str = '') -> list[str]:
    """The instructions LLVM emits for one `pair_dot` (acc + a * b in int16 pairs) for a CPU of another
    family: compiled only, never run, so every family is checked on any machine."""
    llvm = pytest.importorskip('llvmlite.binding', reason='llvmlite (with numba) is not installed')
    from llvmlite import ir
    llvm.initialize_all_targets()
    llvm.initialize_all_asmprinters()
    lanes = ir.VectorType(ir.IntType(32), int16.LANES)
    module = ir.Module()
    function = ir.Function(module, ir.FunctionType(lanes, [lanes] * 3), 'pair_dot')
    builder = ir.IRBuilder(function.append_basic_block())
    builder.ret(int16.pair_dot(builder, *function.args))
    parsed = llvm.parse_assembly(str(module))
    parsed.triple = triple
    try:
        target = llvm.Target.from_triple(triple)
    except RuntimeError as error:
        pytest.skip(f'this llvmlite has no {triple} target: {error}')
    asm = target.create_target_machine(cpu=cpu, features=features, opt=3).emit_assembly(parsed)
    return [line.split()[0] if not line.strip().startswith('{') else line.split()[1]
            for line in asm.splitlines() if line.startswith('\t') and not line.strip().startswith('.')]


@pytest.mark.parametrize('triple, cpu, expected', [
    ('x86_64-unknown-linux-gnu', 'znver3', {'vpmaddwd', 'vpaddd'}),         # AVX2 (this machine's family)
    ('x86_64-unknown-linux-gnu', 'haswell', {'vpmaddwd', 'vpaddd'}),        # AVX2, Intel before Ice Lake
    ('x86_64-unknown-linux-gnu', 'alderlake', {'vpdpwssd'}),                # AVX-VNNI: one fused instruction
    ('aarch64-unknown-linux-gnu', 'cortex-a76', {'smull', 'smull2', 'addp'}),   # NEON
])
def test_llvm_makes_a_16_bit_multiply_add_on_each_family(triple, cpu, expected):
    instructions = compiled_pair_dot(triple, cpu)
    assert expected <= set(instructions), instructions
    assert not {'vpmulld', 'vpmaddubsw', 'mul'} & set(instructions), instructions    # no 32-bit multiply, no saturation


# --------------------------------------------------------------------------- the path that ran
def test_kernel_paths_name_the_cpu_and_each_stage(rng):
    from place_recognition.cues.chi2 import Chi2CountLayout, HistogramBank
    from place_recognition.cues.crfh import CRFH
    sets = sift_sets(rng, [3, 5])
    sift_layout = match.MatchLayout(DescriptorBank.from_sets(sets))
    paths = kernel_paths.kernel_paths({'sift': (None, sift_layout)})
    assert paths['numba'] == compiled.AVAILABLE
    assert set(paths['features']) <= set(kernel_paths.SIMD_FEATURES)
    expected = ('int8 product, AVX-512 VNNI' if vnni.AVAILABLE else 'int8 product in 16-bit chunks' if avx2.AVAILABLE
                else 'int16-pair product' if int16.AVAILABLE else 'float32 product')
    assert paths['stages']['sift_classify'].startswith(expected)
    if compiled.AVAILABLE:
        assert paths['cpu'] and ('avx2' in paths['features']) == compiled.host_has('avx2')
        bank = HistogramBank.from_histograms([(np.array([1, 5]), np.array([0.5, 0.5]))])
        crfh = kernel_paths.kernel_paths({'crfh': (CRFH(), Chi2CountLayout(bank))})['stages']
        assert crfh['crfh_extract'] == 'compiled pass (numba)'
        assert crfh['crfh_classify'] == ('count rows, AVX-512 reciprocal estimate' if compiled.AVX512 else
                                         'count rows, AVX2 reciprocal estimate' if compiled.AVX2 else
                                         'count rows, float32 division (portable)')
    assert 'sift_classify: ' in kernel_paths.describe(paths)


FALLBACK = """
import numpy as np
from place_recognition.cues import kernel_paths, match
from place_recognition.cues.chi2 import HistogramBank
from place_recognition.cues.crfh import CRFH
from place_recognition.cues.cue import CRFHCue
from place_recognition.cues.sift import l2_normalise
rng = np.random.default_rng(3)
raw = np.minimum(np.rint(rng.gamma(0.5, 40.0, size=(30, 128))), 255).astype(np.float32)
sift = l2_normalise(raw)
layout = match.MatchLayout(match.DescriptorBank.from_sets([sift[:10], sift[10:25]]))
bank = HistogramBank.from_histograms([(np.array([1, 5, 9]), np.array([1, 2, 1]) / 4.0),
                                      (np.array([5, 9]), np.array([3, 1]) / 4.0)])
crfh_layout = CRFHCue.support_layout(bank)
paths = kernel_paths.kernel_paths({'crfh': (CRFH(), crfh_layout), 'sift': (None, layout)})
print(paths['stages']['crfh_extract'] + '|' + paths['stages']['crfh_classify'] + '|' + paths['stages']['sift_classify'])
print(' '.join(repr(float(x)) for x in layout.kernel_row(sift[25:], 1.5)))
print(' '.join(repr(float(x)) for x in crfh_layout.kernel_row((np.array([1, 9]), np.array([0.5, 0.5])), 2.0)))
"""


def run_with(**env) -> list[str]:
    out = subprocess.run([sys.executable, '-c', FALLBACK], env={**os.environ, **env}, capture_output=True,
                         text=True, check=True)
    return out.stdout.splitlines()


def test_forced_fallbacks_run_the_reference_kernels_and_agree():
    """PLACE_RECOGNITION_MATCH=float32 and PLACE_RECOGNITION_CRFH_ROWS=exact (the golden test's reference
    kernels) and PLACE_RECOGNITION_JIT=0 (no numba at all): each reports its path and gives this CPU's
    kernel values within float32 round-off."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith('PLACE_RECOGNITION_')}
    default = run_with(**clean)
    reference = run_with(**clean, PLACE_RECOGNITION_MATCH='float32', PLACE_RECOGNITION_CRFH_ROWS='exact')
    numpy_only = run_with(**clean, PLACE_RECOGNITION_JIT='0')
    extract, crfh_rows, sift = reference[0].split('|')
    assert sift == 'float32 product (BLAS)'
    assert crfh_rows == ('count rows, float32 division (portable)' if compiled.AVAILABLE else 'float32 layout (NumPy)')
    assert numpy_only[0].split('|') == ['filter2D passes (OpenCV)', 'float32 layout (NumPy)', 'float32 product (BLAS)']
    for run in (reference, numpy_only):
        for line in (1, 2):
            np.testing.assert_allclose([float(x) for x in run[line].split()],
                                       [float(x) for x in default[line].split()], rtol=0, atol=2e-6)
