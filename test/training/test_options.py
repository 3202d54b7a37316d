"""TrainingOptions checks every field when it is made (before any work), and the CLI names its option."""
import numpy as np
import pytest

from place_recognition.cli import main
from place_recognition.training.train import InvalidOption, TrainingOptions


@pytest.mark.parametrize('field, value, message', [
    ('every', 0, 'every must be >= 1, got 0'),
    ('every', 2.5, 'every must be >= 1, got 2.5'),
    ('every', True, 'every must be >= 1, got True'),
    ('folds', 1, 'folds must be >= 2, got 1'),
    ('unknown_rate', 0.5, 'unknown_rate must be in (0, 0.5), got 0.5'),
    ('unknown_rate', float('nan'), 'unknown_rate must be in (0, 0.5), got nan'),
    ('target_precision', 1.0, 'target_precision must be in (0, 1), got 1.0'),
    ('target_precision', '0.9', "target_precision must be in (0, 1), got 0.9"),
    ('fps', 0, 'fps must be a positive number of frames per second from 0.001 to 10000, got 0'),
    ('fps', 'fast', "fps must be a positive number of frames per second, got 'fast'"),
    ('seed', -1, 'seed must be a whole number from 0 to 2**32 - 1, got -1'),
    ('seed', 2 ** 32, 'seed must be a whole number from 0 to 2**32 - 1, got 4294967296'),
    ('workers', 0, 'workers must be >= 1, got 0'),
    ('default_method', 'best', "default_method must be one of "),
    ('C_grid', (), 'C_grid must be a non-empty sequence of positive finite numbers, got ()'),
    ('C_grid', (1.0, -1.0), 'C_grid must be a non-empty sequence of positive finite numbers'),
    ('C_grid', (1.0, np.inf), 'C_grid must be a non-empty sequence of positive finite numbers'),
    ('C_grid', 10.0, 'C_grid must be a non-empty sequence of positive finite numbers, got 10.0'),
    ('cue_configs', {'gist': {}}, 'cue_configs must map cue names (crfh, sift) to dicts'),
    ('cue_configs', {'crfh': {'bogus': 1}}, 'cue_configs crfh: '),
    ('progress', 'yes', "progress must be True or False, got 'yes'"),
])
def test_each_bad_field_is_an_invalid_option(field, value, message):
    with pytest.raises(InvalidOption) as caught:
        TrainingOptions(**{field: value})
    assert str(caught.value).startswith(message) and '\n' not in str(caught.value)
    assert caught.value.name == field and isinstance(caught.value, ValueError)


@pytest.mark.parametrize('cues, message', [
    ((), 'no cues given (expected e.g. crfh,sift)'),
    ('', 'no cues given (expected e.g. crfh,sift)'),
    (('crfh', 'gist'), "unknown cue 'gist' (expected one of crfh, sift)"),
    ('crfh,gist', "unknown cue 'gist' (expected one of crfh, sift)"),
    (('crfh', 'crfh'), 'cue listed twice'),
    ({'crfh': 1}.keys(), None),
])
def test_cues_are_checked_as_a_sequence_or_as_text(cues, message):
    if message is None:
        assert TrainingOptions(cues=cues).cues == ('crfh',)
        return
    with pytest.raises(ValueError, match=message.replace('(', r'\(').replace(')', r'\)')):
        TrainingOptions(cues=cues)


def test_a_bad_cue_option_is_refused_when_the_options_are_made():
    with pytest.raises(ValueError, match="unknown filter 'Lzz'"):
        TrainingOptions(cues=('crfh',), cue_configs={'crfh': {'descriptor': 'Lzz(8,28)'}})
    # a cue not trained on is not built: its options are not the training's business
    assert TrainingOptions(cues=('sift',), cue_configs={'crfh': {'descriptor': 'Lzz(8,28)'}}).cues == ('sift',)


def test_good_options_are_kept_and_normalised():
    opt = TrainingOptions(cues='crfh, sift', every=np.int64(3), C_grid=[1, 10], fps=10, workers=None)
    assert opt.cues == ('crfh', 'sift') and opt.every == 3 and opt.C_grid == (1.0, 10.0) and opt.fps == 10.0
    assert TrainingOptions().workers == 1


@pytest.mark.parametrize('option, message', [
    (['--every', '0'], '--every must be >= 1, got 0'),
    (['--folds', '1'], '--folds must be >= 2, got 1'),
    (['--unknown-rate', '0.7'], '--unknown-rate must be in (0, 0.5), got 0.7'),
    (['--precision', '1.5'], '--precision must be in (0, 1), got 1.5'),
    (['--fps', '0'], '--fps must be a positive number of frames per second from 0.001 to 10000, got 0.0'),
    (['--seed', '-1'], '--seed must be a whole number from 0 to 2**32 - 1, got -1'),
    (['--workers', '0'], '--workers must be >= 1, got 0'),
    (['--cues', 'crfh,gist'], "unknown cue 'gist' (expected one of crfh, sift)"),
    (['--every', '0', '--folds', '1', '--seed', '-1'], '--every must be >= 1, got 0'),     # the first, as before
])
@pytest.mark.parametrize('command', ['train', 'experiment'])
def test_the_cli_message_names_the_option(command, option, message, tmp_path, capsys):
    """The object's check, the CLI's words: one line, exit code 2, before the data set is even read."""
    missing = str(tmp_path / 'no-such-set')
    argv = (['train', missing, '--out', str(tmp_path / 'm')] if command == 'train'
            else ['experiment', '--train', missing, '--test', missing])
    assert main(argv + option) == 2
    assert capsys.readouterr().err == f'place-recognition: error: {message}\n'
    assert not (tmp_path / 'm').exists()
