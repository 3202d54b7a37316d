# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: today's table from the cached rows, through the package's own evaluation."""
import sys, json
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent)); sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parents[1]))
from scored import *
import open_set_table as T
from place_recognition.evaluation.results import evaluate_scored
from place_recognition.data.dataset import place_positions

SIM = [(n, w) for n, *_, w in T.SIM_SETS]

def multifloor_test_mask():
    f = Feats('multifloor')
    pos = place_positions(f.labels)
    return np.isin(pos // 25, [1, 3, 5, 7, 9])

def table_rows(model_sim='bundled', model_mf='mf100', verbose=True):
    rows = []
    other = scored_set(model_sim, 'multifloor', unknown=True)
    for name, what in SIM:
        s = scored_set(model_sim, name)
        unk = None if name.startswith('sim-extended') else other
        res = evaluate_scored(model(model_sim), s, unknown_scored=unk, temporal=True)
        rows.append(T.row(res, what, 'x'))
        if verbose: print(T._line(rows[-1]), flush=True)
    s = scored_set(model_mf, 'multifloor', mask=multifloor_test_mask())
    unk = scored_set(model_mf, 'sim-cloudy-seed2', unknown=True)
    res = evaluate_scored(model(model_mf), s, unknown_scored=unk, temporal=True)
    rows.append(T.row(res, 'multifloor', 'x'))
    if verbose: print(T._line(rows[-1]))
    return rows

if __name__ == '__main__':
    table_rows(*sys.argv[1:])
