"""`place-recognition update` (cli/update.py): a model updated with a run, and the refusals."""
from __future__ import annotations

import argparse
import json

import pytest

from place_recognition.cli import update
from place_recognition.cli.common import UsageError
from place_recognition.model.place_model import PlaceModel


def _run(argv):
    parser = argparse.ArgumentParser(prog='place-recognition')
    update.add_parser(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope='module')
def crfh_model(synth_dataset, tmp_path_factory):
    from place_recognition.training.train import TrainingOptions, train_model
    known = [i for i, label in enumerate(synth_dataset.labels) if label != 'gamma']
    model = train_model(synth_dataset.subset(known), TrainingOptions(cues=('crfh',), every=1, folds=3))
    return model.save(tmp_path_factory.mktemp('cli-update') / 'model')


def test_update_writes_a_new_model_and_leaves_the_old_one(crfh_model, synth_dataset, tmp_path, capsys):
    before = (crfh_model / 'model.json').read_text()
    out = tmp_path / 'new'
    assert _run(['update', str(crfh_model), synth_dataset.root, '--out', str(out), '--every', '1', '--folds', '3',
                 '--budget', '12', '--quiet']) == 0
    text = capsys.readouterr().out
    assert 'new places: gamma' in text and 'after reduction' in text and f'saved {out}' in text
    # the run holds the model's own alpha and beta frames: said, and left out
    assert 'note: 20 frame(s) of the run are frames the model was trained on; left out' in text
    assert 'with 10 of 30 frames' in text
    assert (crfh_model / 'model.json').read_text() == before
    model = PlaceModel.load(out)
    assert model.places == ['alpha', 'beta', 'gamma'] and len(model.cues[0].svm.support_) <= 12
    history = json.loads((out / 'model.json').read_text())['history']
    assert [h['reduction'] for h in history] == ['none', 'approximate']
    assert history[1]['support_vectors']['crfh']['after'] <= 12 < history[1]['support_vectors']['crfh']['before']


def test_update_refuses_to_overwrite(crfh_model, synth_dataset, tmp_path):
    with pytest.raises(ValueError, match='is the model being updated'):
        _run(['update', str(crfh_model), synth_dataset.root, '--out', str(crfh_model), '--overwrite'])
    (tmp_path / 'taken').mkdir()
    (tmp_path / 'taken' / 'notes.txt').write_text('mine')
    with pytest.raises(UsageError, match='already exists'):
        _run(['update', str(crfh_model), synth_dataset.root, '--out', str(tmp_path / 'taken')])
    with pytest.raises(UsageError, match='not a model folder'):
        _run(['update', str(crfh_model), synth_dataset.root, '--out', str(tmp_path / 'taken'), '--overwrite'])
    assert (tmp_path / 'taken' / 'notes.txt').read_text() == 'mine'


@pytest.mark.parametrize('extra, message', [
    (['--budget', 'ten'], '--budget must be a whole number'),
    (['--budget', '5', '--reduce', 'exact'], 'not both'),
    (['--reduce', 'approximate'], '--reduce approximate needs a budget'),
    (['--every', '0'], '--every must be >= 1'),
])
def test_update_refuses_bad_options_before_any_work(crfh_model, synth_dataset, tmp_path, extra, message):
    with pytest.raises(ValueError, match=message):
        _run(['update', str(crfh_model), synth_dataset.root, '--out', str(tmp_path / 'x')] + extra)
    assert not (tmp_path / 'x').exists()


def test_update_names_a_missing_model(synth_dataset, tmp_path):
    with pytest.raises(ValueError, match='no such model folder'):
        _run(['update', str(tmp_path / 'nothing'), synth_dataset.root, '--out', str(tmp_path / 'x')])
