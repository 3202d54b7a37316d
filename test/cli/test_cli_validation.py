"""The command line on broken models, odd files and out-of-range options: one `error:` line each, no traceback,
no hang, no silently wrong answer (the tester's reproductions, on small synthetic models and frames)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.cli import main

MULTIFLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor'


@pytest.fixture(scope='module')
def model_dir(synth_model, tmp_path_factory) -> Path:
    return synth_model.save(tmp_path_factory.mktemp('cli_validation') / 'm1')


@pytest.fixture
def broken(model_dir, tmp_path) -> Path:
    """A copy of the model to break."""
    return Path(shutil.copytree(model_dir, tmp_path / 'broken'))


@pytest.fixture(scope='module')
def frame(tmp_path_factory, synth_image) -> Path:
    path = tmp_path_factory.mktemp('frames') / 'frame.png'
    assert cv2.imwrite(str(path), synth_image(0, np.random.default_rng(1)))
    return path


def one_error_line(capsys, argv: list[str], code: int = 2) -> str:
    capsys.readouterr()
    assert main([str(a) for a in argv]) == code
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('place-recognition: error: ') and 'Traceback' not in err, err
    return err


def edit_manifest(folder: Path, change) -> None:
    manifest = json.loads((folder / 'model.json').read_text())
    change(manifest)
    (folder / 'model.json').write_text(json.dumps(manifest))


def test_classify_with_methods_unusable_of_the_wrong_type(broken, frame, capsys):
    edit_manifest(broken, lambda m: m['training'].__setitem__('methods_unusable', ['moaa']))
    err = one_error_line(capsys, ['classify', broken, frame])
    assert 'training.methods_unusable must be an object' in err


@pytest.mark.parametrize('gamma', [float('nan'), float('inf'), 0, -1])
def test_classify_with_a_gamma_that_is_not_a_positive_number(broken, frame, capsys, gamma):
    edit_manifest(broken, lambda m: m['cues'][0].__setitem__('gamma', gamma))
    assert 'gamma' in one_error_line(capsys, ['classify', broken, frame])


def test_classify_with_support_keys_out_of_order(broken, frame, capsys):
    path = broken / 'crfh.npz'
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays['support_keys'][:2] = arrays['support_keys'][1::-1].copy()
    np.savez(path, **arrays)
    assert 'keys of histogram 0 are not strictly ascending' in one_error_line(capsys, ['classify', broken, frame])


def test_classify_with_a_fifo_for_arrays_does_not_hang(broken, frame):
    (broken / 'crfh.npz').unlink()
    os.mkfifo(broken / 'crfh.npz')
    env = {**os.environ, 'PYTHONPATH': str(Path(__file__).resolve().parents[2])}
    proc = subprocess.run([sys.executable, '-m', 'place_recognition.cli', 'classify', str(broken), str(frame)],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert proc.stderr == f'place-recognition: error: {broken / "crfh.npz"}: a FIFO (named pipe), not a regular ' \
                          'file (refusing to open it)\n'


@pytest.fixture(scope='module')
def place_set(tmp_path_factory, synth_image) -> Path:
    """Two places of two synthetic frames each, one folder per place."""
    root = tmp_path_factory.mktemp('place_set')
    rng = np.random.default_rng(6)
    for p, place in enumerate(('a', 'b')):
        (root / place).mkdir()
        for k in range(2):
            assert cv2.imwrite(str(root / place / f'{k}.png'), synth_image(p, rng))
    return root


@pytest.mark.parametrize('command', ['crfh', 'train'])
def test_a_descriptor_scale_beyond_the_bound(command, frame, place_set, tmp_path, capsys):
    argv = ['crfh', frame] if command == 'crfh' else ['train', place_set, '--out', tmp_path / 'm']
    err = one_error_line(capsys, [*argv, '--descriptor', 'Lxx(1e9,28)'])
    assert 'is above the largest, 4096' in err
    assert not (tmp_path / 'm').exists()


def test_classify_temporal_at_an_absurd_frame_rate(model_dir, frame, capsys):
    err = one_error_line(capsys, ['classify', model_dir, frame, frame, '--temporal', '--fps', '1e-20'])
    assert '--fps must be a positive number of frames per second from 0.001 to 10000' in err
    capsys.readouterr()
    assert main(['classify', str(model_dir), str(frame), str(frame), '--temporal', '--fps', '0.001']) == 0
    out = capsys.readouterr()
    assert 'nan' not in out.out and 'Warning' not in out.err


def test_train_at_an_absurd_frame_rate_fails_before_any_work(place_set, tmp_path, capsys):
    err = one_error_line(capsys, ['train', place_set, '--out', tmp_path / 'm', '--fps', '1e-20'])
    assert 'frames per second' in err and not (tmp_path / 'm').exists()


def test_a_truncated_jpeg_is_refused_by_crfh_and_classify(model_dir, tmp_path, capsys):
    source = MULTIFLOOR / 'floor1' / 'frame00001.jpg'
    if not source.is_file():
        pytest.skip(f'shared multifloor frames not found at {source}')
    cut = tmp_path / 'trunc.jpg'
    cut.write_bytes(source.read_bytes()[:3000])                   # head -c 3000 frame.jpg > trunc.jpg
    err = one_error_line(capsys, ['crfh', cut])
    assert err == f'place-recognition: error: {cut}: truncated JPEG: no end-of-image marker after the image ' \
                  'data (3000 bytes)\n'
    assert 'truncated JPEG' in one_error_line(capsys, ['classify', model_dir, cut], code=1)
    capsys.readouterr()
    assert main(['crfh', str(source)]) == 0                          # the whole frame is fine


def test_classify_a_folder_with_a_link_loop(model_dir, tmp_path, synth_image, capsys):
    rng = np.random.default_rng(2)
    for place in ('a', 'b'):
        (tmp_path / 'loop' / place).mkdir(parents=True)
        for k in range(2):
            assert cv2.imwrite(str(tmp_path / 'loop' / place / f'{k}.png'), synth_image(k, rng))
    (tmp_path / 'loop' / 'a' / 'up').symlink_to('..')
    capsys.readouterr()
    assert main(['classify', str(model_dir), str(tmp_path / 'loop')]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 4


def test_train_on_a_list_giving_one_file_two_labels(frame, tmp_path, capsys):
    shutil.copy(frame, tmp_path / 'x.png')
    shutil.copy(frame, tmp_path / 'y.png')
    listing = tmp_path / 'places.lst'
    listing.write_text('x.png floor1\ny.png floor2\nx.png floor2\n')
    err = one_error_line(capsys, ['train', listing, '--out', tmp_path / 'm'])
    assert f'{listing}:3: image x.png is labelled floor2 here but floor1 on line 1' in err
