#!/usr/bin/env python3
"""Render the open-set test sets and rebuild the table of docs/open-set.md (`make open-set-table`).

Figures: docs/open-set.md, section "Over every set the project can make or holds".

The simulated sets are rendered (once; an existing folder is reused) into build/open-set/ and rated
with the bundled model models/default (trained on a simulated cloudy run, seed 1). The multifloor
frames of ../shared are both another building for that model and, split into blocks, the held-out
test of a multifloor model trained here (blocks 0,2,4,6,8, every 5th frame; test blocks 1,3,5,7,9),
for which the simulated same-light set is the other building. Every threshold comes from the models'
own training frames (their calibration); nothing here looks at a test label before rating.

    python scripts/open_set_table.py [--shared ../shared] [--out build/open-set] [--no-docs]

Writes OUT/table.json (every figure, and each set's full evaluation in OUT/<set>.json) and replaces
the table between the markers in docs/open-set.md. The decision values of every scored set are kept in
OUT/scored/ under the SHA-256 of the model's arrays (the SVMs; not the calibration), so a rerun after a
change of calibration only re-rates (`--rescore` scores again). Takes about half an hour on a 2-core machine
(rendering about 3400 frames and scoring about 5400 with both cues).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')     # the same numbers run to run
os.environ.setdefault('OMP_NUM_THREADS', '1')

# name, lighting, camera height, seed, frames, rooms entered besides the five places, what it is
SIM_SETS = [
    ('sim-cloudy-seed2', 'cloudy', 0.98, 2, 500, (), 'simulated same light (cloudy, seed 2)'),
    ('sim-sunny-seed7', 'sunny', 0.98, 7, 500, (), 'simulated sunny (seed 7)'),
    ('sim-night-seed3', 'night', 0.98, 3, 500, (), 'simulated night (seed 3)'),
    ('sim-cloudy-0.36-seed4', 'cloudy', 0.36, 4, 500, (), 'simulated camera at 36 cm (cloudy, seed 4)'),
    ('sim-extended-cloudy-seed5', 'cloudy', 0.98, 5, 900, 'extended', 'unknown-room drive (cloudy, seed 5)'),
]
SAME_LIGHT = 'sim-cloudy-seed2'
BEGIN, END = '<!-- open-set-table: begin -->', '<!-- open-set-table: end -->'
START = time.perf_counter()


def say(text: str) -> None:
    print(f'[{time.perf_counter() - START:7.0f} s] {text}', flush=True)


RESCORE = False


def model_key(model_dir: Path) -> str:
    """SHA-256 (16 hex digits) of a saved model's arrays: what the decision values depend on."""
    import hashlib
    h = hashlib.sha256()
    for f in sorted(Path(model_dir).glob('*.npz')):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]


def cached(out: Path, model_dir: Path, name: str, score):
    """The ScoredSet `name` of this model from OUT/scored/, else score() (and keep it there)."""
    import pickle
    path = out / 'scored' / f'{model_key(model_dir)}-{name}.pkl'
    if path.is_file() and not RESCORE:
        say(f'{name}: decision values of {path.name} reused')
        with open(path, 'rb') as f:
            return pickle.load(f)
    scored = score()
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'wb') as f:
        pickle.dump(scored, f)
    return scored


def render(out: Path) -> dict:
    from place_recognition.simulation import visit_list, write_run
    paths = {}
    for k, (name, light, height, seed, frames, tour, _) in enumerate(SIM_SETS, 1):
        folder = out / name
        if (folder / 'places.lst').is_file():
            say(f'set {k}/{len(SIM_SETS)} {name}: already rendered')
        else:
            say(f'set {k}/{len(SIM_SETS)} {name}: rendering {frames} frames')
            write_run(folder, light, height, seed, frames, progress=True,
                      visit=visit_list(tour or None))
        paths[name] = folder / 'places.lst'
    return paths


def row(result: dict, what: str, unknown_kind: str) -> dict:
    """The table's figures from one evaluation (`evaluate_scored` with temporal)."""
    method = result['default_method']
    t, o, r = result['temporal'], result['open_set'], result['reliable']
    return {'set': what, 'unknown': unknown_kind, 'method': method, 'n_known': result['n_known'],
            'n_unknown': o['n_unknown'],
            'gdas': result['methods']['gdas'][method]['avg_class_rate'],
            'per_frame': result['cascade'][method]['at_model_tau']['avg_class_rate'],
            'open_set': t['raw_avg_class_rate'], 'filtered': t['avg_class_rate'],
            'reliable_precision': r['precision'], 'reliable_coverage': r['coverage'],
            'unknown_recall': o['unknown_recall'], 'known_false_unknown': o['known_false_unknown'],
            'auroc': o['auroc'], 'delay_median': t['delay_frames_median'],
            'filtered_unknown_in_test': (t.get('unknown_in_test') or {}).get('filtered_unknown_fraction')}


def evaluate(model, scored, unknown, meta: dict, out: Path, name: str) -> dict:
    from place_recognition.evaluation.results import evaluate_scored
    result = evaluate_scored(model, scored, meta=meta, unknown_scored=unknown, temporal=True)
    (out / f'{name}.json').write_text(json.dumps(result) + '\n')
    return result


def simulated_rows(paths: dict, multifloor: Path | None, out: Path) -> list[dict]:
    from place_recognition.data.load import load_dataset, load_unlabelled
    from place_recognition.evaluation.experiment import score_unknown
    from place_recognition.evaluation.scoring import score_dataset
    from place_recognition.model.place_model import PlaceModel
    model_dir = ROOT / 'models' / 'default'
    model = PlaceModel.load(model_dir)
    say('bundled model models/default loaded')
    other = None
    if multifloor is not None:
        say(f'scoring the other building for the bundled model: {multifloor}')
        other = cached(out, model_dir, 'multifloor-unknown',
                       lambda: score_unknown(model, load_unlabelled(str(multifloor)), progress=True))
    rows = []
    for name, *_, what in SIM_SETS:
        say(f'scoring {name} with the bundled model')
        scored = cached(out, model_dir, name,
                        lambda path=paths[name]: score_dataset(model, load_dataset(str(path)), progress=True))
        entered = name.startswith('sim-extended')
        unknown = None if entered else other
        kind = 'rooms it enters beyond the five places' if entered else \
            ('another building (multifloor, 1000 frames)' if other is not None else 'none')
        result = evaluate(model, scored, unknown, {'test': str(paths[name]), 'unknown': kind}, out, name)
        rows.append(row(result, what, kind))
        say(f'{name}: {_line(rows[-1])}')
    return rows


def multifloor_row(multifloor: Path, same_light: Path, out: Path) -> dict:
    from place_recognition.data.load import load_dataset, load_unlabelled
    from place_recognition.evaluation.experiment import score_unknown
    from place_recognition.evaluation.scoring import score_dataset
    from place_recognition.training.train import TrainingOptions, train_model
    data = load_dataset(str(multifloor))
    train_set, test_set = data.select_blocks([0, 2, 4, 6, 8]), data.select_blocks([1, 3, 5, 7, 9])
    options = TrainingOptions(cues=('crfh', 'sift'), every=5, folds=5, seed=0, default_method='moaa', progress=True)
    say('training the multifloor model on blocks 0,2,4,6,8 (every 5th frame)')
    model = train_model(train_set, options, sequence=train_set)
    model.save(out / 'multifloor-model', overwrite=True)
    say('scoring the multifloor test blocks 1,3,5,7,9 and the simulated office with the multifloor model')
    model_dir = out / 'multifloor-model'
    scored = cached(out, model_dir, 'multifloor-test', lambda: score_dataset(model, test_set, progress=True))
    unknown = cached(out, model_dir, 'sim-same-light-unknown',
                     lambda: score_unknown(model, load_unlabelled(str(same_light)), progress=True))
    kind = 'another building (the simulated same-light set, 500 frames)'
    result = evaluate(model, scored, unknown, {'test': f'{multifloor} blocks 1,3,5,7,9', 'unknown': kind},
                      out, 'multifloor-heldout')
    r = row(result, 'multifloor held-out blocks (train 0,2,4,6,8, test 1,3,5,7,9)', kind)
    say(f'multifloor: {_line(r)}')
    return r


def _pct(v) -> str:
    return '–' if v is None else f'{100 * v:.1f} %'


def _line(r: dict) -> str:
    return (f"per frame {_pct(r['per_frame'])}, open set {_pct(r['open_set'])}, filtered {_pct(r['filtered'])}, "
            f"reliable {_pct(r['reliable_precision'])} at {_pct(r['reliable_coverage'])}, unknown recall "
            f"{_pct(r['unknown_recall'])}, known decided unknown {_pct(r['known_false_unknown'])}, AUROC "
            f"{'–' if r['auroc'] is None else format(r['auroc'], '.3f')}")


def table(rows: list[dict]) -> str:
    head = ('| set | known frames | unknown frames | G-DAS | per frame | with open-set rules | filtered | '
            '`reliable` precision / coverage | unknown recall | known decided unknown | AUROC |\n'
            '|---|--:|---|--:|--:|--:|--:|--:|--:|--:|--:|\n')
    lines = []
    for r in rows:
        auroc = '–' if r['auroc'] is None else f"{r['auroc']:.3f}"
        lines.append(f"| {r['set']} | {r['n_known']} | {r['n_unknown']}: {r['unknown']} | {_pct(r['gdas'])} | "
                     f"{_pct(r['per_frame'])} | {_pct(r['open_set'])} | {_pct(r['filtered'])} | "
                     f"{_pct(r['reliable_precision'])} / {_pct(r['reliable_coverage'])} | "
                     f"{_pct(r['unknown_recall'])} | "
                     f"{_pct(r['known_false_unknown'])} | {auroc} |")
    return head + '\n'.join(lines) + '\n'


def write_docs(text: str) -> None:
    doc = ROOT / 'docs' / 'open-set.md'
    s = doc.read_text()
    if BEGIN not in s or END not in s:
        raise SystemExit(f'{doc}: the table markers {BEGIN} / {END} are missing')
    a, b = s.index(BEGIN) + len(BEGIN), s.index(END)
    doc.write_text(s[:a] + '\n' + text + s[b:])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--shared', default=str(ROOT.parent / 'shared'), help='the shared folder (default ../shared)')
    p.add_argument('--out', default=str(ROOT / 'build' / 'open-set'), help='rendered sets and results')
    p.add_argument('--no-docs', action='store_true', help='do not rewrite the table in docs/open-set.md')
    p.add_argument('--rescore', action='store_true', help='score every set again (ignore OUT/scored/)')
    args = p.parse_args(argv)
    global RESCORE
    RESCORE = args.rescore
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    multifloor = Path(args.shared) / 'data' / 'multifloor' / 'places.lst'
    if not multifloor.is_file():
        say(f'{multifloor}: not found; the multifloor rows and the other-building figures are left out')
        multifloor = None
    paths = render(out)
    rows = simulated_rows(paths, multifloor, out)
    if multifloor is not None:
        rows.append(multifloor_row(multifloor, paths[SAME_LIGHT], out))
    (out / 'table.json').write_text(json.dumps(rows, indent=1) + '\n')
    text = table(rows)
    print(text)
    if not args.no_docs:
        write_docs(text)
        say('docs/open-set.md: table rewritten')
    say(f'done; every figure in {out / "table.json"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
