"""bench: frame selection by blocks, support-vector counts, the compared model's block, clear errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from place_recognition.cli import main
from place_recognition.evaluation.bench import format_bench, run_bench


@pytest.fixture(scope='module')
def saved_model(synth_model, tmp_path_factory):
    return synth_model.save(tmp_path_factory.mktemp('bench') / 'model')


def test_run_bench_reports_support_vectors_and_classify_ratios(synth_model, synth_dataset):
    b = run_bench(synth_model, synth_dataset, max_frames=3, peers=False)
    assert b['support_vectors'] == {c.name: len(c.support_bank) for c in synth_model.cues}
    for c in synth_model.cues:
        ratio = b['ratios'][f'{c.name}_classify_over_extract']
        stages = b['stages_ms']
        assert ratio == pytest.approx(stages[f'{c.name}_classify']['mean'] / stages[f'{c.name}_extract']['mean'])
    text = format_bench(b)
    assert 'support vectors: crfh' in text and 'crfh_classify_over_extract' in text


def test_bench_cli_leaves_out_training_blocks_and_benches_the_compared_model(saved_model, synth_dataset, tmp_path,
                                                                             capsys):
    root = synth_dataset.root
    out = tmp_path / 'bench.json'
    # 10 frames per place, blocks of 4: blocks 0, 1, 2 (2 frames); --train-blocks 0 leaves 6 frames per place.
    assert main(['bench', str(saved_model), root, '--train-blocks', '0', '--block-size', '4', '--no-peers',
                 '--compare-model', str(saved_model), '--json', str(out), '--quiet']) == 0
    b = json.loads(out.read_text())
    assert b['frames'] == 18 and b['selection']['frames'] == 18 and b['selection']['of'] == 30
    assert b['selection']['train_blocks'] == [0] and b['selection']['block_size'] == 4
    assert b['compare']['frames'] == 18 and b['compare']['model'] == str(saved_model)
    assert b['compare']['support_vectors'] == b['support_vectors']
    assert main(['bench', str(saved_model), root, '--train-blocks', '0', '--block-size', '4', '--no-peers',
                 '--frames', '5', '--json', str(out), '--overwrite', '--quiet']) == 0
    b = json.loads(out.read_text())          # the blocks select 18 frames, the first 5 are timed
    assert b['frames'] == 5 and b['selection']['frames'] == 18 and b['selection']['timed'] == 5
    assert 'compared model' in capsys.readouterr().out
    assert main(['bench', str(saved_model), root, '--test-blocks', '2', '--block-size', '4', '--no-peers',
                 '--json', str(out), '--overwrite', '--quiet']) == 0
    b = json.loads(out.read_text())
    assert b['frames'] == 6 and 'compare' not in b
    blocks = synth_dataset.blocks(4)
    assert np.sum(blocks == 2) == 6


@pytest.mark.parametrize('args, message', [
    (['--train-blocks', '0,1', '--test-blocks', '1'], 'share blocks [1]'),
    (['--test-blocks', '7'], 'no frames left to benchmark'),
    (['--train-blocks', 'x'], 'comma-separated integers'),
    (['--block-size', '0', '--test-blocks', '1'], '--block-size must be >= 1'),
])
def test_bench_cli_block_errors_are_one_line(saved_model, synth_dataset, capsys, args, message):
    assert main(['bench', str(saved_model), synth_dataset.root, '--no-peers', '--quiet'] + args) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith('place-recognition: error:') and len(err.strip().splitlines()) == 1


def test_bench_cli_missing_compared_model_is_a_clear_error(saved_model, synth_dataset, tmp_path, capsys):
    assert main(['bench', str(saved_model), synth_dataset.root, '--compare-model', str(tmp_path / 'nope'),
                 '--quiet']) == 2
    assert 'no such model folder' in capsys.readouterr().err


def test_bench_times_the_cascade_with_the_models_temporal_gate(synth_model, synth_dataset):
    saved = dict(synth_model.calibration.gate)
    try:
        synth_model.calibration.gate = {m: None for m in saved}
        assert 'gated_cascade' not in run_bench(synth_model, synth_dataset, max_frames=4, peers=False)
        synth_model.calibration.gate = {m: 0.5 for m in saved}
        b = run_bench(synth_model, synth_dataset, max_frames=12, peers=False)   # room after room, in order
    finally:
        synth_model.calibration.gate = saved
    g = b['gated_cascade']
    assert g['gate'] == 0.5 and 0 <= g['second_cue_fraction'] <= b['cascade_second_cue_fraction']
    assert b['ratios']['gated_cascade_over_gdas'] == pytest.approx(g['ms']['mean'] / b['gdas_every_frame_ms']['mean'])
    assert 'gated 0.5 (' in format_bench(b)
