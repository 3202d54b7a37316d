"""The exact AVX2 SIFT product in 16-bit chunks (VPMADDUBSW + VPMADDWD): the packing keeps every promise the
arithmetic needs, every integer product and the kernel's outputs equal an int64 NumPy reference bit for bit
(random, adversarial and real descriptors), the code LLVM makes of it, which kernel each stage reports."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_match_int16 import exact_reference  # the int64 reference of the integer kernels' values
from test_match_vnni import sift_like, sift_sets

from place_recognition.cues import compiled, kernel_paths, match
from place_recognition.cues import match_avx2 as avx2
from place_recognition.cues import match_vnni as vnni
from place_recognition.cues.match import DescriptorBank
from place_recognition.cues.sift import l2_normalise

MULTIFLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor'


def need_avx2() -> None:
    if not avx2.AVAILABLE:
        reason = ('numba missing or PLACE_RECOGNITION_JIT=0' if not compiled.AVAILABLE
                  else 'this CPU has AVX-512 (it keeps the VNNI kernel or the float32 product)'
                  if compiled.host_has('avx512f') else 'no AVX2 here, or PLACE_RECOGNITION_MATCH=int16 or float32')
        pytest.skip(f'the AVX2 chunk product is not built here ({reason})')


def need_numba() -> None:
    if not compiled.AVAILABLE:
        pytest.skip('numba missing or PLACE_RECOGNITION_JIT=0: the packing is compiled')


@pytest.fixture
def rng():
    return np.random.default_rng(2026)


def adversarial_rows(rng) -> np.ndarray:
    """Integer rows (uint8) that push the packing: all 255, many entries above 127, pairs above 256 in one
    half of a group, a single entry, a zero row, alternating 0 / 255, and SIFT-like rows."""
    rows = [np.full(128, 255), np.zeros(128), np.where(np.arange(128) % 2 == 0, 255, 0),
            np.where(np.arange(128) % 4 < 2, 200, 3), np.eye(128)[5] * 255,
            rng.integers(128, 256, 128), rng.integers(0, 256, 128)]
    many_high = rng.integers(0, 40, 128)
    many_high[rng.choice(128, 40, replace=False)] = rng.integers(128, 256, 40)
    rows.append(many_high)
    raw = np.rint(l2_normalise(sift_like(rng, 20).astype(np.float64)) * 512)
    return np.concatenate([np.array(rows, np.int64), np.minimum(raw, 255)]).astype(np.uint8)


def exact_products(tiles: avx2.ChunkTiles, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The compiled kernel's raw outputs for integer frame rows q: rowbest (images, lanes) and colbest (in
    support-row order), before the float steps outside the kernel."""
    packed, query_inverse, n = avx2.pack_query(q)
    rowbest = np.full((len(tiles.nonempty), packed.shape[0] * avx2.LANES), -np.inf, np.float32)
    colbest = np.full(tiles.size, -np.inf, np.float32)
    avx2.best_matches(packed, query_inverse, tiles.groups, tiles.words, tiles.chunk_counts, tiles.row_steps,
                      tiles.correction, tiles.inverse_norms, tiles.row_image, rowbest, colbest)
    return rowbest[:, :n], colbest[tiles.rank]


# --------------------------------------------------------------------------- the packing
def test_packing_keeps_the_bytes_and_the_capacity(rng):
    """Every row's steps add up to its bytes, no chunk has more than MAX_STEPS steps or more than CAPACITY
    (256) of support weight in either half of its groups: the sums the kernel adds in int16 cannot leave
    [-32768, 32767] whatever the frame."""
    need_numba()
    v = np.concatenate([adversarial_rows(rng), np.minimum(rng.gamma(0.6, 60.0, (200, 128)), 255).astype(np.uint8)])
    groups, words, counts, row_steps = avx2.pack_support(v)
    assert counts.shape == (len(v), avx2.MAX_STEPS) and row_steps[-1] == len(groups) == len(words)
    sizes = np.arange(avx2.MAX_STEPS, 0, -1)
    np.testing.assert_array_equal(np.diff(row_steps), counts @ sizes)
    for r in range(len(v)):
        chunks = avx2.chunk_sums(groups, words, counts, row_steps, r)
        total = sum((c[0] for c in chunks), np.zeros(128, np.int64))
        np.testing.assert_array_equal(total, v[r].astype(np.int64))
        assert all(lo <= avx2.CAPACITY and hi <= avx2.CAPACITY for _, lo, hi in chunks)
        # the worst frames (every byte 0 or every byte 255) stay inside int16 in every chunk
        assert all(-128 * lo >= -32768 and 127 * hi <= 32767 for _, lo, hi in chunks)
    assert counts[1].sum() == 0                           # the zero row takes no chunk
    full = avx2.chunk_sums(groups, words, counts, row_steps, 0)          # all 255: every group split in two
    assert len(full) >= 32 * 2 * 255 * 2 // (2 * avx2.CAPACITY) and np.diff(row_steps)[0] == 64


# --------------------------------------------------------------------------- the integer products
@pytest.mark.parametrize('n_query', [1, 7, 8, 9, 64, 95, 96, 97, 130, 200])
def test_chunks_equal_the_int64_reference_bit_for_bit(rng, n_query):
    """Every register count per pass (1..12), passes of equal size above 96 rows, images of any length:
    the same float32 values as the exact integer reference."""
    need_avx2()
    sets = sift_sets(rng, [1, 3, 4, 5, 0, 9, 2, 17, 0, 8, 33])
    bank = DescriptorBank.from_sets(sets)
    tiles = avx2.ChunkTiles.from_bank(bank.descriptors, bank.offsets)
    assert tiles is not None
    query = sift_like(rng, n_query)
    best_ab, best_ba = tiles.best_matches(query)
    exact_ab, exact_ba = exact_reference(query, sets)
    np.testing.assert_array_equal(best_ab, exact_ab)
    np.testing.assert_array_equal(best_ba, exact_ba)


def test_every_product_of_adversarial_rows_is_exact(rng):
    """Each support row its own image, frames of the extreme rows against extreme support rows: the
    kernel's float32(q.v) / |v| for every pair equals the one from int64 products (an integer off by one
    changes it), so no int16 sum saturated or wrapped."""
    need_avx2()
    v = adversarial_rows(rng)
    tiles = avx2.ChunkTiles(v, np.arange(len(v) + 1))
    inverse = vnni._inverse_norms(v)
    for q in (v, v[:1], v[2:3], np.full((3, 128), 255, np.uint8), np.eye(128, dtype=np.uint8)[:9] * 255):
        rowbest, colbest = exact_products(tiles, q)
        dots = (q.astype(np.int64) @ v.astype(np.int64).T).astype(np.float32)     # exact: < 2^24
        np.testing.assert_array_equal(rowbest, (dots * inverse).T)
        np.testing.assert_array_equal(colbest, (dots * vnni._inverse_norms(q)[:, None]).max(axis=0))


def test_chunks_handle_zero_rows_one_descriptor_and_empty_images(rng):
    need_avx2()
    sets = sift_sets(rng, [4, 0, 6, 1])
    sets[0][1] = 0.0
    bank = DescriptorBank.from_sets(sets)
    tiles = avx2.ChunkTiles.from_bank(bank.descriptors, bank.offsets)
    for query in (sift_like(rng, 1), np.concatenate([sift_like(rng, 5), np.zeros((1, 128), np.float32)])):
        best_ab, best_ba = tiles.best_matches(query)
        exact_ab, exact_ba = exact_reference(query, sets)
        np.testing.assert_array_equal(best_ab, exact_ab)
        np.testing.assert_array_equal(best_ba, exact_ba)
    assert best_ba[1] == 0.0 and np.all(best_ab[-1] == 0.0)
    assert tiles.best_matches(np.zeros((0, 128), np.float32)) is None


def bundled_sift():
    from place_recognition.model.bundled import default_model_dir
    from place_recognition.model.place_model import PlaceModel
    return PlaceModel.load(str(default_model_dir())).cue('sift')


def test_chunks_on_the_bundled_models_descriptors_and_a_real_frame():
    """The bundled model's 19,159 support descriptors (OpenCV SIFT) against some of them and, where
    ../shared is present, against a multifloor frame: bit for bit the int64 reference and the 16-bit-pair
    kernel's values."""
    need_avx2()
    from place_recognition.cues import match_int16 as int16
    cue = bundled_sift()
    rows = np.ascontiguousarray(cue.layout.columns.T)
    offsets = cue.layout.offsets
    tiles = avx2.ChunkTiles.from_bank(rows, offsets)
    sets = [rows[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
    queries = [rows[offsets[3]:offsets[4]], rows[::97][:130]]
    if (MULTIFLOOR / 'places.lst').is_file():
        from place_recognition.data.load import load_dataset
        image = next(load_dataset(str(MULTIFLOOR / 'places.lst')).iter_images([500]))
        queries.append(cue.cue.extract(image))
    pairs = int16.PairTiles.from_bank(rows, offsets) if int16.AVAILABLE else None
    for query in queries:
        best_ab, best_ba = tiles.best_matches(query)
        exact_ab, exact_ba = exact_reference(query, sets)
        np.testing.assert_array_equal(best_ab, exact_ab)
        np.testing.assert_array_equal(best_ba, exact_ba)
        if pairs is not None:
            for x, y in zip(pairs.best_matches(query), (best_ab, best_ba)):
                np.testing.assert_array_equal(x, y)
    if not (MULTIFLOOR / 'places.lst').is_file():
        pytest.skip(f'{MULTIFLOOR} not found: the bundled model was checked, not a multifloor frame')


def test_the_model_layout_takes_the_chunks_and_agrees_with_float32(rng):
    need_avx2()
    sets = sift_sets(rng, [5, 0, 12, 3, 40, 1])
    layout = match.MatchLayout(DescriptorBank.from_sets(sets))
    assert isinstance(layout.tiles, avx2.ChunkTiles) and match.exact_kernel() == 'avx2-byte-chunks'
    for n in (1, 33, 120):
        query = sift_like(rng, n)
        fast = layout.kernel_row(query, 1.5)
        tiles, layout.tiles = layout.tiles, None
        slow = layout.kernel_row(query, 1.5)
        layout.tiles = tiles
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-6)
    other = np.abs(rng.normal(size=(6, 128))).astype(np.float32)       # not SIFT: the float32 product
    assert layout.tiles.best_matches(other / np.linalg.norm(other, axis=1, keepdims=True)) is None


# --------------------------------------------------------------------------- what LLVM makes of it
def compiled_chunk(cpu: str, steps: int = 3) -> list[str]:
    """The instructions LLVM emits for one `chunk_product` of `steps` steps for an x86 CPU (compiled only,
    never run, so each family is checked on any machine)."""
    llvm = pytest.importorskip('llvmlite.binding', reason='llvmlite (with numba) is not installed')
    pytest.importorskip('numba', reason='numba is not installed')
    from llvmlite import ir
    llvm.initialize_all_targets()
    llvm.initialize_all_asmprinters()
    lanes = ir.VectorType(ir.IntType(32), avx2.LANES)
    module = ir.Module()
    function = ir.Function(module, ir.FunctionType(lanes, [lanes] * (1 + 2 * steps)), 'chunk')
    builder = ir.IRBuilder(function.append_basic_block())
    acc, *rest = function.args
    builder.ret(avx2.chunk_product(builder, acc, rest[:steps], rest[steps:]))
    parsed = llvm.parse_assembly(str(module))
    parsed.triple = 'x86_64-unknown-linux-gnu'
    target = llvm.Target.from_triple(parsed.triple)
    asm = target.create_target_machine(cpu=cpu, opt=3).emit_assembly(parsed)
    return [line.split()[1] if line.strip().startswith('{') else line.split()[0]     # '{vex} vpdpwssd ...'
            for line in asm.splitlines() if line.startswith('\t') and not line.strip().startswith('.')]


@pytest.mark.parametrize('cpu', ['znver3', 'znver2', 'haswell', 'skylake'])
def test_llvm_makes_the_byte_multiply_adds_on_every_avx2_cpu(cpu):
    instructions = compiled_chunk(cpu)
    assert instructions.count('vpmaddubsw') == 3 and instructions.count('vpaddw') == 2, instructions
    assert instructions.count('vpmaddwd') == 1 and instructions.count('vpaddd') == 1, instructions


def test_llvm_fuses_the_widening_into_vpdpwssd_with_avx_vnni():
    """Alder Lake and later (AVX-VNNI): the VPMADDWD with ones and its VPADDD become one VPDPWSSD."""
    instructions = compiled_chunk('alderlake')
    assert instructions.count('vpmaddubsw') == 3 and instructions.count('vpdpwssd') == 1, instructions
    assert 'vpmaddwd' not in instructions and 'vpaddd' not in instructions, instructions


def test_this_machines_kernel_has_no_masked_store_and_no_32_bit_multiply(rng):
    """The compiled pass on this CPU: VPMADDUBSW and VPMADDWD, and neither VMASKMOVPS (slow on AMD; LLVM
    made one of a select before rowbest's store) nor VPMULLD."""
    need_avx2()
    tiles = avx2.ChunkTiles.from_bank(*(lambda b: (b.descriptors, b.offsets))(DescriptorBank.from_sets(
        sift_sets(rng, [3, 5]))))
    from numba import njit
    fresh = njit(avx2._support_pass.py_func)     # compiled here, not loaded from numba's cache (no assembly)
    packed, query_inverse, _ = avx2.pack_query(vnni.integer_descriptors(sift_like(rng, 12)))
    rowbest = np.full((len(tiles.nonempty), 16), -np.inf, np.float32)
    fresh(2, packed, query_inverse, tiles.groups, tiles.words, tiles.chunk_counts, tiles.row_steps, tiles.correction,
          tiles.inverse_norms, tiles.row_image, rowbest, np.full(tiles.size, -np.inf, np.float32), 0)
    asm = '\n'.join(fresh.inspect_asm().values())
    assert 'vpmaddubsw' in asm and 'vpmaddwd' in asm
    assert 'vmaskmov' not in asm and 'vpmulld' not in asm


# --------------------------------------------------------------------------- the path that ran
def test_kernel_paths_name_the_chunk_product(rng):
    need_avx2()
    layout = match.MatchLayout(DescriptorBank.from_sets(sift_sets(rng, [3, 5])))
    stages = kernel_paths.kernel_paths({'sift': (None, layout)})['stages']
    assert stages['sift_classify'] == 'int8 product in 16-bit chunks (VPMADDUBSW + VPMADDWD, AVX2)'


SWITCHED = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
import numpy as np
from test_match_vnni import sift_like
from place_recognition.cues import kernel_paths, match
rng = np.random.default_rng(4)
layout = match.MatchLayout(match.DescriptorBank.from_sets([sift_like(rng, 10), sift_like(rng, 15)]))
print(kernel_paths.kernel_paths({{'sift': (None, layout)}})['stages']['sift_classify'])
print(' '.join(repr(float(x)) for x in layout.kernel_row(sift_like(rng, 20), 1.5)))
"""


@pytest.mark.parametrize('switch, kernel', [('int16', 'int16-pair product'), ('float32', 'float32 product')])
def test_the_switch_runs_the_other_products(switch, kernel):
    """PLACE_RECOGNITION_MATCH=int16 takes match_int16's kernel instead, with the same values bit for bit
    (both are exact); PLACE_RECOGNITION_MATCH=float32 the float32 product, within its round-off."""
    need_avx2()
    import os
    import subprocess
    import sys
    clean = {k: v for k, v in os.environ.items() if not k.startswith('PLACE_RECOGNITION_')}

    def run(**env):
        return subprocess.run([sys.executable, '-c', SWITCHED], env={**clean, **env}, capture_output=True, text=True,
                              check=True).stdout.splitlines()
    default, other = run(), run(PLACE_RECOGNITION_MATCH=switch)
    assert default[0].startswith('int8 product in 16-bit chunks') and other[0].startswith(kernel)
    if switch == 'int16':
        assert other[1] == default[1]
    else:
        np.testing.assert_allclose([float(x) for x in other[1].split()], [float(x) for x in default[1].split()],
                                   rtol=0, atol=1e-6)
