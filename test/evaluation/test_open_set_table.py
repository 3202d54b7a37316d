"""scripts/open_set_table.py: the figures it reads off an evaluation, and the table it writes into the docs."""
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def script(project_script):
    return project_script('open_set_table')


def _result(**open_set):
    return {'default_method': 'moaa', 'n_known': 400,
            'methods': {'gdas': {'moaa': {'avg_class_rate': 0.9}}},
            'cascade': {'moaa': {'at_model_tau': {'avg_class_rate': 0.88}}},
            'temporal': {'raw_avg_class_rate': 0.86, 'avg_class_rate': 0.91, 'delay_frames_median': 2.0,
                         'unknown_in_test': {'filtered_unknown_fraction': 0.5}},
            'open_set': {'n_unknown': 100, 'unknown_recall': 0.7, 'known_false_unknown': 0.02, 'auroc': 0.955,
                         **open_set},
            'reliable': {'precision': 0.985, 'coverage': 0.61}}


def test_row_reads_each_figure_from_its_place(script):
    r = script.row(_result(), 'a set', 'rooms')
    assert (r['gdas'], r['per_frame'], r['open_set'], r['filtered']) == (0.9, 0.88, 0.86, 0.91)
    assert (r['reliable_precision'], r['reliable_coverage']) == (0.985, 0.61)
    assert (r['unknown_recall'], r['known_false_unknown'], r['auroc']) == (0.7, 0.02, 0.955)
    assert r['filtered_unknown_in_test'] == 0.5 and r['n_unknown'] == 100
    line = script.table([r, script.row(_result(auroc=None, unknown_recall=None), 'b set', 'none')])
    assert ('| a set | 400 | 100: rooms | 90.0 % | 88.0 % | 86.0 % | 91.0 % | 98.5 % / 61.0 % | 70.0 % | 2.0 % '
            '| 0.955 |') in line
    assert line.rstrip().endswith('| – | 2.0 % | – |')


def test_the_docs_hold_the_table_markers_once():
    text = (ROOT / 'docs' / 'open-set.md').read_text()
    source = (ROOT / 'scripts' / 'open_set_table.py').read_text()
    for marker in ('<!-- open-set-table: begin -->', '<!-- open-set-table: end -->'):
        assert text.count(marker) == 1 and marker in source
    assert text.index('<!-- open-set-table: begin -->') < text.index('<!-- open-set-table: end -->')
    assert 'make open-set-table' in text
