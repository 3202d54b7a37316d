# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Reading: the per-frame decision of a model without another building with the one-cue factor FAR (the package's
`NoveltyCalibration.first_far`; 0: the combined `min` novelty decides every frame), the rest of its calibration
unchanged, on the office sets of the open-set table and its first validation batch (build/open-set/, after
`make open-set-table`; a set not yet scored by the model is scored and kept in build/open-set/scored/). Per set:
whether the per-frame lines hold (ImageCLEF above no rules, open-set cost at most 1 point), the cost, the unknown
frames decided unknown, the known frames decided unknown, the ImageCLEF score with / without the rules, the
filtered answer's unknown recall and its `reliable` precision.

    .venv/bin/python scripts/open_set_research/one_cue.py MODEL_DIR FAR [--sets table|first]
"""
import os, sys, pickle
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1'); os.environ.setdefault('OMP_NUM_THREADS', '1')
from pathlib import Path
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT)); sys.path.insert(0, str(ROOT / 'scripts'))
import open_set_table as ost
from place_recognition.data.load import load_dataset, load_unlabelled
from place_recognition.evaluation.experiment import score_unknown
from place_recognition.evaluation.results import evaluate_scored
from place_recognition.evaluation.scoring import score_dataset
from place_recognition.model.place_model import PlaceModel

OUT = ROOT / 'build' / 'open-set'

if __name__ == '__main__':
    model_dir, far = Path(sys.argv[1]), float(sys.argv[2])
    model = PlaceModel.load(model_dir)
    model.calibration.novelty.first_far = far if far > 0 else None
    sets = ost.SIM_SETS + (ost.VALIDATION_SETS[:7] if '--sets' not in sys.argv or sys.argv[-1] == 'first' else [])
    paths = {name: OUT / name / 'places.lst' for name, *_ in sets}
    shared = ROOT.parent / 'shared' / 'data' / 'multifloor' / 'places.lst'
    other = ost.cached(OUT, model_dir, 'multifloor-unknown',
                       lambda: score_unknown(model, load_unlabelled(str(shared)), progress=False))
    for name, *_, rooms, what in sets:
        entered = bool(ost._visit(rooms))
        scored = ost.cached(OUT, model_dir, name, lambda p=paths[name]: score_dataset(model, load_dataset(str(p)),
                                                                                  progress=False))
        r = ost.row(evaluate_scored(model, scored, meta={}, unknown_scored=None if entered else other, temporal=True),
                    what, 'rooms' if entered else 'other')
        ok = r['imageclef'] > r['imageclef_without'] and r['open_set_cost'] <= 0.01 + 1e-12
        fp = r['filtered_reliable_precision']
        print(f"{name:34s} {'ok ' if ok else 'BAD'} cost {100 * r['open_set_cost']:4.1f} unknown {100 * r['unknown_recall']:5.1f} % "
              f"known unknown {100 * r['known_false_unknown']:5.1f} % ImageCLEF {r['imageclef']} / {r['imageclef_without']} "
              f"filtered unknown {100 * (r['filtered_unknown_recall'] or 0):5.1f} % filtered reliable "
              f"{'-' if fp is None else f'{100 * fp:.1f} %'}", flush=True)
