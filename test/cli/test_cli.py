"""The `place-recognition` command: output formats, training/classification, and one-line errors."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.cli import main

SHARED = Path(__file__).resolve().parents[2].parent / 'shared'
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
    (['classify', '__MANIFEST__', '__IMAGE__'],
     'model.json: is a file, not a model folder (give the folder that holds it)'),
    (['classify', '__MODEL__', '__BAG__'], 'is a rosbag2 bag; classify takes image files'),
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
    bag = tmp_path / 'run.bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    subs = {'__NOTIMAGE__': str(not_image), '__IMAGE__': image, '__NOMODEL__': str(tmp_path / 'nope'),
            '__BADMODEL__': str(bad_model), '__OUT__': str(tmp_path / 'new_model'), '__DATASET__': str(tiny_set),
            '__MODEL__': str(tiny_model), '__MANIFEST__': str(tiny_model / 'model.json'), '__BAG__': str(bag)}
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


@pytest.mark.parametrize('fps', ['inf', '1e-9', '1e-300', 'nan', '0'])
def test_export_bag_refuses_an_unusable_frame_rate(tiny_set, tmp_path, capsys, fps):
    capsys.readouterr()
    assert main(['export-bag', str(tiny_set), str(tmp_path / 'bag'), '--fps', fps]) == 2
    err = capsys.readouterr().err
    assert '--fps must be a positive number of frames per second from 0.001 to 10000' in err and err.count('\n') == 1
    assert not (tmp_path / 'bag').exists()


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


# ----------------------------------------------------------------------------- issue 10: what a new user hit
def _strict_json(text: str):
    """json.loads that rejects NaN/Infinity, as JSON.parse does."""
    def refuse(name):
        raise ValueError(f'not JSON: {name}')
    return json.loads(text, parse_constant=refuse)


def _copy_images(src: Path, dst: Path, n: int) -> None:
    dst.mkdir(parents=True)
    for p in sorted(src.glob('*.png'))[:n]:
        (dst / p.name).write_bytes(p.read_bytes())


@pytest.fixture(scope='module')
def crfh_model(tiny_set, tmp_path_factory):
    out = tmp_path_factory.mktemp('models') / 'crfh_only'
    assert main(['train', str(tiny_set), '--out', str(out), '--every', '1', '--folds', '3', '--cues', 'crfh',
                 '--quiet']) == 0
    return out


def test_overlap_of_test_and_training_frames_is_warned(tiny_set, tiny_model, tmp_path, capsys):
    """Item 2: test frames that are training frames are counted in meta and warned about."""
    out = tmp_path / 'r.json'
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--every', '2', '--folds', '3',
                 '--cues', 'crfh', '--no-peers', '--json', str(out), '--quiet']) == 0
    err = capsys.readouterr().err
    assert 'warning: 12 of the 24 rated test frames are training frames of the model' in err
    assert _strict_json(out.read_text())['meta']['test_frames_in_training'] == 12
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--every', '1', '--folds', '3',
                 '--cues', 'crfh', '--no-peers', '--block-size', '4', '--train-blocks', '0', '--test-blocks', '1',
                 '--json', str(out), '--overwrite', '--quiet']) == 0
    assert 'warning' not in capsys.readouterr().err
    assert _strict_json(out.read_text())['meta']['test_frames_in_training'] == 0
    assert main(['evaluate', str(tiny_model), str(tiny_set), '--no-peers', '--quiet']) == 0
    assert 'warning: 24 of the 24 rated test frames are training frames' in capsys.readouterr().err


def test_summary_says_what_was_rated(tiny_set, tiny_model, tiny_bags, tmp_path, capsys):
    """Item 3: rated / not rated / skipped counts and the test set's own places."""
    mixed = tmp_path / 'mixed'
    _copy_images(tiny_set / 'room0', mixed / 'room0', 8)
    _copy_images(tiny_set / 'room1', mixed / 'lab', 2)
    capsys.readouterr()
    assert main(['evaluate', str(tiny_model), str(mixed), '--no-peers', '--quiet']) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first == ('10 test frames: 8 rated (1 place: room0 8), 2 not rated (places the model does not know: '
                     'lab 2); model places without test frames: room1, room2; 8 of the rated frames are training '
                     'frames')
    labels = tmp_path / 'labels.csv'
    labels.write_text('1,2,room0\n')                 # frames at 1, 1.2, ..., 5.6 s: only the first 5 labelled
    assert main(['evaluate', str(tiny_model), str(tiny_bags['mcap']), '--labels', str(labels), '--no-peers',
                 '--quiet']) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith('5 test frames: 5 rated (1 place: room0 5), 19 skipped while reading (no label 19); '
                            'model places without test frames: room1, room2'), first


def test_nothing_to_rate_fails_before_any_work(tiny_set, tiny_model, tmp_path, capsys, monkeypatch):
    """Item 4: an empty rated test set is one clear error, found before training or scoring."""
    import place_recognition.evaluation.experiment as experiment

    def started(*args, **kwargs):
        raise AssertionError('work started before the test set was checked')
    monkeypatch.setattr(experiment, 'score_dataset', started)
    monkeypatch.setattr(experiment, 'extract_features', started)
    capsys.readouterr()
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--block-size', '4',
                 '--train-blocks', '0', '--test-blocks', '99']) == 2
    assert capsys.readouterr().err == ('place-recognition: error: --test-blocks 99 selects no frames '
                                       '(with --block-size 4 the places have blocks 0..1)\n')
    unknown = tmp_path / 'unknown'
    _copy_images(tiny_set / 'room0', unknown / 'kitchen', 2)
    assert main(['evaluate', str(tiny_model), str(unknown)]) == 2
    assert capsys.readouterr().err == ('place-recognition: error: none of the 2 test frames is of a place the model '
                                       'knows: nothing to rate (test labels kitchen; model places room0, room1, '
                                       'room2)\n')
    assert main(['experiment', '--train', str(tiny_set), '--test', str(unknown)]) == 2
    assert 'nothing to rate' in capsys.readouterr().err


def test_classify_json_is_strict_and_negative_tau_is_accepted(tiny_set, tiny_model, capsys):
    """tau's infinities are the strings "inf" and "-inf" (strict JSON, and apart: they mean opposite
    things; null told neither), and `--tau -inf` needs no `=`."""
    image = str(sorted((tiny_set / 'room2').glob('*.png'))[0])
    capsys.readouterr()
    assert main(['classify', str(tiny_model), image, '--json', '--tau', 'inf']) == 0
    r = _strict_json(capsys.readouterr().out)
    assert r['tau'] == 'inf' and r['cues'] == ['crfh', 'sift']
    for tau, written in (('-inf', '-inf'), ('-1e3', -1000.0)):
        assert main(['classify', str(tiny_model), image, '--json', '--method', 'oao', '--tau', tau]) == 0
        r = _strict_json(capsys.readouterr().out)
        assert r['cues'] == ['crfh'] and r['confident'] is True and r['tau'] == written


def test_tau_minus_inf_still_sends_a_novel_frame_to_the_second_cue_as_docs_cli_says(tiny_set, tiny_model, tmp_path,
                                                                                    capsys):
    """At `--tau -inf` no frame is unsure, but a frame CRFH finds novel still gets SIFT (CRFH alone cannot call a
    frame unknown): docs/cli.md says so, not "never the second cue"."""
    novel = tmp_path / 'novel.png'
    cv2.imwrite(str(novel), _texture(3, 2, np.random.default_rng(3)))          # a place the model never saw
    known = str(sorted((tiny_set / 'room1').glob('*.png'))[0])
    capsys.readouterr()
    assert main(['classify', str(tiny_model), known, str(novel), '--json', '--method', 'oao', '--tau', '-inf']) == 0
    seen, new = (_strict_json(line) for line in capsys.readouterr().out.strip().splitlines())
    assert seen['cues'] == ['crfh'] and new['cues'] == ['crfh', 'sift'] and new['tau'] == '-inf'
    cli = ' '.join((Path(__file__).resolve().parents[2] / 'docs' / 'cli.md').read_text().split())
    sentence = cli[cli.index('`--tau -inf` ('):][:300]
    assert 'never the second cue' not in sentence and 'novel still gets the second cue' in sentence


def test_classify_stops_quietly_on_a_closed_pipe(tiny_set, tiny_model):
    """Item 6: `classify ... | head -1` ends without an error message (exit 141 = 128 + SIGPIPE)."""
    images = [str(p) for p in sorted((tiny_set / 'room0').glob('*.png'))] * 40
    proc = subprocess.Popen([sys.executable, '-m', 'place_recognition.cli', 'classify', str(tiny_model), *images],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()
    proc.stdout.close()                                # the reader goes away, as `head -1` does
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141
    assert first.startswith(images[0] + '\troom0\t')
    assert err == ''


def test_classify_goes_on_after_a_bad_image(tiny_set, tiny_model, tmp_path, capsys):
    """Item 7: a too-small image is reported (one line, named) and the next one is still classified; exit 1."""
    tiny = tmp_path / 'tiny.png'
    cv2.imwrite(str(tiny), np.full((20, 20, 3), 128, np.uint8))
    good = str(sorted((tiny_set / 'room1').glob('*.png'))[0])
    capsys.readouterr()
    assert main(['classify', str(tiny_model), str(tiny), good]) == 1
    out, err = capsys.readouterr()
    assert err.count('\n') == 1 and err.startswith(f'place-recognition: error: {tiny}: image of size 20x20')
    assert out.startswith(good + '\troom1\t') and out.count('\n') == 1


def test_output_paths_are_checked_before_any_work(tiny_set, tiny_model, tmp_path, capsys, monkeypatch):
    """Item 8 (and item 9's --save-model message): bad output paths fail before training or scoring."""
    import place_recognition.evaluation.experiment as experiment

    def started(*args, **kwargs):
        raise AssertionError('work started before the output paths were checked')
    monkeypatch.setattr(experiment, 'evaluate_model', started)
    monkeypatch.setattr(experiment, 'run_experiment', started)
    folder, file = tmp_path / 'folder', tmp_path / 'file.txt'
    folder.mkdir()
    file.write_text('keep me')
    listed = tmp_path / 'set.lst'
    listed.write_text(''.join(f'{p} {p.parent.name}\n' for p in sorted(tiny_set.glob('room*/*.png'))))
    model_copy, run_json = tmp_path / 'copy.json', tmp_path / 'run.json'
    model_copy.write_text((tiny_model / 'model.json').read_text())
    run_json.write_text('{"simulator_version": 1, "seed": 7}\n')
    notes, figures = tmp_path / 'notes.json', tmp_path / 'figures'
    notes.write_text('{"my": "notes"}\n')
    figures.mkdir()
    (figures / 'confusion.png').write_bytes(b'my own plot')
    (figures / 'report.md').write_text('# My notes\n')
    other_model, bag, linked = tmp_path / 'other_model', tmp_path / 'bag', tmp_path / 'linked'
    linked.mkdir()
    (linked / 'room1').symlink_to(tiny_set / 'room1')
    shutil.copytree(tiny_model, other_model)
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  version: 8\n')
    saved = {p: p.read_bytes() for p in (tiny_model / 'model.json', listed, model_copy, run_json, notes,
                                         figures / 'confusion.png', figures / 'report.md')}
    cases = [
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(folder), '--overwrite'],
         f'--json {folder}: is a folder; give a file name'),
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(file), '--overwrite'],
         f'--report {file}: exists and is not a folder'),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(file / 'r.json')],
         f'--json {file / "r.json"}: {file} is not a folder'),
        (['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--save-model', str(tiny_model)],
         f'--save-model {tiny_model}: already exists; remove it, choose another folder, or pass --overwrite'),
        (['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--save-model', str(file)],
         f'--save-model {file}: exists and is not a folder'),
        (['train', str(tiny_set), '--out', str(file)], f'--out {file}: exists and is not a folder'),
        (['train', str(tiny_set), '--out', str(tiny_set), '--overwrite'],
         f"--out {tiny_set}: is not a model folder (it holds 'room0')"),
        (['train', str(tiny_set), '--out', str(tmp_path), '--overwrite'], 'is not a model folder'),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(tmp_path / 'cx'), '--report', str(tmp_path / 'cx')],
         'the report would replace the JSON'),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(tmp_path / 'r' / 'report.md'),
          '--report', str(tmp_path / 'r')], 'the report would replace the JSON'),
        # --overwrite replaces a JSON file of results, never an input of the command nor another kind of file
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(tiny_model / 'model.json'), '--overwrite'],
         f"--json {tiny_model / 'model.json'}: would write into the model ({tiny_model}), which this command reads"),
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(tiny_model), '--overwrite'],
         f'--report {tiny_model}: would write over the model'),
        (['evaluate', str(tiny_model), str(listed), '--json', str(listed), '--overwrite'],
         f'--json {listed}: would write over the data set ({listed})'),
        (['experiment', '--train', str(tiny_set), '--test', str(listed), '--json', str(listed), '--overwrite'],
         f'--json {listed}: would write over --test'),
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(tiny_set), '--overwrite'],
         f'--report {tiny_set}: would write over the data set'),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(file), '--overwrite'],
         f'--json {file}: exists and is not a JSON file; --overwrite replaces only a JSON file of results'),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(model_copy), '--overwrite'],
         f"--json {model_copy}: exists and is a model's model.json"),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(run_json), '--overwrite'],
         f"--json {run_json}: exists and is a simulated run's run.json"),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(notes), '--overwrite'],
         f'--json {notes}: exists and is no results of this package'),
        # nothing among a data set's images (a plot in a place folder would become a frame of it), nor in a
        # model folder or a bag the command does not even read
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(tiny_set / 'room0'), '--overwrite'],
         f'--report {tiny_set / "room0"}: would put its plots among the images of the data set ({tiny_set})'),
        (['experiment', '--train', str(tiny_set), '--test', str(listed), '--report', str(tiny_set / 'new_place')],
         f'--report {tiny_set / "new_place"}: would put its plots among the images of --train ({tiny_set})'),
        (['evaluate', str(tiny_model), str(linked), '--report', str(tiny_set / 'room1' / 'r')],     # through a link
         f'--report {tiny_set / "room1" / "r"}: would put its plots among the images of the data set ({linked})'),
        (['experiment', '--train', str(tiny_set), '--test', str(listed), '--save-model', str(tmp_path / 'new'),
          '--report', str(tmp_path / 'new' / 'report')],
         f'--report {tmp_path / "new" / "report"}: would write into --save-model {tmp_path / "new"}'),
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(other_model)],
         f'--report {other_model}: would write into the model folder {other_model.resolve()}'),
        (['evaluate', str(tiny_model), str(tiny_set), '--json', str(bag / 'r.json')],
         f'--json {bag / "r.json"}: would write into the bag {bag.resolve()}'),
        # a --report folder holding files of the report's names that are not a report of the package's own
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(figures)],
         f'--report {figures / "report.md"} exists and {figures} holds no report of this package'),
        (['evaluate', str(tiny_model), str(tiny_set), '--report', str(figures), '--overwrite'],
         f'--report {figures / "report.md"} exists and {figures} holds no report of this package'),
    ]
    if Path('/proc/self').is_dir():     # Linux: /proc takes no new file, even for root (whom os.access tells yes)
        cases.append((['evaluate', str(tiny_model), str(tiny_set), '--json', '/proc/place-recognition.json'],
                      '--json /proc/place-recognition.json: /proc is not writable'))
    for argv, needle in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count('\n') == 1 and needle in err, (argv, err)
    assert not list(tmp_path.rglob('.place_recognition-probe-*'))
    assert file.read_text() == 'keep me'
    assert len(list(tiny_set.glob('room*/*.png'))) == 24 and sorted(other_model.iterdir()) == sorted(
        other_model / p.name for p in tiny_model.iterdir()) and [p.name for p in bag.iterdir()] == ['metadata.yaml']
    assert all(p.read_bytes() == data for p, data in saved.items())


def test_the_writability_probe_leaves_nothing_behind(tmp_path):
    """check_writable really makes (and removes) a file in the folder, and opens an existing file to append
    without changing it."""
    from place_recognition.cli.common import check_writable
    kept = tmp_path / 'kept.json'
    kept.write_text('{"score": 1}')
    check_writable(tmp_path / 'new' / 'result.json', '--json')
    check_writable(kept, '--json')
    assert sorted(p.name for p in tmp_path.iterdir()) == ['kept.json'] and kept.read_text() == '{"score": 1}'


def test_classify_a_folder_of_images(tiny_set, tiny_model, tmp_path, capsys):
    """Item 9: a folder argument classifies the images in it; an empty one is reported."""
    capsys.readouterr()
    assert main(['classify', str(tiny_model), str(tiny_set / 'room2')]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split('\t')[0] for line in lines] == [str(p) for p in sorted((tiny_set / 'room2').glob('*.png'))]
    (tmp_path / 'empty').mkdir()
    assert main(['classify', str(tiny_model), str(tmp_path / 'empty')]) == 1
    assert capsys.readouterr().err == f'place-recognition: error: {tmp_path / "empty"}: folder holds no image files\n'
    assert main(['crfh', str(tmp_path / 'empty')]) == 2
    assert 'is a folder, not an image file' in capsys.readouterr().err


def test_training_errors_name_the_place(tiny_set, tmp_path, capsys):
    """Item 10: a place with one training frame is named."""
    data = tmp_path / 'data'
    _copy_images(tiny_set / 'room0', data / 'room0', 4)
    _copy_images(tiny_set / 'room1', data / 'room1', 1)
    capsys.readouterr()
    assert main(['train', str(data), '--out', str(tmp_path / 'm'), '--every', '1']) == 2
    assert capsys.readouterr().err == ("place-recognition: error: place 'room1' has 1 training frame; every place "
                                       'needs at least two for cross-validation\n')


def test_one_cue_outputs_say_what_they_are(tiny_set, crfh_model, tmp_path, capsys):
    """Item 14: no empty cascade column, no '0% to SIFT' for a one-cue model, no '{}' for --no-peers."""
    sift_model = tmp_path / 'sift_only'
    assert main(['train', str(tiny_set), '--out', str(sift_model), '--every', '2', '--folds', '2', '--cues', 'sift',
                 '--quiet']) == 0
    capsys.readouterr()
    assert main(['bench', str(sift_model), str(tiny_set), '--frames', '3', '--no-peers', '--quiet']) == 0
    out = capsys.readouterr().out
    assert 'cascade (one cue: SIFT on every frame)' in out and 'to SIFT' not in out
    assert 'G-DAS' not in out and 'gdas' not in out
    out_json = tmp_path / 'e.json'
    assert main(['evaluate', str(crfh_model), str(tiny_set), '--no-peers', '--json', str(out_json), '--quiet']) == 0
    out = capsys.readouterr().out
    assert 'cascade' not in out and 'G-DAS' not in out
    assert _strict_json(out_json.read_text())['meta']['peers_trained_on'] == 'no peers (not asked for)'


def test_fractions_keep_one_decimal(tiny_set, tiny_model, tmp_path):
    """Item 14: 99.5 % is not printed as 100 %."""
    from place_recognition.cli.experiment import format_evaluation
    from place_recognition.evaluation.bench import format_bench
    out_json = tmp_path / 'b.json'
    assert main(['bench', str(tiny_model), str(tiny_set), '--frames', '2', '--no-peers', '--json', str(out_json),
                 '--quiet']) == 0
    b = _strict_json(out_json.read_text())
    b['cascade_second_cue_fraction'] = 0.995
    assert '(99.5% to SIFT)' in format_bench(b)
    assert main(['evaluate', str(tiny_model), str(tiny_set), '--no-peers', '--json', str(out_json), '--overwrite',
                 '--quiet']) == 0
    r = _strict_json(out_json.read_text())
    r['methods']['crfh']['oaa']['avg_class_rate'] = 0.9995
    r['cascade']['oaa']['at_gdas'].update(sift_fraction=0.995, compute_saving=0.0049)
    line = next(x for x in format_evaluation(r).splitlines() if x.startswith('oaa'))
    assert ' 100.0%' in line and '99.5%' in line and '0.5%)' in line


def test_unusable_method_is_marked_in_the_evaluation(tiny_set, tiny_model, tmp_path, capsys):
    """Item 1: a method training found unsound is refused by classify and marked in evaluate's output."""
    import shutil
    model = tmp_path / 'm'
    shutil.copytree(tiny_model, model)
    manifest = json.loads((model / 'model.json').read_text())
    manifest['training']['methods_unusable'] = {'moaa-oof': 'crfh: too few frames'}
    (model / 'model.json').write_text(json.dumps(manifest))
    image = str(sorted((tiny_set / 'room0').glob('*.png'))[0])
    capsys.readouterr()
    assert main(['classify', str(model), image, '--method', 'moaa-oof']) == 2
    assert capsys.readouterr().err == ('place-recognition: error: method moaa-oof is not usable with this model: '
                                       'crfh: too few frames\n')
    out_json = tmp_path / 'e.json'
    assert main(['evaluate', str(model), str(tiny_set), '--no-peers', '--json', str(out_json), '--quiet']) == 0
    out = capsys.readouterr().out.splitlines()
    assert next(x for x in out if x.startswith('moaa-oof ')).endswith('NOT USABLE with this model (see below)')
    assert 'moaa-oof: not usable with this model: crfh: too few frames' in out
    assert _strict_json(out_json.read_text())['methods_unusable'] == {'moaa-oof': 'crfh: too few frames'}


# --------------------------------------------------------------------------- unknown places, reliable, temporal
def test_classify_json_open_set_fields_and_temporal(tiny_set, tiny_model, tmp_path, capsys):
    images = sorted(str(p) for p in (tiny_set / 'room1').iterdir())[:4]
    black = tmp_path / 'black.png'
    cv2.imwrite(str(black), np.zeros((96, 128, 3), np.uint8))
    capsys.readouterr()
    assert main(['classify', str(tiny_model), *images, str(black), '--json']) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    for d in lines:
        assert {'uninformative', 'unknown', 'novelty', 'reliable', 'best_guess', 'quality'} <= set(d)
        assert 'filtered' not in d
    assert all(isinstance(d['novelty'], float) and isinstance(d['reliable'], bool) for d in lines)
    last = lines[-1]
    assert last['uninformative'] and last['unknown'] and last['label'] == 'unknown' and not last['confident']
    assert last['cues'] == ['crfh'] and 'dark' in last['quality']['reasons']
    assert main(['classify', str(tiny_model), *images, str(black), '--json', '--temporal', '--fps', '10']) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert all(set(d['filtered']) == {'label', 'posterior', 'unknown', 'reliable'} for d in lines)
    assert all(isinstance(d['filtered']['reliable'], bool) for d in lines)
    assert all(d['filtered']['unknown'] == (d['filtered']['label'] == 'unknown') for d in lines)
    assert lines[3]['filtered']['label'] == 'room1' and 0 < lines[3]['filtered']['posterior'] <= 1
    assert main(['classify', str(tiny_model), *images[:2], '--temporal']) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and all('filtered ' in line for line in out)
    assert main(['classify', str(tiny_model), str(black)]) == 0
    assert 'uninformative: dark' in capsys.readouterr().out


@pytest.mark.parametrize('argv, needle', [
    (['--precision', '1.5'], '--precision must be in (0, 1)'),
    (['--unknown-rate', '0.7'], '--unknown-rate must be in (0, 0.5)'),
    (['--fps', '0'], '--fps must be a positive number of frames per second from 0.001 to 10000, got 0'),
])
def test_train_calibration_options_checked(tiny_set, tmp_path, capsys, argv, needle):
    capsys.readouterr()
    assert main(['train', str(tiny_set), '--out', str(tmp_path / 'm'), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count('\n') == 1
    assert not (tmp_path / 'm').exists()


def test_classify_fps_needs_temporal(tiny_set, tiny_model, capsys):
    image = str(sorted((tiny_set / 'room0').iterdir())[0])
    capsys.readouterr()
    assert main(['classify', str(tiny_model), image, '--fps', '5']) == 2
    assert '--fps only applies with --temporal' in capsys.readouterr().err
    assert main(['classify', str(tiny_model), image, '--gate', '0.9']) == 2
    assert '--gate only applies with --temporal' in capsys.readouterr().err
    for bad in ('1.5', '-0.2', 'nan'):
        assert main(['classify', str(tiny_model), image, '--temporal', '--gate', bad]) == 2
        err = capsys.readouterr().err
        assert '--gate must be in (0, 1], or 0 for off, got' in err and err.count('\n') == 1


def test_classify_gate_needs_a_second_cue(tiny_set, tmp_path, capsys):
    one_cue = tmp_path / 'crfh-only'
    assert main(['train', str(tiny_set), '--out', str(one_cue), '--cues', 'crfh', '--every', '1', '--quiet',
                 '--other-building', 'none']) == 0
    image = str(sorted((tiny_set / 'room0').iterdir())[0])
    capsys.readouterr()
    assert main(['classify', str(one_cue), image, '--temporal', '--gate', '0.5']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'this model has one cue (crfh)' in err
    assert main(['classify', str(one_cue), image, '--temporal', '--gate', '0']) == 0


def test_classify_temporal_gate_skips_sift_on_a_run_of_one_place(tiny_set, tiny_model, capsys):
    """One room's frames in order, every frame unsure (--tau 1e9): after the first check the gate decides the
    frames the filter backs by CRFH alone, checking again at least every 2 s; --gate 0 turns it off, and
    so does --tau inf (every frame to SIFT)."""
    images = sorted(str(p) for p in (tiny_set / 'room1').iterdir())
    capsys.readouterr()
    argv = ['classify', str(tiny_model), *images, '--json', '--temporal', '--fps', '5', '--tau', '1e9']
    assert main(argv + ['--gate', '0.5']) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    gated = [any(f.startswith('temporal gate: prior') for f in d['flags']) for d in lines]
    assert not gated[0] and any(gated)
    assert all((d['cues'] == ['crfh']) == g for d, g in zip(lines, gated))
    checks = [i for i, g in enumerate(gated) if not g]
    assert max(np.diff(checks + [len(lines)])) <= 10            # 2 s at 5 fps
    assert main(argv + ['--gate', '0']) == 0
    off = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert all(d['cues'] == ['crfh', 'sift'] for d in off)
    assert main([a for a in argv if a != '--json'] + ['--gate', '0.5']) == 0      # the text lines say it too
    text = capsys.readouterr().out.splitlines()
    assert [('\tflags: temporal gate: prior >= 0.5' in line) for line in text] == gated
    inf = argv[:-1] + ['inf', '--gate', '0.5']                 # tau inf: every frame to SIFT, gate or not
    assert main(inf) == 0
    assert all(json.loads(line)['cues'] == ['crfh', 'sift'] for line in capsys.readouterr().out.splitlines())


def test_experiment_unknown_and_temporal(tiny_set, tmp_path, capsys):
    """room2 left out of training: its frames are the unknown set (a plain folder of images)."""
    train = tmp_path / 'train'
    for room in ('room0', 'room1'):
        shutil.copytree(tiny_set / room, train / room)
    out_json, report = tmp_path / 'open.json', tmp_path / 'report'
    assert main(['experiment', '--train', str(train), '--test', str(train), '--every', '1', '--folds', '3',
                 '--unknown', str(tiny_set / 'room2'), '--temporal', '--no-peers', '--precision', '0.95',
                 '--json', str(out_json), '--report', str(report), '--quiet']) == 0
    printed = capsys.readouterr().out
    assert 'open set (moaa)' in printed and 'temporal filter' in printed
    r = json.loads(out_json.read_text())
    o = r['open_set']
    assert o['n_unknown'] == 8 and 0 <= o['auroc'] <= 1
    assert 0 <= o['unknown_recall'] <= 1 and 0 <= o['known_false_unknown'] <= 1
    assert r['reliable']['target_precision'] == 0.95
    assert {'precision', 'coverage', 'target_precision'} <= set(r['reliable'])
    t = r['temporal']
    assert {'avg_class_rate', 'switches', 'true_switches', 'delay_frames_median'} <= set(t)
    g = t['gate']
    assert {'method', 'gate', 'at_model_gate', 'without', 'sweep'} <= set(g)
    for row in [g['at_model_gate'], g['without'], *g['sweep']]:
        assert {'gate', 'avg_class_rate', 'filtered_avg_class_rate', 'second_cue_fraction', 'gated_fraction',
                'compute_saving', 'harm', 'help'} <= set(row)
    assert g['without']['gated_fraction'] == 0 and 'temporal gate (moaa' in printed
    assert 'Temporal gate' in (report / 'report.md').read_text()
    assert t['true_switches'] == 1 and t['frames'] == 16 and t['then_unknown']['frames'] == 8
    assert (report / 'temporal.png').is_file() and (report / 'novelty.png').is_file()
    assert 'Knowing what it does not know' in (report / 'report.md').read_text()


def test_evaluate_temporal_needs_a_calibrated_model(tiny_set, tiny_model, tmp_path, capsys):
    legacy = tmp_path / 'legacy'
    shutil.copytree(tiny_model, legacy)
    manifest = json.loads((legacy / 'model.json').read_text())
    del manifest['calibration']
    (legacy / 'model.json').write_text(json.dumps(manifest))
    capsys.readouterr()
    assert main(['evaluate', str(legacy), str(tiny_set), '--temporal', '--no-peers']) == 2
    err = capsys.readouterr().err
    assert 'no temporal calibration' in err and err.count('\n') == 1
    image = str(sorted((tiny_set / 'room0').iterdir())[0])
    assert main(['classify', str(legacy), image, '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['novelty'] is None and d['reliable'] is None
    assert main(['classify', str(legacy), image, '--temporal']) == 2
    assert 'no temporal calibration' in capsys.readouterr().err


def test_train_workers_must_be_positive(tiny_set, tmp_path, capsys):
    assert main(['train', str(tiny_set), '--out', str(tmp_path / 'm'), '--workers', '0', '--quiet']) == 2
    assert '--workers must be >= 1' in capsys.readouterr().err
    assert not (tmp_path / 'm').exists()


# --------------------------------------------------------------------------- simulate and demo
@pytest.mark.parametrize('options, message', [
    (['--lighting', 'foggy', '--camera-height', '0.98', '--seed', '1'], 'unknown lighting'),
    (['--lighting', 'cloudy', '--camera-height', 'tall', '--seed', '1'], '--camera-height must be a number'),
    (['--lighting', 'cloudy', '--camera-height', '3.0', '--seed', '1'], 'camera height must be between'),
    (['--lighting', 'cloudy', '--camera-height', '-0.4', '--seed', '1'], 'camera height must be between'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '1.5'], '--seed must be a whole number'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '4294967296'],
     'seed must be a whole number from 0 to 2**32 - 1, got 4294967296'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '1', '--frames', '3'], 'frames must be'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '1', '--size', '640'],
     '--size must be WIDTHxHEIGHT'),
    (['--lighting', 'cloudy', '--camera-height', '0.98', '--seed', '1', '--size', '16x12'], 'camera size must be'),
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
            '--offline', '--out', str(out), '--quiet']
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert 'with the cascade in this process' in printed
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


@pytest.mark.parametrize('argv, needle', [
    (['crfh', ''], 'no image path given'),
    (['train', '__SET__', '--out', '__TMP__/m', '--seed', '-1'], '--seed must be a whole number from 0 to 2**32 - 1'),
    (['evaluate', '__MODEL__', '__SET__', '--json', ''], '--json needs a path, got an empty one'),
    (['replay', '__TMP__/no-bag', '--wait', 'nan'], '--wait must be from 0 to 3600 seconds'),
    (['simulate', '__TMP__/run', '--lighting', 'sunny', '--camera-height', '1', '--seed', '1',
      '--frames', '1000000000'], 'frames must be a whole number from 20'),
    (['demo', '--multifloor', '--out', '__TMP__/d'], '--out does not apply with --multifloor'),
    (['demo', '--multifloor', '--lighting', 'night'], '--lighting does not apply with --multifloor'),
    (['demo', '--multifloor', '--peers'], '--peers does not apply with --multifloor'),
    (['demo', '--model', '__MODEL__', '--out', '__TMP__/d', '--offline'],
     "knows none of the simulated office's places"),
    (['experiment', '--train', '__SET__', '--test', '__SET__', '--block-size', '0'], '--block-size must be >= 1'),
    (['train', '__SET__', '--every', 'abc'], "argument --every: invalid int value: 'abc'"),
    (['classify', '__MODEL__', 'x.png', '--method', 'bogus'], "invalid choice: 'bogus'"),
])
def test_user_mistakes_are_one_line_before_any_work(tiny_set, tiny_model, tmp_path, capsys, argv, needle):
    """Each mistake is one error line with exit code 2, and nothing is written."""
    argv = [a.replace('__SET__', str(tiny_set)).replace('__MODEL__', str(tiny_model)).replace('__TMP__', str(tmp_path))
            for a in argv]
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as e:         # argparse's own errors exit from inside parse_args
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count('\n') == 1, err
    assert list(tmp_path.iterdir()) == []


def test_train_on_a_bag_with_a_csv_counted_from_its_start(tiny_set, tmp_path, capsys):
    """A wall-clock stamped bag and a CSV counted from its first frame: one error line naming both ranges and
    --labels-relative; with --labels-relative it trains. Overlapping intervals with different labels: refused."""
    from place_recognition.data.bags import export_bag
    from place_recognition.data.load import load_dataset
    bag = tmp_path / 'robot_bag'
    export_bag(load_dataset(str(tiny_set)), str(bag), t0=1_712_000_000.0)    # 24 frames at 5 fps: 0..4.6 s
    labels = tmp_path / 'labels.csv'
    labels.write_text('0,1.6,room0\n1.6,3.2,room1\n3.2,4.8,room2\n')
    out = tmp_path / 'model'
    capsys.readouterr()
    assert main(['train', str(bag), '--labels', str(labels), '--out', str(out), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'the CSV spans 0.000..4.800 s, the frames are stamped ' \
        '1712000000.000..1712000004.600 s; if the CSV counts from the bag\'s first frame, pass --labels-relative' in err
    assert not out.exists()
    assert main(['train', str(bag), '--labels', str(labels), '--labels-relative', '--out', str(out), '--every', '1',
                 '--folds', '2', '--cues', 'crfh', '--quiet']) == 0
    assert 'trained on 24 of 24 frames (3 places)' in capsys.readouterr().out
    labels.write_text('0,2,room0\n1.6,3.2,room1\n')
    assert main(['train', str(bag), '--labels', str(labels), '--labels-relative', '--out', str(tmp_path / 'm2'),
                 '--quiet']) == 2
    assert f'{labels}:2 [1.6, 3.2) room1 overlaps {labels}:1 [0, 2) room0' in capsys.readouterr().err
    # a gap in the CSV drops its frames: a room missing from the model is said, and recorded in model.json
    labels.write_text('0,1.6,room0\n1.6,3.2,room1\n')
    assert main(['train', str(bag), '--labels', str(labels), '--labels-relative', '--out', str(tmp_path / 'm3'),
                 '--every', '1', '--folds', '2', '--cues', 'crfh', '--quiet']) == 0
    out = capsys.readouterr().out
    assert f'note: 8 frame(s) of {bag} skipped while reading (no label 8); not trained on' in out, out
    assert 'trained on 16 of 16 frames (2 places)' in out
    assert json.loads((tmp_path / 'm3' / 'model.json').read_text())['training']['skipped_while_reading'] == \
        {'no label': 8}


def test_classify_text_line_shows_a_resize_as_a_note_not_a_flag(tiny_set, tiny_model, tmp_path, capsys):
    """A frame of twice the training width is decided after a resize: the text line says so as a note."""
    image = cv2.imread(str(sorted((tiny_set / 'room0').glob('*.png'))[0]))
    big = tmp_path / 'big.png'
    cv2.imwrite(str(big), cv2.resize(image, None, fx=2, fy=2))
    assert main(['classify', str(tiny_model), str(big)]) == 0
    line = capsys.readouterr().out.strip()
    assert '\tnotes: resized ' in line and 'flags: resized' not in line


def test_train_calibrates_with_the_rendered_other_building_unless_told_otherwise(tiny_set, tiny_model, tmp_path,
                                                                                  capsys, monkeypatch):
    facts = json.loads((tiny_model / 'model.json').read_text())['training']['calibration']
    assert facts['unknown_frames'] == {'other building': 60, 'place left out': 24}      # the default: simulated
    out = tmp_path / 'none'
    assert main(['train', str(tiny_set), '--out', str(out), '--every', '1', '--folds', '3', '--quiet',
                 '--other-building', 'none']) == 0
    facts = json.loads((out / 'model.json').read_text())['training']['calibration']
    assert facts['unknown_frames'] == {'place left out': 24}
    assert facts['novelty_choice']['rule'].startswith('asked for')
    # frames of another building given as a folder of images (labels ignored)
    other = tmp_path / 'elsewhere'
    other.mkdir()
    rng = np.random.default_rng(9)
    for k in range(5):
        cv2.imwrite(str(other / f'{k}.png'), rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    out = tmp_path / 'given'
    assert main(['train', str(tiny_set), '--out', str(out), '--every', '1', '--folds', '3', '--quiet',
                 '--other-building', str(other)]) == 0
    training = json.loads((out / 'model.json').read_text())['training']
    assert training['calibration']['unknown_frames'] == {'other building': 5, 'place left out': 24}
    assert training['other_building'] == {'frames': 5, 'from': str(other)}
    assert json.loads((tiny_model / 'model.json').read_text())['training']['other_building']['from'] == \
        'simulated office (rendered into the cache)'
    # the training set (or frames of it) as its own other building: refused before any work
    part = tmp_path / 'part'
    shutil.copytree(tiny_set / 'room1', part / 'room1')
    (part / 'room1' / 'extra').symlink_to(tiny_set / 'room0')          # a link into the training set's room0
    for given, first in ((tiny_set, ''), (tiny_set / 'room0', tiny_set / 'room0'), (part, part / 'room1' / 'extra')):
        assert main(['train', str(tiny_set), '--out', str(tmp_path / 'self'), '--every', '1', '--quiet',
                     '--other-building', str(given)]) == 2
        err = capsys.readouterr().err
        assert 'the other building holds' in err and 'file(s) of the training set (the first: ' in err, err
        assert str(first) in err and not (tmp_path / 'self').exists()
    # experiment refuses it before extracting any feature
    import place_recognition.evaluation.experiment as experiment

    def extracting(*args, **kwargs):
        raise AssertionError('features extracted before the other building was checked')
    monkeypatch.setattr(experiment, 'extract_features', extracting)
    assert main(['experiment', '--train', str(tiny_set), '--test', str(tiny_set), '--other-building',
                 str(tiny_set / 'room2'), '--quiet']) == 2
    assert 'the other building holds 8 file(s) of the training set' in capsys.readouterr().err


def test_a_simulator_run_is_not_its_own_other_building(tiny_set, tmp_path):
    run = tmp_path / 'sim'
    shutil.copytree(tiny_set, run)
    (run / 'run.json').write_text(json.dumps({'simulator_version': 1}))
    out = tmp_path / 'model'
    assert main(['train', str(run), '--out', str(out), '--every', '1', '--folds', '3', '--quiet']) == 0
    facts = json.loads((out / 'model.json').read_text())['training']['calibration']
    assert facts['unknown_frames'] == {'place left out': 24}


def test_the_reliable_lines_say_the_unknown_frames_flagged_only_where_there_were_unknown_frames():
    from place_recognition.cli.experiment import format_open_set
    unknown = {'n_unknown': 10, 'unknown_flagged': 0.1, 'precision_with_unknown': 0.9}
    per_frame = {'calibrated': True, 'method': 'moaa', 'target_precision': 0.99, 'precision': 0.98, 'coverage': 0.5}
    temporal = {'method': 'moaa', 'avg_class_rate': 0.9, 'raw_avg_class_rate': 0.8, 'switches': 3, 'raw_switches': 5,
                'true_switches': 3, 'delay_frames_median': 2, 'reliable': {'threshold': 0.999, 'precision': 1.0,
                                                                         'coverage': 0.4, **unknown}}
    lines = format_open_set({'reliable': {**per_frame, **unknown}, 'temporal': temporal})
    assert lines[0] == ('reliable per frame (moaa, target 99.0%): precision 98.0%, coverage 50.0%; unknown frames '
                        'flagged 10.0%, precision counting them 90.0%')
    assert lines[-1] == ('filtered reliable (posterior >= 0.999): precision 100.0%, coverage 40.0%; unknown frames '
                         'flagged 10.0%, precision counting them 90.0%')
    assert format_open_set({'reliable': per_frame})[0].endswith('coverage 50.0%')


def test_replay_publishes_a_compressed_bag_where_place_node_listens_for_it():
    from place_recognition.cli.replay import default_publish_topic
    assert default_publish_topic('sensor_msgs/msg/CompressedImage') == 'image/compressed'
    assert default_publish_topic('sensor_msgs/msg/Image') == 'image'
