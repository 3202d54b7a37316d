"""Progress of long loops: tqdm on a terminal, short lines in a log, nothing with --quiet."""
import io

import pytest

from place_recognition.cli import main
from place_recognition.util import progress as progress_module
from place_recognition.util.progress import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_log_lines_when_not_a_terminal():
    log = io.StringIO()
    assert list(progress(range(7), desc='scoring frames', unit='frame', interval=0, stream=log)) == list(range(7))
    lines = log.getvalue().splitlines()
    assert lines[0].startswith('scoring frames: 1/7 frames (14.3 %), ')
    assert 'about' in lines[0] and 's left' in lines[0]
    assert lines[-1].startswith('scoring frames: 7 frames done in ')
    assert '\r' not in log.getvalue()                 # no bar redrawn with carriage returns in a log


def test_short_loops_stay_silent_and_quiet_prints_nothing():
    log = io.StringIO()
    assert list(progress(range(5), desc='x', interval=3600, stream=log)) == list(range(5))
    assert log.getvalue() == ''
    log = _Terminal()
    assert list(progress(range(5), desc='x', enabled=False, stream=log)) == list(range(5))
    assert log.getvalue() == ''


def test_bar_on_a_terminal():
    log = _Terminal()
    assert list(progress(range(5), desc='extracting', unit='frame', stream=log)) == list(range(5))
    assert 'extracting' in log.getvalue() and '5/5' in log.getvalue()


def test_unknown_total():
    log = io.StringIO()
    list(progress(iter(range(3)), desc='reading', unit='frame', interval=0, stream=log))
    assert log.getvalue().splitlines()[0] == 'reading: 1 frames, 0 s elapsed'


def test_cli_prints_progress_lines_to_a_log(tmp_path, monkeypatch, capsys, synth_dataset):
    """train writes progress lines although stderr is not a terminal (pytest captures it); --quiet silences it."""
    monkeypatch.setattr(progress_module, 'INTERVAL_S', 0.0)
    root = synth_dataset.root
    assert main(['train', root, '--out', str(tmp_path / 'm'), '--every', '1', '--folds', '3', '--cues', 'crfh']) == 0
    err = capsys.readouterr().err
    assert 'extracting features: 1/30 frames' in err and 'cross-validating crfh:' in err
    assert main(['train', root, '--out', str(tmp_path / 'q'), '--every', '1', '--folds', '3', '--cues', 'crfh',
                 '--quiet']) == 0
    assert capsys.readouterr().err == ''


@pytest.mark.parametrize('command', ['evaluate', 'bench', 'export-bag'])
def test_every_long_command_shows_progress(command, tmp_path, monkeypatch, capsys, synth_dataset, synth_model):
    monkeypatch.setattr(progress_module, 'INTERVAL_S', 0.0)
    model = tmp_path / 'model'
    synth_model.save(model)
    root = synth_dataset.root
    argv = {'evaluate': ['evaluate', str(model), root, '--no-peers'],
            'bench': ['bench', str(model), root, '--frames', '3', '--no-peers'],
            'export-bag': ['export-bag', root, str(tmp_path / 'bag')]}[command]
    assert main(argv) == 0
    err = capsys.readouterr().err
    desc = {'evaluate': 'scoring frames', 'bench': 'benchmarking', 'export-bag': 'writing bag'}[command]
    assert f'{desc}: 1/' in err, err
