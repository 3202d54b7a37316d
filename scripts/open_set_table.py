#!/usr/bin/env python3
"""Render the open-set test sets and rebuild the table of docs/open-set.md (`make open-set-table`).

Figures: docs/open-set.md, section "Over every set the project can make or holds".

The simulated sets are rendered (once; an existing folder is reused) into build/open-set/ and rated
with the bundled model models/default (trained on a simulated cloudy run, seed 1): drives through the five
places and drives that also enter rooms the model never saw (SIM_SETS). The multifloor frames of ../shared
are both another building for that model and, split into blocks, the held-out test of two multifloor
models trained here (blocks 0,2,4,6,8, every 5th frame: 100 frames, rated on blocks 1,3,5,7,9; and the
other way round), for which the simulated same-light set is the other building; a small model of the
simulated office (every 10th frame of the bundled model's training run: 106 frames) is rated on the
same-light sets with the multifloor frames as the other building. Each model is rated twice: with the
package's default rules (the multifloor models calibrated with the rendered other building, as `train`
does by default) and with the simpler rules `SIMPLE` (the same SVMs, recalibrated). Then the validation
sets (VALIDATION_SETS, rendered after the package's defaults were chosen on the sets above) are rated with
the default rules. Every threshold comes from the models' own training frames (their calibration); nothing
here looks at a test label before rating.

    python scripts/open_set_table.py [--shared ../shared] [--out build/open-set] [--no-docs] [--no-validation]
                                     [--rescore] [--curve SLOPE,CENTRE]

Writes OUT/table.json (every figure, and each set's full evaluation in OUT/<set>.json) and replaces
the tables between the markers in docs/open-set.md. The decision values of every scored set are kept in
OUT/scored/ under the SHA-256 of the model's arrays (the SVMs; not the calibration), so a rerun after a
change of calibration only re-rates (`--rescore` scores again). The first run takes about an hour and three
quarters on a 2-core machine (rendering about 61000 frames and scoring them with both cues).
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

# name, lighting, camera height, seed, frames (None: the drive's own length), rooms entered besides the five
# places (a tour name or a comma-separated list of rooms), what it is
SIM_SETS = [
    ('sim-cloudy-seed2', 'cloudy', 0.98, 2, 500, (), 'simulated same light (cloudy, seed 2)'),
    ('sim-sunny-seed7', 'sunny', 0.98, 7, 500, (), 'simulated sunny (seed 7)'),
    ('sim-sunny-seed9', 'sunny', 0.98, 9, 500, (), 'simulated sunny (seed 9)'),
    ('sim-night-seed3', 'night', 0.98, 3, 500, (), 'simulated night (seed 3)'),
    ('sim-cloudy-0.36-seed4', 'cloudy', 0.36, 4, 500, (), 'simulated camera at 36 cm (cloudy, seed 4)'),
    ('sim-cloudy-0.36-seed8', 'cloudy', 0.36, 8, 500, (), 'simulated camera at 36 cm (cloudy, seed 8)'),
    ('sim-extended-cloudy-seed5', 'cloudy', 0.98, 5, 900, 'extended', 'unknown-room drive (cloudy, seed 5)'),
    ('sim-extended-cloudy-seed6', 'cloudy', 0.98, 6, 900, 'extended', 'unknown-room drive (cloudy, seed 6)'),
    ('sim-extended-sunny-seed11', 'sunny', 0.98, 11, 900, 'extended', 'unknown-room drive (sunny, seed 11)'),
    ('sim-cloudy-seed25', 'cloudy', 0.98, 25, 500, (), 'simulated same light (cloudy, seed 25)'),
    ('sim-visit-cloudy-seed21', 'cloudy', 0.98, 21, None, 'office_south_2,storage',
     'drive into office south 2 and storage (cloudy, seed 21)'),
    ('sim-visit-sunny-seed22', 'sunny', 0.98, 22, None, 'office_south_1,office_south_2,meeting',
     'drive into office south 1, office south 2 and meeting (sunny, seed 22)'),
    ('sim-extended-night-seed23', 'night', 0.98, 23, 900, 'extended', 'unknown-room drive (night, seed 23)'),
    ('sim-visit-cloudy-0.36-seed24', 'cloudy', 0.36, 24, None, 'office_south_2,office_south_3',
     'drive into office south 2 and 3 (camera at 36 cm, cloudy, seed 24)'),
    ('sim-cloudy-seed37', 'cloudy', 0.98, 37, 500, (), 'simulated same light (cloudy, seed 37)'),
    ('sim-night-seed36', 'night', 0.98, 36, 500, (), 'simulated night (seed 36)'),
    ('sim-visit-cloudy-seed31', 'cloudy', 0.98, 31, None, 'office_south_2,office_south_3',
     'drive into office south 2 and 3 (cloudy, seed 31)'),
    ('sim-extended-sunny-seed32', 'sunny', 0.98, 32, 900, 'extended', 'unknown-room drive (sunny, seed 32)'),
    ('sim-visit-night-seed33', 'night', 0.98, 33, None, 'office_south_2,meeting',
     'drive into office south 2 and meeting (night, seed 33)'),
    ('sim-extended-cloudy-0.36-seed34', 'cloudy', 0.36, 34, 900, 'extended',
     'unknown-room drive (camera at 36 cm, cloudy, seed 34)'),
    ('sim-visit-sunny-0.36-seed35', 'sunny', 0.36, 35, None, 'storage,office_south_1',
     'drive into storage and office south 1 (camera at 36 cm, sunny, seed 35)'),
]
# sets that chose nothing: rendered and rated only after the package's defaults were fixed on the sets above
# (other seeds and routes, every unknown room in one drive), to show whether those defaults hold beyond the
# table that chose them
VALIDATION_SETS = [
    ('sim-cloudy-seed47', 'cloudy', 0.98, 47, 500, (), 'simulated same light (cloudy, seed 47)'),
    ('sim-sunny-seed46', 'sunny', 0.98, 46, 500, (), 'simulated sunny (seed 46)'),
    ('sim-visit-sunny-seed41', 'sunny', 0.98, 41, None, 'office_south_2,office_south_3,storage',
     'drive into office south 2, office south 3 and storage (sunny, seed 41)'),
    ('sim-visit-night-seed42', 'night', 0.98, 42, None, 'office_south_1,office_south_3',
     'drive into office south 1 and 3 (night, seed 42)'),
    ('sim-visit-cloudy-0.36-seed43', 'cloudy', 0.36, 43, None, 'office_south_2,meeting',
     'drive into office south 2 and meeting (camera at 36 cm, cloudy, seed 43)'),
    ('sim-extended-cloudy-seed44', 'cloudy', 0.98, 44, 900, 'extended', 'unknown-room drive (cloudy, seed 44)'),
    ('sim-visit-cloudy-seed45', 'cloudy', 0.98, 45, None,
     'office_south_1,office_south_2,office_south_3,storage,meeting',
     'drive into all five unknown rooms (cloudy, seed 45)'),
    # rendered after the one-cue factor of the per-frame decision was fixed (the sets above chose it too); their
    # 36 cm drives showed the filtered `reliable` vouching in an unknown room, and the quiet time was chosen on them
    ('sim-visit-cloudy-0.36-seed51', 'cloudy', 0.36, 51, None, 'office_south_1,storage',
     'drive into office south 1 and storage (camera at 36 cm, cloudy, seed 51)'),
    ('sim-visit-sunny-0.36-seed52', 'sunny', 0.36, 52, None, 'office_south_3,meeting',
     'drive into office south 3 and meeting (camera at 36 cm, sunny, seed 52)'),
    ('sim-extended-sunny-seed53', 'sunny', 0.98, 53, 900, 'extended', 'unknown-room drive (sunny, seed 53)'),
    ('sim-visit-night-seed54', 'night', 0.98, 54, None, 'office_south_2,storage',
     'drive into office south 2 and storage (night, seed 54)'),
    ('sim-cloudy-0.36-seed55', 'cloudy', 0.36, 55, 500, (), 'simulated camera at 36 cm (cloudy, seed 55)'),
    ('sim-night-seed56', 'night', 0.98, 56, 500, (), 'simulated night (seed 56)'),
    # rendered after the quiet time was fixed: they chose nothing
    ('sim-visit-cloudy-0.36-seed61', 'cloudy', 0.36, 61, None, 'office_south_2,meeting',
     'drive into office south 2 and meeting (camera at 36 cm, cloudy, seed 61)'),
    ('sim-visit-sunny-0.36-seed62', 'sunny', 0.36, 62, None, 'office_south_1,office_south_3',
     'drive into office south 1 and 3 (camera at 36 cm, sunny, seed 62)'),
    ('sim-extended-cloudy-0.36-seed63', 'cloudy', 0.36, 63, 900, 'extended',
     'unknown-room drive (camera at 36 cm, cloudy, seed 63)'),
    ('sim-visit-night-seed64', 'night', 0.98, 64, None, 'office_south_3,storage',
     'drive into office south 3 and storage (night, seed 64)'),
    ('sim-sunny-0.36-seed65', 'sunny', 0.36, 65, 500, (), 'simulated camera at 36 cm (sunny, seed 65)'),
    ('sim-night-seed66', 'night', 0.98, 66, 500, (), 'simulated night (seed 66)'),
    # rendered after a steady time of the posterior was chosen on the sets above; their 36 cm sunny drive showed
    # it failing (a frame of an unknown room flagged), and the familiar conditions were chosen with them in view
    ('sim-visit-cloudy-0.36-seed71', 'cloudy', 0.36, 71, None, 'office_south_1,office_south_3',
     'drive into office south 1 and 3 (camera at 36 cm, cloudy, seed 71)'),
    ('sim-visit-sunny-0.36-seed72', 'sunny', 0.36, 72, None, 'office_south_2,storage',
     'drive into office south 2 and storage (camera at 36 cm, sunny, seed 72)'),
    ('sim-extended-sunny-0.36-seed73', 'sunny', 0.36, 73, 900, 'extended',
     'unknown-room drive (camera at 36 cm, sunny, seed 73)'),
    ('sim-visit-night-seed74', 'night', 0.98, 74, None, 'office_south_1,meeting',
     'drive into office south 1 and meeting (night, seed 74)'),
    ('sim-visit-sunny-seed75', 'sunny', 0.98, 75, None, 'storage,meeting',
     'drive into storage and meeting (sunny, seed 75)'),
    ('sim-extended-cloudy-seed76', 'cloudy', 0.98, 76, 900, 'extended', 'unknown-room drive (cloudy, seed 76)'),
    ('sim-visit-cloudy-0.36-seed77', 'cloudy', 0.36, 77, None, 'storage,meeting',
     'drive into storage and meeting (camera at 36 cm, cloudy, seed 77)'),
    ('sim-cloudy-0.36-seed78', 'cloudy', 0.36, 78, 500, (), 'simulated camera at 36 cm (cloudy, seed 78)'),
    # rendered after the familiar conditions were fixed: they chose nothing
    ('sim-visit-sunny-0.36-seed81', 'sunny', 0.36, 81, None, 'office_south_1,storage',
     'drive into office south 1 and storage (camera at 36 cm, sunny, seed 81)'),
    ('sim-visit-sunny-0.36-seed82', 'sunny', 0.36, 82, None, 'office_south_3,meeting',
     'drive into office south 3 and meeting (camera at 36 cm, sunny, seed 82)'),
    ('sim-visit-cloudy-0.36-seed83', 'cloudy', 0.36, 83, None, 'office_south_2,office_south_3',
     'drive into office south 2 and 3 (camera at 36 cm, cloudy, seed 83)'),
    ('sim-extended-cloudy-0.36-seed84', 'cloudy', 0.36, 84, 900, 'extended',
     'unknown-room drive (camera at 36 cm, cloudy, seed 84)'),
    ('sim-visit-night-seed85', 'night', 0.98, 85, None, 'office_south_2,storage',
     'drive into office south 2 and storage (night, seed 85)'),
    ('sim-visit-night-seed86', 'night', 0.98, 86, None, 'office_south_3,meeting',
     'drive into office south 3 and meeting (night, seed 86)'),
    ('sim-visit-sunny-seed87', 'sunny', 0.98, 87, None, 'office_south_1,office_south_2',
     'drive into office south 1 and 2 (sunny, seed 87)'),
    ('sim-sunny-0.36-seed88', 'sunny', 0.36, 88, 500, (), 'simulated camera at 36 cm (sunny, seed 88)'),
]
SAME_LIGHT = 'sim-cloudy-seed2'
SAME_LIGHT_MORE = ('sim-cloudy-seed25', 'sim-cloudy-seed37')   # the small office model's other sets
VALIDATION_SAME_LIGHT = 'sim-cloudy-seed47'
BEGIN, END = '<!-- open-set-table: begin -->', '<!-- open-set-table: end -->'
MODEL_RUN = 'sim-cloudy-0.98-seed1'          # the bundled model's training run (`make model`)
# the simpler rules: one novelty rule (min, deciding every frame by its combined novelty) at 1 % of held-out
# frames, no place left out, no other building, the fixed blur threshold, the point precision for the per-frame
# `reliable`, the step of the exceed rates in the filter, no filtered `reliable`
SIMPLE = {'unknown_rate': 0.01,
          'rules': {'left_out': False, 'sharpness': None, 'margin': 0.0, 'self_margin': 0.0, 'novelty_curve': None,
                    'filtered_posterior': None, 'bound_confidence': 0.0, 'first_far': None}}
START = time.perf_counter()


def say(text: str) -> None:
    print(f'[{time.perf_counter() - START:7.0f} s] {text}', flush=True)


RESCORE = False


def model_key(model_dir: Path) -> str:
    """SHA-256 (16 hex digits) of a saved model's arrays and image-quality thresholds: what the decision values
    and the uninformative flags of a scored set depend on."""
    import hashlib
    h = hashlib.sha256()
    for f in sorted(Path(model_dir).glob('*.npz')):
        h.update(f.name.encode() + f.read_bytes())
    quality = json.loads((Path(model_dir) / 'model.json').read_text()).get('calibration', {}).get('quality')
    h.update(json.dumps(quality, sort_keys=True).encode())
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


def _visit(rooms) -> tuple:
    from place_recognition.simulation import visit_list
    from place_recognition.simulation.path import TOURS
    return visit_list(rooms) if rooms in TOURS else visit_list(None, rooms or ())


def render(out: Path, sets=None) -> dict:
    from place_recognition.simulation import write_run
    paths = {}
    sets = SIM_SETS + VALIDATION_SETS if sets is None else sets
    for k, (name, light, height, seed, frames, tour, _) in enumerate(sets, 1):
        folder = out / name
        if (folder / 'places.lst').is_file():
            say(f'set {k}/{len(sets)} {name}: already rendered')
        else:
            say(f"set {k}/{len(sets)} {name}: rendering {frames or 'its'} frames")
            write_run(folder, light, height, seed, frames, progress=True, visit=_visit(tour))
        paths[name] = folder / 'places.lst'
    folder = out / MODEL_RUN            # the bundled model's training run, as `make model` renders it
    if not (folder / 'places.lst').is_file():
        say(f'{MODEL_RUN}: rendering the bundled model\'s training run')
        write_run(folder, 'cloudy', 0.98, 1, None, progress=True)
    paths[MODEL_RUN] = folder / 'places.lst'
    return paths


def row(result: dict, what: str, unknown_kind: str) -> dict:
    """The table's figures from one evaluation (`evaluate_scored` with temporal)."""
    method = result['default_method']
    t, o, r = result['temporal'], result['open_set'], result['reliable']
    tr = t.get('reliable') or {}
    tu = t.get('then_unknown') or t.get('unknown_in_test') or {}
    clef, tclef = o.get('imageclef') or {}, t.get('imageclef') or {}
    score = lambda d: None if not d else d['score']       # noqa: E731
    per_frame = result['cascade'][method]['at_model_tau']['avg_class_rate']
    return {'set': what, 'unknown': unknown_kind, 'method': method, 'n_known': result['n_known'],
            'n_unknown': o['n_unknown'],
            'gdas': result['methods']['gdas'][method]['avg_class_rate'],
            'per_frame': per_frame, 'open_set': t['raw_avg_class_rate'], 'filtered': t['avg_class_rate'],
            'open_set_cost': per_frame - t['raw_avg_class_rate'], 'filter_gain': t['avg_class_rate'] - per_frame,
            'reliable_precision': r['precision_with_unknown'] if r.get('n_unknown') else r['precision'],
            'reliable_precision_known': r['precision'], 'reliable_coverage': r['coverage'],
            'reliable_unknown_flagged': r.get('unknown_flagged'),
            'filtered_reliable_precision': tr.get('precision_with_unknown') if tr.get('n_unknown')
            else tr.get('precision'),
            'filtered_reliable_coverage': tr.get('coverage') if tr.get('threshold') is not None else None,
            'filtered_reliable_unknown_flagged': tr.get('unknown_flagged') if tr.get('threshold') is not None else None,
            'unknown_recall': o['unknown_recall'], 'known_false_unknown': o['known_false_unknown'],
            'filtered_unknown_recall': tu.get('filtered_unknown_fraction'),
            'filtered_known_unknown': t['filtered_unknown_fraction'],
            'auroc': o['auroc'], 'delay_median': t['delay_frames_median'],
            'imageclef': score(clef.get('with_open_set')), 'imageclef_without': score(clef.get('without_open_set')),
            'imageclef_refrain': score(clef.get('with_open_set_refrain_unless_reliable')),
            'imageclef_filtered': score(tclef.get('filtered')),
            'imageclef_filtered_without': score(tclef.get('filtered_without_open_set')),
            'imageclef_filtered_refrain': score(tclef.get('filtered_refrain_unless_reliable')),
            'imageclef_frames': (clef.get('with_open_set') or {}).get('frames')}


def evaluate(model, scored, unknown, meta: dict, out: Path, name: str) -> dict:
    from place_recognition.evaluation.results import evaluate_scored
    result = evaluate_scored(model, scored, meta=meta, unknown_scored=unknown, temporal=True)
    (out / f'{name}.json').write_text(json.dumps(result) + '\n')
    return result


CURVE = None          # --curve: the filter's novelty curve of the 'curve' rules


def train(dataset, sequence, every: int, out_dir: Path, rules: str, other=None):
    """A model of `dataset` with the default rules ('default'), `SIMPLE` ('simple') or the default ones with the
    --curve novelty curve ('curve'), saved to out_dir."""
    from place_recognition.training.train import TrainingOptions, train_model
    if rules == 'curve':
        model = train_model(dataset, TrainingOptions(cues=('crfh', 'sift'), every=every, folds=5, seed=0,
                                                     default_method='moaa', progress=True),
                            sequence=sequence, other_building=other, rules={'novelty_curve': CURVE})
        model.save(out_dir, overwrite=True)
        return model
    extra = {} if rules == 'default' else SIMPLE
    options = TrainingOptions(cues=('crfh', 'sift'), every=every, folds=5, seed=0, default_method='moaa',
                              progress=True, **({'unknown_rate': extra['unknown_rate']} if extra else {}))
    model = train_model(dataset, options, sequence=sequence, other_building=None if extra else other,
                        rules=extra.get('rules'))
    model.save(out_dir, overwrite=True)
    return model


def simulated_rows(paths: dict, multifloor: Path | None, out: Path, rules: str, sets=None) -> list[dict]:
    from place_recognition.data.load import load_dataset, load_unlabelled
    from place_recognition.evaluation.experiment import score_unknown
    from place_recognition.evaluation.scoring import score_dataset
    from place_recognition.model.place_model import PlaceModel
    if rules == 'default':
        model_dir = ROOT / 'models' / 'default'
        model = PlaceModel.load(model_dir)
        say('bundled model models/default loaded')
    else:
        model_dir = out / f'bundled-{rules}-model'
        say(f'the bundled model with the {rules} rules: trained again on its training run')
        data = load_dataset(str(paths[MODEL_RUN]))
        model = train(data, data, 5, model_dir, rules)
    other = None
    if multifloor is not None:
        say(f'scoring the other building for the bundled model: {multifloor}')
        other = cached(out, model_dir, 'multifloor-unknown',
                       lambda: score_unknown(model, load_unlabelled(str(multifloor)), progress=True))
    rows = []
    for name, *_, rooms, what in SIM_SETS if sets is None else sets:
        say(f'scoring {name} with the bundled model')
        scored = cached(out, model_dir, name,
                        lambda path=paths[name]: score_dataset(model, load_dataset(str(path)), progress=True))
        entered = bool(_visit(rooms))
        unknown = None if entered else other
        kind = 'rooms it enters beyond the five places' if entered else \
            ('another building (multifloor, 1000 frames)' if other is not None else 'none')
        result = evaluate(model, scored, unknown, {'test': str(paths[name]), 'unknown': kind, 'rules': rules}, out,
                          f'{name}-{rules}')
        rows.append(row(result, what, kind))
        say(f'{name}: {_line(rows[-1])}')
    return rows


def multifloor_row(multifloor: Path, same_light: Path, out: Path, rules: str, swapped: bool = False) -> dict:
    """The multifloor model of blocks 0,2,4,6,8 rated on blocks 1,3,5,7,9 (`swapped`: the other way round), with
    the simulated same-light set as the other building."""
    from place_recognition.data.load import load_dataset, load_unlabelled
    from place_recognition.evaluation.experiment import score_unknown
    from place_recognition.evaluation.scoring import score_dataset
    from place_recognition.simulation.other_building import other_building_run
    data = load_dataset(str(multifloor))
    train_blocks, test_blocks = ([1, 3, 5, 7, 9], [0, 2, 4, 6, 8]) if swapped else ([0, 2, 4, 6, 8], [1, 3, 5, 7, 9])
    train_set, test_set = data.select_blocks(train_blocks), data.select_blocks(test_blocks)
    tb, sb = ','.join(map(str, train_blocks)), ','.join(map(str, test_blocks))
    suffix = '-swapped' if swapped else ''
    other = load_unlabelled(str(other_building_run(progress=True))) if rules != 'simple' else None
    say(f'training the multifloor model on blocks {tb} (every 5th frame), {rules} rules')
    model_dir = out / f'multifloor-model-{rules}{suffix}'
    model = train(train_set, train_set, 5, model_dir, rules, other)
    say(f'scoring the multifloor test blocks {sb} and the simulated office with the multifloor model')
    scored = cached(out, model_dir, 'multifloor-test', lambda: score_dataset(model, test_set, progress=True))
    unknown = cached(out, model_dir, 'sim-same-light-unknown',
                     lambda: score_unknown(model, load_unlabelled(str(same_light)), progress=True))
    kind = 'another building (the simulated same-light set, 500 frames)'
    result = evaluate(model, scored, unknown, {'test': f'{multifloor} blocks {sb}', 'unknown': kind,
                                               'rules': rules}, out,
                      f'multifloor-heldout-{rules}{suffix}')
    r = row(result, f'multifloor blocks {sb} (model of blocks {tb}, 100 training frames)' if swapped else
            'multifloor held-out blocks (100 training frames)', kind)
    say(f'multifloor: {_line(r)}')
    return r


def small_office_rows(paths: dict, multifloor: Path, out: Path, rules: str, tests: tuple[str, ...]) -> list[dict]:
    """The small office model (every 10th frame of the bundled model's training run), trained with `rules` once
    per run (a later call loads the one this run saved), rated on each set of `tests`."""
    from place_recognition.data.load import load_dataset, load_unlabelled
    from place_recognition.evaluation.experiment import score_unknown
    from place_recognition.evaluation.scoring import score_dataset
    from place_recognition.model.place_model import PlaceModel
    model_dir = out / f'small-office-model-{rules}'
    if TRAINED.get(model_dir):
        model = PlaceModel.load(model_dir)
    else:
        data = load_dataset(str(paths[MODEL_RUN]))
        say(f'training the small office model (every 10th frame of {MODEL_RUN}), {rules} rules')
        model = train(data, data, 10, model_dir, rules)
        TRAINED[model_dir] = True
    unknown = cached(out, model_dir, 'multifloor-unknown',
                     lambda: score_unknown(model, load_unlabelled(str(multifloor)), progress=True))
    kind = 'another building (multifloor, 1000 frames)'
    rows = []
    for test in tests:
        scored = cached(out, model_dir, test,
                        lambda test=test: score_dataset(model, load_dataset(str(paths[test])), progress=True))
        result = evaluate(model, scored, unknown, {'test': str(paths[test]), 'unknown': kind, 'rules': rules},
                          out, f'small-office-{rules}' + ('' if test == SAME_LIGHT else f'-{test}'))
        seed = '' if test == SAME_LIGHT else f" ({test.rsplit('-', 1)[-1].replace('seed', 'seed ')})"
        rows.append(row(result, f'small office model ({model.training["n_train"]} training frames), same light{seed}',
                        kind))
        say(f'small office: {_line(rows[-1])}')
    return rows


TRAINED: dict = {}    # model folders this run has trained (a later call loads them instead of training again)


def _pct(v) -> str:
    return '–' if v is None else f'{100 * v:.1f} %'


def _pts(v) -> str:
    return '–' if v is None else f'{100 * v:+.1f}'


def _num(v) -> str:
    return '–' if v is None else f'{v:g}'


def _line(r: dict) -> str:
    return (f"per frame {_pct(r['per_frame'])}, open set {_pct(r['open_set'])}, filtered {_pct(r['filtered'])}, "
            f"reliable {_pct(r['reliable_precision'])} at {_pct(r['reliable_coverage'])}, filtered reliable "
            f"{_pct(r['filtered_reliable_precision'])} at {_pct(r['filtered_reliable_coverage'])}, unknown recall "
            f"{_pct(r['unknown_recall'])} (filtered {_pct(r['filtered_unknown_recall'])}), known decided unknown "
            f"{_pct(r['known_false_unknown'])} (filtered {_pct(r['filtered_known_unknown'])}), AUROC "
            f"{'–' if r['auroc'] is None else format(r['auroc'], '.3f')}, ImageCLEF {_num(r['imageclef'])} "
            f"(without the rules {_num(r['imageclef_without'])})")


def table(rows: list[dict]) -> str:
    """The decisions (rates, unknown) and the flags and scores, one table each."""
    head = ('| set | known frames | unknown frames | G-DAS | per frame | with open-set rules (cost) | filtered (gain) '
            '| unknown recall, per frame / filtered | known decided unknown, per frame / filtered | AUROC |\n'
            '|---|--:|---|--:|--:|--:|--:|--:|--:|--:|\n')
    lines = []
    for r in rows:
        auroc = '–' if r['auroc'] is None else f"{r['auroc']:.3f}"
        lines.append(f"| {r['set']} | {r['n_known']} | {r['n_unknown']}: {r['unknown']} | {_pct(r['gdas'])} | "
                     f"{_pct(r['per_frame'])} | {_pct(r['open_set'])} ({_pts(-r['open_set_cost'])}) | "
                     f"{_pct(r['filtered'])} ({_pts(r['filter_gain'])}) | {_pct(r['unknown_recall'])} / "
                     f"{_pct(r['filtered_unknown_recall'])} | {_pct(r['known_false_unknown'])} / "
                     f"{_pct(r['filtered_known_unknown'])} | {auroc} |")
    head2 = ('\n| set | `reliable` per frame: precision / coverage / unknown flagged | filtered `reliable`: '
             'precision / coverage / unknown flagged | ImageCLEF per frame: with the rules / without / refraining '
             'unless `reliable` | ImageCLEF filtered: with the rules / without / refraining unless `reliable` | '
             'frames scored |\n'
             '|---|--:|--:|--:|--:|--:|\n')
    lines2 = []
    for r in rows:
        lines2.append(f"| {r['set']} | {_pct(r['reliable_precision'])} / {_pct(r['reliable_coverage'])} / "
                      f"{_pct(r['reliable_unknown_flagged'])} | {_pct(r['filtered_reliable_precision'])} / "
                      f"{_pct(r['filtered_reliable_coverage'])} / {_pct(r['filtered_reliable_unknown_flagged'])} | "
                      f"{_num(r['imageclef'])} / {_num(r['imageclef_without'])} / {_num(r['imageclef_refrain'])} | "
                      f"{_num(r['imageclef_filtered'])} / {_num(r.get('imageclef_filtered_without'))} / "
                      f"{_num(r['imageclef_filtered_refrain'])} | "
                      f"{_num(r['imageclef_frames'])} |")
    return head + '\n'.join(lines) + '\n' + head2 + '\n'.join(lines2) + '\n'


def write_docs(texts: dict[str, str]) -> None:
    """Replace the text between each pair of markers (`BEGIN`/`END` with the key inserted) in docs/open-set.md."""
    doc = ROOT / 'docs' / 'open-set.md'
    s = doc.read_text()
    for key, text in texts.items():
        begin, end = BEGIN.replace('table', f'table{key}'), END.replace('table', f'table{key}')
        if begin not in s or end not in s:
            raise SystemExit(f'{doc}: the table markers {begin} / {end} are missing')
        a, b = s.index(begin) + len(begin), s.index(end)
        s = s[:a] + '\n' + text + s[b:]
    doc.write_text(s)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--shared', default=str(ROOT.parent / 'shared'), help='the shared folder (default ../shared)')
    p.add_argument('--out', default=str(ROOT / 'build' / 'open-set'), help='rendered sets and results')
    p.add_argument('--no-docs', action='store_true', help='do not rewrite the tables in docs/open-set.md')
    p.add_argument('--rescore', action='store_true', help='score every set again (ignore OUT/scored/)')
    p.add_argument('--no-validation', action='store_true',
                   help='leave out the validation sets (new seeds, an unknown-room drive in sunlight, the multifloor '
                        'blocks swapped)')
    p.add_argument('--curve', metavar='SLOPE,CENTRE',
                   help="rate only the package's rules with this novelty curve of the filter (for reading; the "
                        'docs are not rewritten)')
    args = p.parse_args(argv)
    global RESCORE, CURVE
    RESCORE = args.rescore
    if args.curve:
        slope, centre = (float(v) for v in args.curve.split(','))
        CURVE = {'slope': slope, 'centre': centre, 'limit': 2.0}
        args.no_docs = True
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    multifloor = Path(args.shared) / 'data' / 'multifloor' / 'places.lst'
    if not multifloor.is_file():
        say(f'{multifloor}: not found; the multifloor rows and the other-building figures are left out')
        multifloor = None
    paths = render(out)
    tables, everything = {}, {}
    for rules in (('curve',) if CURVE else ('default', 'simple')):
        rows = simulated_rows(paths, multifloor, out, rules)
        if multifloor is not None:
            rows.append(multifloor_row(multifloor, paths[SAME_LIGHT], out, rules))
            rows.append(multifloor_row(multifloor, paths[SAME_LIGHT], out, rules, swapped=True))
            rows += small_office_rows(paths, multifloor, out, rules, (SAME_LIGHT, *SAME_LIGHT_MORE))
        everything[rules] = rows
        tables['' if rules == 'default' else f'-{rules}'] = table(rows)
        print(tables['' if rules == 'default' else f'-{rules}'])
    if not CURVE and not args.no_validation:
        say('the validation sets: rated with the default rules after the defaults were fixed')
        rows = simulated_rows(paths, multifloor, out, 'default', VALIDATION_SETS)
        if multifloor is not None:
            rows += small_office_rows(paths, multifloor, out, 'default', (VALIDATION_SAME_LIGHT,))
        everything['validation'] = rows
        tables['-validation'] = table(rows)
        print(tables['-validation'])
    name = f"table-curve-{args.curve.replace(',', '-')}.json" if CURVE else 'table.json'
    (out / name).write_text(json.dumps(everything, indent=1) + '\n')
    if not args.no_docs:
        write_docs(tables)
        say('docs/open-set.md: tables rewritten')
    say(f'done; every figure in {out / name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
