"""The `place-recognition` command: output formats, training/classification, and one-line errors."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.cli import main

SHARED = Path(__file__).resolve().parents[1].parent / 'shared'
ORACLE = SHARED / 'data' / 'crfh_oracle'


def _texture(place: int, k: int, rng) -> np.ndarray:
    """96x128 BGR frame: stripes whose orientation/frequency depend on the place, shifted per frame."""
    yy, xx = np.mgrid[0:96, 0:128].astype(np.float64)
    angle = place * np.pi / 3 + 0.05 * k
    freq = 0.15 + 0.12 * place
    u = xx * np.cos(angle) + yy * np.sin(angle) + 3 * k
    grey = 127 + 90 * np.sign(np.sin(freq * u)) * (0.6 + 0.4 * np.cos(0.05 * u))
    grey += rng.normal(0, 12, grey.shape)
    blob = ((xx - 20 - 7 * k) ** 2 + (yy - 30 - 5 * place) ** 2) < 150
    grey[blob] = 255 - 60 * place
    img = np.clip(grey, 0, 255).astype(np.uint8)
    return cv2.merge([img, np.roll(img, place * 7, axis=1), img])


@pytest.fixture(scope='module')
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp('tiny')
    rng = np.random.default_rng(3)
    for place in range(3):
        (root / f'room{place}').mkdir()
        for k in range(8):
            cv2.imwrite(str(root / f'room{place}' / f'f{k:02d}.png'), _texture(place, k, rng))
    return root


@pytest.fixture(scope='module')
def tiny_model(tiny_set, tmp_path_factory):
    out = tmp_path_factory.mktemp('models') / 'tiny'
    assert main(['train', str(tiny_set), '--out', str(out), '--every', '1', '--folds', '3', '--quiet']) == 0
    return out


def test_crfh_oracle_text(capsys):
    image = ORACLE / 'images' / 'box.ppm'
    if not image.is_file():
        pytest.skip(f'{ORACLE} not found: the CRFH oracle lives in ../shared')
    assert main(['crfh', str(image), '--descriptor', 'Lxx(8,28)']) == 0
    expected = (ORACLE / 'produced' / 'box_Lxx(8,28).crfh').read_text()
    assert capsys.readouterr().out == expected + '\n'
    assert main(['crfh', str(image), '--counts']) == 0
    expected = (ORACLE / 'produced' / 'box_6D.counts').read_text()
    assert capsys.readouterr().out.strip() == expected.strip()


def test_train_and_classify_json(tiny_set, tiny_model, capsys):
    manifest = json.loads((tiny_model / 'model.json').read_text())
    assert manifest['places'] == ['room0', 'room1', 'room2']
    images = sorted(str(p) for p in (tiny_set / 'room1').glob('*.png'))[:3]
    capsys.readouterr()
    assert main(['classify', str(tiny_model), *images, '--json']) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3
    for line, path in zip(lines, images):
        r = json.loads(line)
        assert r['image'] == path
        assert {'label', 'confidence', 'confident', 'ranking', 'cues'} <= set(r)
        assert r['label'] == 'room1'          # training frames: the model must get them right
        assert [p for p, _ in r['ranking']][0] == r['label']
        assert sorted(p for p, _ in r['ranking']) == ['room0', 'room1', 'room2']
        assert r['ranking'][1][1] == pytest.approx(r['confidence'])
        assert r['cues'][0] == 'crfh'


def test_classify_tau_controls_cues(tiny_set, tiny_model, capsys):
    image = str(sorted((tiny_set / 'room2').glob('*.png'))[0])
    for method in ('oao', 'oaa', 'moaa', 'moaa-oof'):
        capsys.readouterr()
        assert main(['classify', str(tiny_model), image, '--json', '--method', method, '--tau', '0']) == 0
        assert json.loads(capsys.readouterr().out)['cues'] == ['crfh']
        assert main(['classify', str(tiny_model), image, '--json', '--method', method, '--tau', '1e9']) == 0
        r = json.loads(capsys.readouterr().out)
        assert r['cues'] == ['crfh', 'sift'] and r['confident'] is False


def test_classify_plain_line(tiny_set, tiny_model, capsys):
    image = str(sorted((tiny_set / 'room0').glob('*.png'))[0])
    assert main(['classify', str(tiny_model), image]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(image + '\troom0\tconfidence=')


@pytest.mark.parametrize('argv, needle', [
    (['crfh', 'does-not-exist.png'], 'no such image file'),
    (['crfh', '__NOTIMAGE__'], 'not a readable image'),
    (['crfh', '__IMAGE__', '--descriptor', 'Lzz(8,28)'], "unknown filter 'Lzz'"),
    (['classify', '__NOMODEL__', '__IMAGE__'], 'no such model folder'),
    (['classify', '__BADMODEL__', '__IMAGE__'], 'model.json'),
    (['train', 'no-such-dataset', '--out', '__OUT__'], 'no-such-dataset'),
    (['train', '__DATASET__', '--out', '__MODEL__'], 'already exists'),
    (['train', '__DATASET__', '--out', '__OUT__', '--cues', 'crfh,gist'], "unknown cue 'gist'"),
    (['classify', '__MODEL__', '__IMAGE__', '--tau', 'nan'], '--tau must be a number'),
])
def test_user_mistakes_one_line(argv, needle, tiny_set, tiny_model, tmp_path, capsys):
    not_image = tmp_path / 'notes.png'
    not_image.write_text('not an image')
    bad_model = tmp_path / 'bad_model'
    bad_model.mkdir()
    (bad_model / 'model.json').write_text('{broken')
    image = str(sorted((tiny_set / 'room0').glob('*.png'))[0])
    subs = {'__NOTIMAGE__': str(not_image), '__IMAGE__': image, '__NOMODEL__': str(tmp_path / 'nope'),
            '__BADMODEL__': str(bad_model), '__OUT__': str(tmp_path / 'new_model'), '__DATASET__': str(tiny_set),
            '__MODEL__': str(tiny_model)}
    before = sorted(p.name for p in tiny_model.iterdir())
    code = main([subs.get(a, a) for a in argv])
    err = capsys.readouterr().err
    assert code != 0
    assert err.count('\n') == 1 and err.startswith('place-recognition: error: ') and needle in err, err
    assert 'Traceback' not in err
    assert sorted(p.name for p in tiny_model.iterdir()) == before     # nothing a user saved was touched


def test_installed_script_exits_cleanly(tmp_path):
    """The console script itself: non-zero exit, one line, no traceback."""
    script = Path(sys.executable).with_name('place-recognition')
    if not script.exists():
        pytest.skip('console script not installed (run make venv)')
    proc = subprocess.run([str(script), 'crfh', str(tmp_path / 'missing.png')], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f'place-recognition: error: {tmp_path / "missing.png"}: no such image file'


# ----------------------------------------------------------------------------- evaluation commands
@pytest.fixture(scope='module')
def tiny_bags(tiny_set, tmp_path_factory):
    """The tiny set exported as a bag in both storage formats (through the CLI)."""
    root = tmp_path_factory.mktemp('bags')
    bags = {}
    for storage in ('sqlite3', 'mcap'):
        out = root / f'tiny_{storage}'
        assert main(['export-bag', str(tiny_set), str(out), '--storage', storage]) == 0
        bags[storage] = out
    return bags


def test_export_bag_refuses_to_overwrite(tiny_set, tiny_bags, capsys):
    capsys.readouterr()
    assert main(['export-bag', str(tiny_set), str(tiny_bags['mcap'])]) == 2
    assert 'exists' in capsys.readouterr().err


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_experiment_on_bags_writes_report_and_json(storage, tiny_set, tiny_bags, tmp_path, capsys):
    report, out_json = tmp_path / 'report', tmp_path / 'result.json'
    code = main(['experiment', '--train', str(tiny_set), '--test', str(tiny_bags[storage]), '--every', '1',
                 '--folds', '3', '--report', str(report), '--json', str(out_json), '--quiet'])
    assert code == 0
    result = json.loads(out_json.read_text())
    assert result['places'] == ['room0', 'room1', 'room2'] and result['n_test'] == 24
    for cue in ('crfh', 'sift', 'gdas'):
        for method in ('oao', 'oaa', 'moaa'):
            assert 0.0 <= result['methods'][cue][method]['avg_class_rate'] <= 1.0
    for method in ('oao', 'oaa', 'moaa'):
        assert result['cascade'][method]['curve'] and {'tau', 'sift_fraction', 'compute_saving'} <= set(
            result['cascade'][method]['at_gdas'])
        assert 'aurc' in result['confidence'][method] and 'auroc' in result['confidence'][method]
    assert {'platt', 'bow'} <= set(result['peers'])
    assert {'crfh_extract', 'crfh_classify', 'sift_extract', 'sift_classify'} <= set(result['timing_ms'])
    assert (report / 'report.md').is_file() and (report / 'fig7_cascade.png').is_file()
    # The bag's frames are the training frames, so the model must recognise them.
    assert result['methods']['gdas']['moaa']['avg_class_rate'] > 0.9
    # Running again must not replace what was saved.
    capsys.readouterr()
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--report', str(report)]) == 2
    assert 'exists' in capsys.readouterr().err


def test_evaluate_and_bench_saved_model(tiny_set, tiny_model, tmp_path, capsys):
    out_json = tmp_path / 'eval.json'
    assert main(['evaluate', str(tiny_model), str(tiny_set), '--json', str(out_json), '--quiet']) == 0
    result = json.loads(out_json.read_text())
    assert result['n_test'] == 24 and 'bow' in result['peers']
    bench_json = tmp_path / 'bench.json'
    assert main(['bench', str(tiny_model), str(tiny_set), '--frames', '6', '--json', str(bench_json), '--quiet']) == 0
    b = json.loads(bench_json.read_text())
    assert b['frames'] == 6
    for stage in ('crfh_extract', 'crfh_classify', 'sift_extract', 'sift_classify'):
        assert b['stages_ms'][stage]['median'] > 0
    assert b['gdas_every_frame_ms']['median'] >= b['crfh_path_ms']['median']
    assert 0 <= b['cascade_second_cue_fraction'] <= 1 and b['peak_rss_mb'] > 0
    assert 'bow_peer_ms' in b and 'cascade_over_gdas' in b['ratios']
    capsys.readouterr()
    assert main(['bench', str(tiny_model), str(tiny_set), '--frames', '0']) == 2
    assert '--frames must be >= 1' in capsys.readouterr().err


def test_experiment_blocks_option(tiny_set, tmp_path, capsys):
    out_json = tmp_path / 'blocks.json'
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--every', '1', '--folds', '3',
                 '--block-size', '4', '--train-blocks', '0', '--test-blocks', '1', '--no-peers',
                 '--json', str(out_json), '--quiet']) == 0
    result = json.loads(out_json.read_text())
    assert result['n_test'] == 12 and result['meta']['n_train'] == 12
    capsys.readouterr()
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--train-blocks', 'a,b']) == 2
    assert 'blocks must be' in capsys.readouterr().err


# --------------------------------------------------------------------------- simulate and demo
@pytest.mark.parametrize('options, message', [
    (['--lighting', 'foggy', '--camera-height', '0.98', '--seed', '1'], 'unknown lighting'),
    (['--lighting', 'cloudy', '--camera-height', 'tall', '--seed', '1'], '--camera-height must be a number'),
    (['--lighting', 'cloudy', '--camera-height', '3.0', '--seed', '1'], 'camera height must be between'),
    (['--lighting', 'cloudy', '--camera-height', '-0.4', '--seed', '1'], 'camera height must be between'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '1.5'], '--seed must be a whole number'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '1', '--frames', '3'], 'frames must be'),
])
def test_simulate_errors_are_one_line(options, message, tmp_path, capsys):
    out = tmp_path / 'run'
    assert main(['simulate', str(out), *options, '--quiet']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('place-recognition: error: ') and message in err[0]
    assert not out.exists()


def test_simulate_writes_a_run_and_never_replaces_one(tmp_path, capsys):
    out = tmp_path / 'run'
    args = ['simulate', str(out), '--lighting', 'night', '--camera-height', '0.36', '--seed', '2', '--frames', '20',
            '--quiet']
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert 'wrote 20 frames' in printed and 'frames/s' in printed
    listing = (out / 'places.lst').read_text()
    assert len(listing.splitlines()) == 20
    assert main(args) == 2
    assert 'already exists' in capsys.readouterr().err
    assert (out / 'places.lst').read_text() == listing


def test_demo_runs_offline_and_protects_other_folders(tmp_model_for_demo, tmp_path, capsys):
    out = tmp_path / 'demo'
    args = ['demo', '--model', str(tmp_model_for_demo), '--frames', '20', '--seed', '9', '--every', '5',
            '--out', str(out), '--quiet']
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert 'a simulated drive' in printed and 'per-place-averaged classification rate' in printed
    assert 'needed SIFT' in printed and 'compute saving' in printed and 'latency' in printed
    assert sum(' true ' in line for line in printed.splitlines()) == 5          # frames 0, 5, 10, 15, 19
    assert (out / 'report' / 'report.md').is_file() and (out / 'report' / 'fig7_cascade.png').is_file()
    assert json.loads((out / 'summary.json').read_text())['n_frames'] == 20
    assert main(args) == 2                                                        # no silent replacement
    assert '--overwrite' in capsys.readouterr().err
    other = tmp_path / 'mine'
    other.mkdir()
    (other / 'notes.txt').write_text('keep')
    assert main(args[:-3] + ['--out', str(other), '--quiet', '--overwrite']) == 2
    assert 'not a demo output folder' in capsys.readouterr().err
    assert (other / 'notes.txt').read_text() == 'keep'


@pytest.fixture(scope='module')
def tmp_model_for_demo(sim_run, tmp_path_factory):
    """A small two-cue model trained on the 24-frame simulated run (the bundled one is tested elsewhere)."""
    run, _ = sim_run
    out = tmp_path_factory.mktemp('models') / 'sim'
    assert main(['train', str(run / 'places.lst'), '--out', str(out), '--every', '1', '--folds', '2', '--quiet']) == 0
    return out
