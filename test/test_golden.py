"""Golden outputs of the public CLI on real multifloor frames, recorded on the code of e887693.

Guards a refactor that must not change any number: `train`, `classify --json` and `experiment --json`
are re-run as subprocesses (`python -m place_recognition.cli`, so the test does not depend on where
the CLI's code lives) on fixed subsets of ../shared/data/multifloor, and their outputs are compared
with the files in test/golden/:

* model.json: equal, except the fields in MODEL_VOLATILE;
* every array of every .npz of the model: same name, dtype, shape and SHA-256 of its bytes
  (golden/arrays.json; the arrays themselves are 2.3 MB, too big for the repository);
* classify --json: equal line by line, except CLASSIFY_VOLATILE;
* experiment --json: equal, except EXPERIMENT_VOLATILE.

Everything else is compared exactly (same JSON type, same float), since a move of modules changes
no arithmetic. Volatile fields were found by running every command twice (and once with --workers 1):
only these differed. The data paths are given relative to the multifloor folder (the subprocesses run
there), so the recorded paths ('places.lst', 'floor1/frame00006.jpg') are the same on every machine.

The runs use the reference kernels (REFERENCE_KERNELS: the float32 SIFT product and the count rows'
IEEE division), which give the same numbers on every CPU family; the kernels this CPU selects (the
exact integer SIFT product, the AVX2 or AVX-512 count rows) move the last digits of kernel values, and
`test_classify_decisions_with_this_cpus_kernels` checks that they decide every frame as the reference.

After an intended change of the numbers, re-record the files in test/golden/ with the commands of
golden/README.md (and say why in the commit).
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MULTIFLOOR = ROOT.parent / 'shared' / 'data' / 'multifloor'
PLACES_LST = MULTIFLOOR / 'places.lst'
GOLDEN = Path(__file__).parent / 'golden'

# Fields that differ from run to run (key names, at any depth of the JSON document):
MODEL_VOLATILE = frozenset({
    'trained_at',          # training.trained_at: wall-clock time of the training
})
CLASSIFY_VOLATILE = frozenset({
    'timing_ms',           # per-frame extract / classify milliseconds (perf_counter)
})
EXPERIMENT_VOLATILE = frozenset({
    'timing_ms',           # median extract / classify milliseconds per cue
    'timing_ms_mean',      # mean of the same
    'update_us_median',    # temporal.update_us_median: microseconds per temporal-filter update
    'compute_saving',      # cascade.*.{at_gdas,at_model_tau,oracle}, temporal.gate.*: computed from the
                           # measured mean ms per cue (metrics.compute_saving), so it moves with them
})

# The reference kernels (cues/match_int16.py, cues/compiled.py), pinned so the numbers do not depend on the CPU.
REFERENCE_KERNELS = {'PLACE_RECOGNITION_MATCH': 'float32', 'PLACE_RECOGNITION_CRFH_ROWS': 'exact'}
# What a decision is (compared exactly with this CPU's kernels; the other numbers within DECISION_ATOL or
# DECISION_RTOL of their size; the novelty within NOVELTY_RTOL: the `last` rule's curve scales a small
# difference of nearest-support-vector distances up to hundreds, and with it their float32 rounding).
DECISION_FIELDS = ('image', 'label', 'confident', 'cues', 'unsure_between', 'method', 'best_guess',
                   'uninformative', 'unknown', 'reliable', 'flags')
DECISION_ATOL = 1e-5
DECISION_RTOL = 1e-6
NOVELTY_RTOL = 1e-5

TRAIN = ['train', 'places.lst', '--cues', 'crfh,sift', '--every', '10', '--folds', '3', '--seed', '0',
         '--method', 'moaa', '--workers', '2', '--quiet']
# 9 frames per floor at list positions 5, 35, ..., 245: none is a training frame (--every 10 trains
# on positions 0, 10, 20, ...).
CLASSIFY_FRAMES = [f'floor{f}/frame{n:05d}.jpg' for f in (1, 2, 3, 4)
                   for n in (6, 61, 116, 171, 251, 306, 361, 416, 471)]
EXPERIMENT = ['experiment', '--train', 'places.lst', '--test', 'places.lst', '--train-blocks', '0,2,4,6,8',
              '--test-blocks', '1,9', '--every', '5', '--folds', '3', '--seed', '0', '--cues', 'crfh,sift',
              '--no-peers', '--temporal', '--workers', '2', '--quiet']


def array_fingerprint(a: np.ndarray) -> dict:
    """dtype, shape and SHA-256 of the C-order bytes of an array."""
    return {'dtype': a.dtype.str, 'shape': list(a.shape),
            'sha256': hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()}


def model_arrays(model_dir: Path) -> dict:
    """{npz file name: {array name: fingerprint}} of every .npz of a model folder."""
    out = {}
    for npz in sorted(model_dir.glob('*.npz')):
        with np.load(npz, allow_pickle=False) as z:
            out[npz.name] = {k: array_fingerprint(z[k]) for k in z.files}
    return out


def differences(golden, actual, volatile: frozenset, path: str = '') -> list[str]:
    """Every difference as 'path: golden ... != actual ...', in document order; `volatile` keys are skipped."""
    if isinstance(golden, dict) and isinstance(actual, dict):
        out = []
        for k in list(golden) + [k for k in actual if k not in golden]:
            if k in volatile:
                continue
            p = f'{path}/{k}'
            if k not in actual:
                out.append(f'{p}: missing in the output (golden {golden[k]!r:.80})')
            elif k not in golden:
                out.append(f'{p}: not in the golden file (output {actual[k]!r:.80})')
            else:
                out += differences(golden[k], actual[k], volatile, p)
        return out
    if isinstance(golden, list) and isinstance(actual, list):
        out = [] if len(golden) == len(actual) else [f'{path}: length {len(golden)} in golden, {len(actual)} now']
        for i, (g, a) in enumerate(zip(golden, actual)):
            out += differences(g, a, volatile, f'{path}[{i}]')
        return out
    if type(golden) is not type(actual) or golden != actual:
        return [f'{path or "/"}: golden {golden!r} ({type(golden).__name__}) != '
                f'output {actual!r} ({type(actual).__name__})']
    return []


def assert_same(what: str, golden, actual, volatile: frozenset = frozenset()) -> None:
    diffs = differences(golden, actual, volatile)
    if diffs:
        shown = '\n  '.join(diffs[:15])
        more = f'\n  ... and {len(diffs) - 15} more' if len(diffs) > 15 else ''
        pytest.fail(f'{what} differs from {GOLDEN.name}/ first at {diffs[0].split(":")[0]} '
                    f'({len(diffs)} difference{"s" if len(diffs) > 1 else ""}):\n  {shown}{more}', pytrace=False)


def cli(args: list[str], reference: bool = True) -> subprocess.CompletedProcess:
    """Run `python -m place_recognition.cli ARGS` on this checkout's code, in the multifloor folder, with the
    reference kernels (or, reference=False, the kernels this CPU selects)."""
    env = {**os.environ, 'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1',
           'PYTHONPATH': os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get('PYTHONPATH')] if p])}
    for name in ('PLACE_RECOGNITION_DEBUG', *REFERENCE_KERNELS):
        env.pop(name, None)
    if reference:
        env.update(REFERENCE_KERNELS)
    proc = subprocess.run([sys.executable, '-m', 'place_recognition.cli', *args], cwd=MULTIFLOOR, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (f'place-recognition {args[0]} exited {proc.returncode}\n'
                                  f'stdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}')
    return proc


def load_json_lines(text: str) -> list:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    if not PLACES_LST.is_file():
        pytest.skip(f'{PLACES_LST} not found: the multifloor frames live in ../shared (CI has them)')
    if not GOLDEN.is_dir():
        pytest.fail(f'{GOLDEN} is missing: the golden files belong in test/golden/', pytrace=False)
    out = tmp_path_factory.mktemp('golden_run')
    model = out / 'model'
    cli(TRAIN + ['--out', str(model)])
    classify = cli(['classify', str(model), *CLASSIFY_FRAMES, '--json'])
    this_cpu = cli(['classify', str(model), *CLASSIFY_FRAMES, '--json'], reference=False)
    cli(EXPERIMENT + ['--json', str(out / 'experiment.json')])
    return {'model': model, 'classify': classify.stdout, 'classify_this_cpu': this_cpu.stdout,
            'experiment': out / 'experiment.json'}


def test_model_json(runs):
    golden = json.loads((GOLDEN / 'model.json').read_text())
    actual = json.loads((runs['model'] / 'model.json').read_text())
    assert_same('model.json', golden, actual, MODEL_VOLATILE)


def test_model_files(runs):
    golden = sorted(json.loads((GOLDEN / 'model_files.json').read_text()))
    assert_same('the model folder listing', golden, sorted(p.name for p in runs['model'].iterdir()))


def test_model_arrays(runs):
    golden = json.loads((GOLDEN / 'arrays.json').read_text())
    assert_same('the .npz arrays of the model (dtype, shape, sha256)', golden, model_arrays(runs['model']))


def test_classify_json(runs):
    golden = load_json_lines((GOLDEN / 'classify.json').read_text())
    assert_same('classify --json', golden, load_json_lines(runs['classify']), CLASSIFY_VOLATILE)


def test_classify_decisions_with_this_cpus_kernels(runs):
    """The kernels this CPU selects decide every golden frame as the reference kernels: the same label,
    confidence flag, cues, open-set fields; confidences and rankings within DECISION_ATOL or DECISION_RTOL,
    novelty within NOVELTY_RTOL."""
    golden = load_json_lines((GOLDEN / 'classify.json').read_text())
    actual = load_json_lines(runs['classify_this_cpu'])
    assert len(actual) == len(golden)
    for g, a in zip(golden, actual):
        assert {k: a.get(k) for k in DECISION_FIELDS} == {k: g.get(k) for k in DECISION_FIELDS}, g['image']
        assert [place for place, _ in a['ranking']] == [place for place, _ in g['ranking']], g['image']
        np.testing.assert_allclose([v for _, v in a['ranking']] + [a['confidence']],
                                   [v for _, v in g['ranking']] + [g['confidence']],
                                   rtol=DECISION_RTOL, atol=DECISION_ATOL, err_msg=g['image'])
        np.testing.assert_allclose(a['novelty'], g['novelty'], rtol=NOVELTY_RTOL, atol=DECISION_ATOL,
                                   err_msg=g['image'])


def test_experiment_json(runs):
    golden = json.loads((GOLDEN / 'experiment.json').read_text())
    actual = json.loads(runs['experiment'].read_text())
    assert_same('experiment --json', golden, actual, EXPERIMENT_VOLATILE)
