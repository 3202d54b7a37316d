"""Which inner loop each stage runs on this machine: the CPU's SIMD features as LLVM finds them, and the
kernel of CRFH extraction, CRFH classification and SIFT classification (for `bench` and the nodes'
diagnostics), so a figure can be told apart by the path that produced it."""
from __future__ import annotations

from place_recognition.cues import chi2_jit, compiled
from place_recognition.cues import match_avx2 as avx2
from place_recognition.cues import match_int16 as int16
from place_recognition.cues import match_vnni as vnni

# The features that choose a path, in LLVM's names (x86 and ARM).
SIMD_FEATURES = ('avx2', 'fma', 'avx512f', 'avx512bw', 'avx512vnni', 'avxvnni', 'neon', 'dotprod')


def cpu_features() -> dict:
    """{'cpu': LLVM's name of this CPU, 'features': the SIMD_FEATURES it has, 'numba': whether the compiled
    loops are on}. Without numba (or with PLACE_RECOGNITION_JIT=0) the CPU is not probed: 'cpu' is None."""
    if not compiled.AVAILABLE:
        return {'cpu': None, 'features': [], 'numba': False}
    import llvmlite.binding as llvm
    found = llvm.get_host_cpu_features()
    return {'cpu': str(llvm.get_host_cpu_name()), 'features': [f for f in SIMD_FEATURES if found.get(f, False)],
            'numba': True}


def crfh_extract_kernel(extractor) -> str:
    """The CRFH extractor's path: the one compiled pass, the OpenCV filter2D passes, or the exact NumPy path."""
    if getattr(extractor, 'exact', False):
        return 'exact NumPy path'
    return 'compiled pass (numba)' if getattr(extractor, '_plan', None) is not None else 'filter2D passes (OpenCV)'


def crfh_classify_kernel(layout) -> str:
    """The loop of a CRFH support layout's kernel rows."""
    row = getattr(layout, '_row', None)
    if row is None:
        return 'float32 layout (NumPy)' if not compiled.AVAILABLE else 'float32 layout (numba)'
    if row is getattr(chi2_jit, 'chi2_count_row_avx512', None):
        return 'count rows, AVX-512 reciprocal estimate'
    if row is getattr(chi2_jit, 'chi2_count_row_avx2', None):
        return 'count rows, AVX2 reciprocal estimate'
    return 'count rows, float32 division (portable)'


def sift_classify_kernel(layout) -> str:
    """The product of a SIFT support layout's kernel rows (a frame whose descriptors are not OpenCV SIFT's
    takes the float32 product whatever this says)."""
    tiles = getattr(layout, 'tiles', None)
    if isinstance(tiles, vnni.MatchTiles):
        return 'int8 product, AVX-512 VNNI'
    if isinstance(tiles, avx2.ChunkTiles):
        return 'int8 product in 16-bit chunks (VPMADDUBSW + VPMADDWD, AVX2)'
    if isinstance(tiles, int16.PairTiles):
        features = cpu_features()['features']
        instruction = ('VPDPWSSD, AVX-VNNI' if 'avxvnni' in features else 'VPMADDWD, AVX2' if 'avx2' in features
                       else 'SMULL and ADDP, NEON')
        return f'int16-pair product ({instruction})'
    return 'float32 product (BLAS)'


def kernel_paths(cues: dict) -> dict:
    """{'cpu': ..., 'features': [...], 'numba': bool, 'stages': {stage: kernel}} for `cues`, a {cue name:
    (extractor, support layout)} mapping (e.g. from a PlaceModel's cues)."""
    stages = {}
    for name, (extractor, layout) in cues.items():
        if name == 'crfh':
            stages['crfh_extract'] = crfh_extract_kernel(extractor)
            stages['crfh_classify'] = crfh_classify_kernel(layout)
        elif name == 'sift':
            stages['sift_extract'] = 'OpenCV SIFT'
            stages['sift_classify'] = sift_classify_kernel(layout)
    return {**cpu_features(), 'stages': stages}


def model_kernel_paths(cue_models) -> dict:
    """`kernel_paths` of a model's cues (objects with `.name`, `.cue.extractor` and `.layout`, as
    `model.CueModel`s are), e.g. `model_kernel_paths(place_model.cues)`."""
    return kernel_paths({c.name: (getattr(c.cue, 'extractor', None), c.layout) for c in cue_models})


def describe(paths: dict) -> str:
    """One line of `kernel_paths` output: 'CPU znver3 (avx2 fma); crfh_classify: ..., sift_classify: ...'."""
    cpu = f"CPU {paths['cpu']} ({' '.join(paths['features']) or 'no SIMD feature probed'})" if paths['numba'] \
        else 'numba off (NumPy paths)'
    return cpu + '; ' + ', '.join(f'{k}: {v}' for k, v in paths['stages'].items())
