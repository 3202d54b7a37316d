#!/usr/bin/env python3
"""What a run from another camera costs a model: `update` with the same drive seen by cameras of other sizes.

The simulated office: a model trained on the cloudy run at 0.98 m (320x240, seed 101, every 4th frame),
updated with the run of the camera at 36 cm (cloudy, seed 104) as rendered by three cameras of the same
horizontal field of view: 320x240 (the model's size), 640x480 (4:3, resized to 320x240 by `update`) and
640x360 (16:9, resized to 320x180: the same width, less seen above and below). The 640x480 run is also
updated after resizing it by hand, with `cv2.INTER_AREA` (what `update` and `classify` do) and with
`cv2.INTER_NEAREST` (every other pixel: another resize). The 320x240 run is also updated with the
folds dealt kept / new (`fold_rule='dealt'`) instead of `train`'s. Batch training on the cloudy run and the 36 cm
run at 320x240 is the reference.

Each model is rated (G-DAS, the default method, place-averaged) on test runs of the cloudy camera
(seed 201) and of the 36 cm camera at each size (seed 204), every test frame resized to the model's
frame size as `classify` resizes it. Runs are rendered by `place-recognition simulate` when missing.

    python scripts/camera_experiment.py --runs build/incremental --out build/cameras
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SIZES = ('320x240', '640x480', '640x360')


def log(message: str) -> None:
    print(f'[{time.strftime("%H:%M:%S")}] {message}', flush=True)


def render(folder: Path, lighting: str, height: float, seed: int, frames: int, size: str) -> None:
    if (folder / 'places.lst').is_file():
        return
    log(f'rendering {folder} ({frames} frames, {lighting}, {height} m, seed {seed}, {size})')
    subprocess.run([sys.executable, '-m', 'place_recognition.cli', 'simulate', str(folder), '--lighting', lighting,
                    '--camera-height', str(height), '--seed', str(seed), '--frames', str(frames), '--size', size,
                    '--quiet'], check=True)


def resized_by_hand(dataset, size, interpolation):
    """The frames of `dataset` resized to `size` (width, height) with cv2.resize, in memory."""
    import cv2

    from place_recognition.data.dataset import Dataset
    frames = [cv2.resize(image, tuple(size), interpolation=interpolation) for image in dataset.iter_images()]
    return Dataset(names=list(dataset.names), labels=list(dataset.labels), root=f'{dataset.root} (resized by hand)',
                   stamps=dataset.stamps, _frames=frames)


def test_features(model, dataset) -> dict:
    """Every cue's features of the test frames, each frame resized to the model's frame size as classify does."""
    from place_recognition.data.framesize import conform
    out = {c.name: [] for c in model.cues}
    for image in dataset.iter_images():
        image, _ = conform(image, model.frame_size)
        for c in model.cues:
            out[c.name].append(c.cue.extract(image))
    return out


def gdas_rate(model, dataset, feats) -> float:
    return gdas_rates(model, dataset, feats)[0]


def gdas_rates(model, dataset, feats) -> tuple[float, dict]:
    """(place-averaged G-DAS rate, per-place rates) with the model's default method, in %."""
    from place_recognition.runtime.gdas import accumulate
    from place_recognition.svm.multiclass import decide, scores
    from place_recognition.svm.rates import avg_class_rate
    method = model.default_method
    y = np.array([model.places.index(label) for label in dataset.labels])
    per_cue = []
    for c in model.cues:
        f_oaa, f_oao = c.decision(feats[c.name])
        per_cue.append(scores(method, f_oaa, f_oao, c.dhat_for(method)))
    best = decide(method, accumulate(per_cue, model.weights[method])).best
    per_place = {p: 100 * float(np.mean(best[y == j] == j)) for j, p in enumerate(model.places) if np.any(y == j)}
    return 100 * avg_class_rate(y, best, len(model.places)), per_place


def new_building(shared: Path, office: Path, office_test: Path, every: int) -> dict:
    """A model of the multifloor building (320x180 frames: every `every`-th frame of blocks 0, 2, 4, 6, 8)
    updated with a run of the simulated office (five new places, 320x240 frames: the same width, another
    aspect ratio), against batch training on both; per-place G-DAS rates on the other multifloor blocks
    and on a test run of the office."""
    from place_recognition.data.dataset import Dataset
    from place_recognition.data.load import load_dataset
    from place_recognition.training.incremental import UpdateOptions, update_model
    from place_recognition.training.train import TrainingOptions, train_model
    floors = load_dataset(str(shared / 'data' / 'multifloor' / 'places.lst'))
    old = floors.select_blocks([0, 2, 4, 6, 8])
    old_test = floors.select_blocks([1, 3, 5, 7, 9])
    old_test = old_test.subset(range(0, len(old_test), 5))
    run, run_test = load_dataset(str(office / 'places.lst')), load_dataset(str(office_test / 'places.lst'))
    log('new building: multifloor model')
    before = train_model(old, TrainingOptions(every=5, workers=1))
    log('new building: updated with the office run')
    t0 = time.process_time()
    updated = update_model(before, run, UpdateOptions(every=every, workers=1))
    update_cpu = time.process_time() - t0
    # batch on both: the office frames subsampled as the update subsampled them
    from place_recognition.data.dataset import every_nth
    a, b = every_nth(old, 5), every_nth(run, every)
    both = Dataset(names=a.names + b.names, labels=a.labels + b.labels, root='multifloor+office',
                   _paths=[a.path(i) for i in range(len(a))] + [b.path(i) for i in range(len(b))])
    log('new building: batch on both')
    t0 = time.process_time()
    batch = train_model(both, TrainingOptions(every=1, workers=1))
    batch_cpu = time.process_time() - t0
    out_ = {'update_cpu_seconds': update_cpu, 'batch_cpu_seconds': batch_cpu,
            'frame_sizes': updated.history[-1]['frame_sizes'], 'batch_frame_sizes': batch.training.get('frame_sizes'),
            'models': {}}
    for name, model in (('before', before), ('updated', updated), ('batch', batch)):
        out_['models'][name] = {}
        for test_name, test in (('multifloor', old_test), ('office', run_test)):
            known = [i for i, label in enumerate(test.labels) if label in model.places]
            if not known:
                continue
            t = test.subset(known)
            rate, per_place = gdas_rates(model, t, test_features(model, t))
            out_['models'][name][test_name] = {'rate': rate, 'per_place': per_place}
            log(f'  {name} on {test_name}: {rate:.1f} ' + ' '.join(f'{p} {v:.1f}' for p, v in per_place.items()))
    return out_


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--runs', default='build/incremental', help="the incremental experiment's runs (cloudy and 36 cm)")
    p.add_argument('--out', default='build/cameras', help='runs of the other cameras and the results')
    p.add_argument('--frames', type=int, default=400)
    p.add_argument('--test-frames', type=int, default=200)
    p.add_argument('--every', type=int, default=4)
    p.add_argument('--shared', default='../shared', help='for the new-building case: ../shared/data/multifloor')
    args = p.parse_args()
    import cv2

    from place_recognition.data.load import load_dataset
    from place_recognition.training.incremental import UpdateOptions, update_model
    from place_recognition.training.train import TrainingOptions, train_model
    runs, out = Path(args.runs), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train = {'cloudy': runs / 'train-cloudy', '320x240': runs / 'train-36cm'}
    test = {'cloudy': runs / 'test-cloudy', '320x240': runs / 'test-36cm'}
    for size in SIZES[1:]:
        train[size], test[size] = out / f'train-36cm-{size}', out / f'test-36cm-{size}'
        render(train[size], 'cloudy', 0.36, 104, args.frames, size)
        render(test[size], 'cloudy', 0.36, 204, args.test_frames, size)
    render(train['cloudy'], 'cloudy', 0.98, 101, args.frames, '320x240')
    render(test['cloudy'], 'cloudy', 0.98, 201, args.test_frames, '320x240')
    render(train['320x240'], 'cloudy', 0.36, 104, args.frames, '320x240')
    render(test['320x240'], 'cloudy', 0.36, 204, args.test_frames, '320x240')
    data = {k: load_dataset(str(v / 'places.lst')) for k, v in train.items()}
    tests = {k: load_dataset(str(v / 'places.lst')) for k, v in test.items()}
    topt = TrainingOptions(every=args.every, workers=1)
    uopt = UpdateOptions(every=args.every, workers=1)
    log('base model: cloudy at 0.98 m, 320x240')
    base = train_model(data['cloudy'], topt)
    size = base.frame_size
    runs_in = {f'36 cm at {s}': data[s] for s in SIZES}
    runs_in['36 cm at 640x480, resized by hand (INTER_AREA)'] = resized_by_hand(data['640x480'], size, cv2.INTER_AREA)
    runs_in['36 cm at 640x480, resized by hand (INTER_NEAREST)'] = resized_by_hand(data['640x480'], size,
                                                                                   cv2.INTER_NEAREST)
    models = {'before (cloudy only)': (base, None, None)}
    for name, run in runs_in.items():
        log(f'update with {name}')
        t0 = time.process_time()
        model = update_model(base, run, uopt)
        models[f'updated with {name}'] = (model, time.process_time() - t0, model.history[-1]['frame_sizes'])
    log('update with 36 cm at 320x240, folds dealt kept / new')
    t0 = time.process_time()
    model = update_model(base, data['320x240'], UpdateOptions(every=args.every, workers=1, fold_rule='dealt'))
    models['updated with 36 cm at 320x240, folds dealt kept / new'] = (model, time.process_time() - t0,
                                                                      model.history[-1]['frame_sizes'])
    log('batch on cloudy and 36 cm at 320x240')
    from place_recognition.data.dataset import Dataset
    both = Dataset(names=data['cloudy'].names + data['320x240'].names,
                   labels=data['cloudy'].labels + data['320x240'].labels, root='cloudy+36cm',
                   _paths=[data['cloudy'].path(i) for i in range(len(data['cloudy']))]
                   + [data['320x240'].path(i) for i in range(len(data['320x240']))])
    t0 = time.process_time()
    models['batch (cloudy + 36 cm at 320x240)'] = (train_model(both, topt), time.process_time() - t0, None)
    feats = {k: test_features(base, d) for k, d in tests.items()}    # every model has the base's frame size
    results = {'frame_size': list(size), 'models': {}}
    for name, (model, cpu, sizes) in models.items():
        results['models'][name] = {'rates': {k: gdas_rate(model, tests[k], feats[k]) for k in tests},
                                   'cpu_seconds': cpu, 'frame_sizes': sizes,
                                   'support_vectors': {c.name: len(c.svm.support_) for c in model.cues}}
        log(f"  {name}: " + '  '.join(f'{k} {v:.1f}' for k, v in results['models'][name]['rates'].items()))
    shared = Path(args.shared)
    if (shared / 'data' / 'multifloor' / 'places.lst').is_file():
        results['new_building'] = new_building(shared, train["cloudy"], test["cloudy"], args.every)
    else:
        log(f'{shared}/data/multifloor not found: the new-building case is skipped')
    (out / 'results.json').write_text(json.dumps(results, indent=1))
    heads = {'cloudy': 'test cloudy 0.98 m 320x240', **{s: f'test 36 cm {s}' for s in SIZES}}
    lines = ['| model | ' + ' | '.join(heads[k] for k in tests) + ' | CPU (s) |',
             '|---|' + '---|' * (len(tests) + 1)]
    for name, r in results['models'].items():
        cpu = '' if r['cpu_seconds'] is None else f"{r['cpu_seconds']:.1f}"
        lines.append(f'| {name} | ' + ' | '.join(f'{v:.1f}' for v in r['rates'].values()) + f' | {cpu} |')
    if 'new_building' in results:
        nb = results['new_building']
        lines += ['', 'New building: per-place G-DAS rate (multifloor floors, then the office places)', '',
                  '| model | ' + ' | '.join(nb['models']['batch']['multifloor']['per_place']) + ' | '
                  + ' | '.join(nb['models']['batch']['office']['per_place']) + ' | multifloor | office |',
                  '|---|' + '---|' * (len(nb['models']['batch']['multifloor']['per_place'])
                                      + len(nb['models']['batch']['office']['per_place']) + 2)]
        for name, r in nb['models'].items():
            cells = [f"{r['multifloor']['per_place'][p]:.1f}" for p in nb['models']['batch']['multifloor']['per_place']]
            office_places = nb['models']['batch']['office']['per_place']
            cells += [f"{r['office']['per_place'][p]:.1f}" if 'office' in r else '-' for p in office_places]
            cells += [f"{r['multifloor']['rate']:.1f}", f"{r['office']['rate']:.1f}" if 'office' in r else '-']
            lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
        lines.append(f"\nupdate {nb['update_cpu_seconds']:.1f} s CPU, batch {nb['batch_cpu_seconds']:.1f} s CPU")
    (out / 'table.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
