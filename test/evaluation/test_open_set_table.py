"""scripts/open_set_table.py: the figures it reads off an evaluation, and the tables it writes into the docs."""
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def script(project_script):
    return project_script('open_set_table')


def _score(value, frames=900):
    return {'score': value, 'frames': frames}


def _result(**open_set):
    return {'default_method': 'moaa', 'n_known': 400,
            'methods': {'gdas': {'moaa': {'avg_class_rate': 0.9}}},
            'cascade': {'moaa': {'at_model_tau': {'avg_class_rate': 0.88}}},
            'temporal': {'raw_avg_class_rate': 0.86, 'avg_class_rate': 0.91, 'delay_frames_median': 2.0,
                         'filtered_unknown_fraction': 0.01,
                         'unknown_in_test': {'filtered_unknown_fraction': 0.5},
                         'reliable': {'threshold': 0.999, 'precision': 0.995, 'coverage': 0.55, 'n_unknown': 100,
                                      'unknown_flagged': 0.01, 'precision_with_unknown': 0.99},
                         'imageclef': {'filtered': _score(500.5), 'filtered_refrain_unless_reliable': _score(200),
                                       'filtered_without_open_set': _score(150)}},
            'open_set': {'n_unknown': 100, 'unknown_recall': 0.7, 'known_false_unknown': 0.02, 'auroc': 0.955,
                         'imageclef': {'with_open_set': _score(300), 'without_open_set': _score(-50),
                                       'with_open_set_refrain_unless_reliable': _score(20)}, **open_set},
            'reliable': {'precision': 0.985, 'coverage': 0.61, 'n_unknown': 100, 'unknown_flagged': 0.0,
                         'precision_with_unknown': 0.98}}


def test_row_reads_each_figure_from_its_place(script):
    r = script.row(_result(), 'a set', 'rooms')
    assert (r['gdas'], r['per_frame'], r['open_set'], r['filtered']) == (0.9, 0.88, 0.86, 0.91)
    assert r['open_set_cost'] == pytest.approx(0.02) and r['filter_gain'] == pytest.approx(0.03)
    assert (r['reliable_precision'], r['reliable_precision_known'], r['reliable_coverage']) == (0.98, 0.985, 0.61)
    assert (r['filtered_reliable_precision'], r['filtered_reliable_coverage']) == (0.99, 0.55)
    assert (r['unknown_recall'], r['known_false_unknown'], r['auroc']) == (0.7, 0.02, 0.955)
    assert (r['filtered_unknown_recall'], r['filtered_known_unknown']) == (0.5, 0.01) and r['n_unknown'] == 100
    assert (r['imageclef'], r['imageclef_without'], r['imageclef_refrain']) == (300, -50, 20)
    assert (r['imageclef_filtered'], r['imageclef_filtered_refrain'], r['imageclef_frames']) == (500.5, 200, 900)
    assert r['imageclef_filtered_without'] == 150
    text = script.table([r, script.row(_result(auroc=None, unknown_recall=None), 'b set', 'none')])
    assert ('| a set | 400 | 100: rooms | 90.0 % | 88.0 % | 86.0 % (-2.0) | 91.0 % (+3.0) | 70.0 % / 50.0 % | '
            '2.0 % / 1.0 % | 0.955 |') in text
    assert ('| a set | 98.0 % / 61.0 % / 0.0 % | 99.0 % / 55.0 % / 1.0 % | 300 / -50 / 20 | 500.5 / 150 / 200 | 900 |'
            in text)
    assert '| b set | 400 | 100: none | 90.0 % | 88.0 % | 86.0 % (-2.0) | 91.0 % (+3.0) | – / 50.0 % |' in text


def test_the_docs_hold_each_pair_of_table_markers_once():
    text = (ROOT / 'docs' / 'open-set.md').read_text()
    source = (ROOT / 'scripts' / 'open_set_table.py').read_text()
    assert "BEGIN.replace('table', f'table{key}')" in source
    for key in ('', '-simple'):
        begin, end = f'<!-- open-set-table{key}: begin -->', f'<!-- open-set-table{key}: end -->'
        assert text.count(begin) == 1 and text.count(end) == 1
        assert text.index(begin) < text.index(end)
    assert 'make open-set-table' in text
