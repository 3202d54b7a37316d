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
