#!/usr/bin/env python3
"""Learning over time on the simulated office: batch training against `update`, with and without a budget.

A sequence of training runs (cloudy, sunny, night, then the camera at 36 cm as a second robot) is
learned step by step. After every step these models are compared on test runs of every condition seen
so far and of the next unseen one:
* batch: `train_model` on all the training runs so far;
* incremental: the previous incremental model `update`d with the new run (the first step is the batch
  model), with `update`'s defaults;
* incremental (earlier rules): the same chain with the earlier rules, `grid='near'` (the model's grid
  point and its neighbours) and `weights='equal'` (G-DAS weights nearest 1:1);
* budget: the incremental chain with at most --budget support vectors per cue (approximate reduction),
  and budget (earlier rules): with the earlier rules and `budget_rule='retrain'`.
Per model and step: place-averaged rate (G-DAS and each cue alone, the model's default method) per test
condition, what training chose (C, gamma, G-DAS weights), support vectors per cue, model size on disk,
and the training/update time (features are extracted once per run and passed in, so times are the
learning alone; extraction per run is reported separately). For every update the script also says
whether batch's C and gamma lie in the near grid of the model updated (the earlier rule's reach).
Exact reduction of the incremental model is applied at every step and the support vectors it removes
are counted.

A second experiment adds a new place: a model of the cloudy run without one room, updated with the
sunny run that has it, against batch training on both.

Writes OUT/results.json, docs-ready tables (OUT/table.md) and the plots (rate and support vectors
against the step) into --plots. Runs are rendered by `place-recognition simulate` first when missing.

    python scripts/incremental_experiment.py --out build/incremental --plots docs/incremental
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RUNS = [  # name, lighting, camera height, seed
    ('cloudy', 'cloudy', 0.98, 101), ('sunny', 'sunny', 0.98, 102),
    ('night', 'night', 0.98, 103), ('36cm', 'cloudy', 0.36, 104)]
TEST_SEED_OFFSET = 100


def log(message: str) -> None:
    print(f'[{time.strftime("%H:%M:%S")}] {message}', flush=True)


def render(folder: Path, lighting: str, height: float, seed: int, frames: int) -> None:
    if (folder / 'places.lst').is_file():
        return
    log(f'rendering {folder} ({frames} frames, {lighting}, {height} m, seed {seed})')
    subprocess.run([sys.executable, '-m', 'place_recognition.cli', 'simulate', str(folder), '--lighting', lighting,
                    '--camera-height', str(height), '--seed', str(seed), '--frames', str(frames), '--quiet'],
                   check=True)


def concat(sets):
    from place_recognition.data.dataset import Dataset
    return Dataset(names=[n for s in sets for n in s.names], labels=[lab for s in sets for lab in s.labels],
                   root='+'.join(str(s.root) for s in sets), _paths=[p for s in sets for p in s._paths])


def extract(dataset, cues):
    from place_recognition.training.extraction import extract_features
    t0 = time.perf_counter()
    feats = extract_features(dataset, cues, progress=False, workers=1)
    return feats, time.perf_counter() - t0


CHAINS = {  # name -> UpdateOptions of the chain (besides every and workers)
    'incremental': {},
    'incremental (earlier rules)': {'grid': 'near', 'weights': 'equal', 'fold_rule': 'dealt'},
    'budget': {'budget': None},
    'budget (earlier rules)': {'budget': None, 'grid': 'near', 'weights': 'equal', 'fold_rule': 'dealt',
                               'budget_rule': 'retrain'},
}


def rates(model, test, feats, calibration=None):
    """Place-averaged rate of G-DAS and of each cue (model's default method) on a test set's features.

    With `calibration` (another model of the same places and cues), that model's Dhat and G-DAS weights
    are used with this model's machines: what this model's rates would be with the other's calibration."""
    from place_recognition.runtime.gdas import accumulate
    from place_recognition.svm.multiclass import decide, scores
    from place_recognition.svm.rates import avg_class_rate
    method = model.default_method
    index = {p: i for i, p in enumerate(model.places)}
    y = np.array([index.get(lab, -1) for lab in test.labels])
    known = y >= 0
    calibrated = calibration or model
    per_cue = []
    for c, cal in zip(model.cues, calibrated.cues):
        f_oaa, f_oao = c.decision(feats[c.name])
        per_cue.append(scores(method, f_oaa, f_oao, cal.dhat_for(method))[known])
    y = y[known]
    m = len(model.places)
    out = {c.name: 100 * avg_class_rate(y, decide(method, v).best, m) for c, v in zip(model.cues, per_cue)}
    # each cue's median confidence (gap between its best and next place): its say in the G-DAS sum
    out['gap'] = {c.name: float(np.median(decide(method, v).confidence)) for c, v in zip(model.cues, per_cue)}
    best = decide(method, accumulate(per_cue, calibrated.weights[method])).best
    out['gdas'] = 100 * avg_class_rate(y, best, m)
    out['per_place_gdas'] = {p: 100 * float(np.mean(best[y == j] == j)) for j, p in enumerate(model.places)
                             if np.any(y == j)}
    return out


def timed(fn, *args, **kwargs):
    """(fn(...), (wall seconds, CPU seconds of this process)): the machine is shared, so CPU time is the
    fairer comparison of two trainings."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return out, (time.perf_counter() - t0, time.process_time() - c0)


def choice(model) -> dict:
    """What training chose: C and gamma per cue and the G-DAS weights of the default method."""
    return {'C': {c.name: float(c.svm.C) for c in model.cues},
            'gamma': {c.name: float(c.svm.gamma) for c in model.cues},
            'weights': [float(w) for w in model.weights[model.default_method]]}


def in_near_grid(prior, batch) -> dict:
    """Per cue: whether batch's C and gamma are within the near grid of `prior` (one grid step, a factor of
    2 in gamma and 10 in C, from the prior's choice), the reach of `update --grid near`."""
    out = {}
    for p, b in zip(prior.cues, batch.cues):
        out[p.name] = bool(abs(np.log2(b.svm.gamma / p.svm.gamma)) <= 1.5 and abs(np.log10(b.svm.C / p.svm.C)) <= 1.5)
    return out


def size_of(model, folder: Path) -> int:
    model.save(folder, overwrite=True)
    return sum(f.stat().st_size for f in folder.iterdir())


def exact_removed(model) -> dict:
    from place_recognition.training.reduction import exact_reduce, feature_keys
    out = {}
    for c in model.cues:
        red = exact_reduce(c.svm, feature_keys(c.support_bank), np.ones(len(c.svm.support_)))
        out[c.name] = red.before - red.after
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--out', default='build/incremental', help='runs, models and results (default build/incremental)')
    p.add_argument('--plots', default='docs/incremental', help='folder for the PNG plots (default docs/incremental)')
    p.add_argument('--frames', type=int, default=400, help='frames per training run (default 400)')
    p.add_argument('--test-frames', type=int, default=200, help='frames per test run (default 200)')
    p.add_argument('--every', type=int, default=4, help='train on every N-th frame (default 4)')
    p.add_argument('--budget', type=int, default=150, help='support vectors per cue of the budget chain (default 150)')
    p.add_argument('--new-place', default='kitchen', help='room left out of the first run (default kitchen)')
    p.add_argument('--skip-new-place', action='store_true', help='skip the new-place experiment')
    p.add_argument('--report-only', action='store_true', help='only write the tables and plots from OUT/results.json')
    args = p.parse_args()
    if args.report_only:
        report(json.loads((Path(args.out) / 'results.json').read_text()), Path(args.out), Path(args.plots))
        return 0

    from place_recognition.cues.cue import make_cue
    from place_recognition.data.dataset import every_nth
    from place_recognition.data.load import load_dataset
    from place_recognition.training.incremental import UpdateOptions, update_model
    from place_recognition.training.train import TrainingOptions, train_model

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train_sets, test_sets = {}, {}
    for name, lighting, height, seed in RUNS:
        render(out / f'train-{name}', lighting, height, seed, args.frames)
        render(out / f'test-{name}', lighting, height, seed + TEST_SEED_OFFSET, args.test_frames)
        train_sets[name] = load_dataset(str(out / f'train-{name}' / 'places.lst'))
        test_sets[name] = load_dataset(str(out / f'test-{name}' / 'places.lst'))
    cues = [make_cue('crfh'), make_cue('sift')]
    sub = {n: every_nth(d, args.every) for n, d in train_sets.items()}
    train_feats, extract_s, test_feats = {}, {}, {}
    for n in train_sets:
        log(f'extracting {len(sub[n])} training frames of {n}')
        train_feats[n], extract_s[n] = extract(sub[n], cues)
        log(f'extracting {len(test_sets[n])} test frames of {n}')
        test_feats[n], _ = extract(test_sets[n], cues)
    topt = TrainingOptions(every=args.every, workers=1)
    options = {name: UpdateOptions(every=args.every, workers=1,
                                   **{k: (args.budget if k == 'budget' else v) for k, v in extra.items()})
               for name, extra in CHAINS.items()}
    names = [r[0] for r in RUNS]
    results = {'frames': args.frames, 'test_frames': args.test_frames, 'every': args.every, 'budget': args.budget,
               'extract_seconds': extract_s, 'chains': {k: {kk: vv for kk, vv in v.items() if kk != 'budget'}
                                                        for k, v in CHAINS.items()}, 'steps': []}
    chain = {}
    for s in range(1, len(names) + 1):
        seen = names[:s]
        log(f'step {s}: batch training on {", ".join(seen)}')
        data = concat([sub[n] for n in seen])
        feats = {c.name: [f for n in seen for f in train_feats[n][c.name]] for c in cues}
        batch, batch_s = timed(train_model, data, topt, features=feats,
                               sequence=concat([train_sets[n] for n in seen]))
        models = {'batch': (batch, batch_s)}
        near = {}
        for name in CHAINS:
            if s == 1:
                models[name] = (batch, batch_s)
                continue
            n = names[s - 1]
            log(f'step {s}: {name}: update with {n}')
            near[name] = in_near_grid(chain[name], batch)
            models[name] = timed(update_model, chain[name], sub[n], options[name], features=train_feats[n],
                                 sequence=train_sets[n])
        chain = {name: models[name][0] for name in CHAINS}
        tests = names[:s + 1]
        step = {'step': s, 'runs': seen, 'tests': tests, 'models': {}, 'batch_in_near_grid': near}
        for kind, (model, seconds) in models.items():
            step['models'][kind] = {
                'seconds': seconds[0], 'cpu_seconds': seconds[1],
                'support_vectors': {c.name: len(c.svm.support_) for c in model.cues},
                'bytes': size_of(model, out / 'models' / f"{kind.replace(' ', '_').strip('()')}-step{s}"),
                'rates': {t: rates(model, test_sets[t], test_feats[t]) for t in tests},
                'choice': choice(model)}
        step['exact_removed'] = exact_removed(chain['incremental'])
        results['steps'].append(step)
        for kind, r in step['models'].items():
            log(f"  {kind:28s} {r['seconds']:7.1f} s ({r['cpu_seconds']:.1f} s CPU)  SV {r['support_vectors']}  "
                + '  '.join(f"{t} {v['gdas']:.1f}" for t, v in r['rates'].items()))
        (out / 'results.json').write_text(json.dumps(results, indent=1))

    if not args.skip_new_place:
        log(f'new place: cloudy without {args.new_place}, then sunny with it')
        keep = [i for i, lab in enumerate(sub['cloudy'].labels) if lab != args.new_place]
        first = sub['cloudy'].subset(keep)
        first_feats = {c.name: [train_feats['cloudy'][c.name][i] for i in keep] for c in cues}
        seq = train_sets['cloudy'].subset([i for i, lab in enumerate(train_sets['cloudy'].labels)
                                           if lab != args.new_place])
        old = train_model(first, topt, features=first_feats, sequence=seq)
        upd, (upd_s, _) = timed(update_model, old, sub['sunny'], options['incremental'], features=train_feats['sunny'],
                                sequence=train_sets['sunny'])
        earlier = update_model(old, sub['sunny'], options['incremental (earlier rules)'], features=train_feats['sunny'],
                               sequence=train_sets['sunny'])
        data = concat([first, sub['sunny']])
        feats = {c.name: first_feats[c.name] + train_feats['sunny'][c.name] for c in cues}
        both, (both_s, _) = timed(train_model, data, topt, features=feats, sequence=concat([seq, train_sets['sunny']]))
        results['new_place'] = {'place': args.new_place, 'update_seconds': upd_s, 'batch_seconds': both_s,
                                'models': {}}
        for kind, model in (('before', old), ('batch', both), ('incremental', upd),
                            ('incremental (earlier rules)', earlier)):
            results['new_place']['models'][kind] = {t: rates(model, test_sets[t], test_feats[t])
                                                    for t in ('cloudy', 'sunny')}
        (out / 'results.json').write_text(json.dumps(results, indent=1))
    report(results, out, Path(args.plots))
    log(f'wrote {out / "results.json"}, {out / "table.md"} and the plots in {args.plots}')
    return 0


KINDS = ('batch', 'incremental (earlier rules)', 'incremental', 'budget (earlier rules)', 'budget')


def report(results: dict, out: Path, plots: Path) -> None:
    """The tables (markdown) and the plots of rate and support vectors against the step."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    steps = results['steps']
    lines = ['| step | test | ' + ' | '.join(f'{k} G-DAS' for k in KINDS) + ' |', '|---|---|' + '---|' * len(KINDS)]
    for st in steps:
        for t in st['tests']:
            unseen = '' if t in st['runs'] else ' (unseen)'
            lines.append(f"| {st['step']} | {t}{unseen} | "
                         + ' | '.join(f"{st['models'][k]['rates'][t]['gdas']:.1f}" for k in KINDS) + ' |')
    lines += ['', 'Each cue alone (batch, earlier rules, incremental):', '',
              '| step | test | CRFH batch | CRFH earlier | CRFH inc | SIFT batch | SIFT earlier | SIFT inc |',
              '|---|---|---|---|---|---|---|---|']
    for st in steps[1:]:
        for t in st['tests']:
            r = [st['models'][k]['rates'][t] for k in ('batch', 'incremental (earlier rules)', 'incremental')]
            lines.append(f"| {st['step']} | {t} | "
                         + ' | '.join(f'{x[c]:.1f}' for c in ('crfh', 'sift') for x in r) + ' |')
    lines += ['', '| step | model | C crfh | gamma crfh | C sift | gamma sift | G-DAS weights |',
              '|---|---|---|---|---|---|---|']
    for st in steps:
        for k in KINDS if st['step'] > 1 else ('batch',):
            ch = st['models'][k]['choice']
            lines.append(f"| {st['step']} | {k} | {ch['C']['crfh']:g} | {ch['gamma']['crfh']:.3g} "
                         f"| {ch['C']['sift']:g} | {ch['gamma']['sift']:.3g} | "
                         f"{', '.join(f'{w:.2f}' for w in ch['weights'])} |")
    lines += ['', "Batch's C and gamma within the near grid of the model updated (one grid step of its choice):", '',
              '| step | chain | crfh | sift |', '|---|---|---|---|']
    for st in steps[1:]:
        for k in ('incremental (earlier rules)', 'incremental'):
            near = st['batch_in_near_grid'][k]
            yes = {c: 'yes' if near[c] else 'no' for c in ('crfh', 'sift')}
            lines.append(f"| {st['step']} | {k} | {yes['crfh']} | {yes['sift']} |")
    lines += ['', '| step | model | SV crfh | SV sift | size (kB) | time (s) | CPU (s) |',
              '|---|---|---|---|---|---|---|']
    for st in steps:
        for k in KINDS if st['step'] > 1 else ('batch',):
            r = st['models'][k]
            lines.append(f"| {st['step']} | {k} | {r['support_vectors']['crfh']} | {r['support_vectors']['sift']} | "
                         f"{r['bytes'] / 1000:.0f} | {r['seconds']:.1f} | {r['cpu_seconds']:.1f} |")
    lines += ['', 'exact reduction of the incremental model removes: '
              + ', '.join(f"step {st['step']}: {st['exact_removed']}" for st in steps)]
    if 'new_place' in results:
        np_ = results['new_place']
        place = np_['place']
        lines += ['', f"new place ({place}) added by update: per-place G-DAS rate on the test runs",
                  '', f'| model | test | {place} | old places (mean) | old places (lowest against batch) |',
                  '|---|---|---|---|---|']
        batch = np_['models']['batch']
        for k, per_test in np_['models'].items():
            for t, r in per_test.items():
                pp = r['per_place_gdas']
                old = [v for q, v in pp.items() if q != place]
                worst = min(v - batch[t]['per_place_gdas'][q] for q, v in pp.items() if q != place)
                lines.append(f"| {k} | {t} | {pp.get(place, float('nan')):.1f} | {np.mean(old):.1f} | "
                             f"{'' if k == 'batch' else f'{worst:+.1f}'} |")
        lines.append(f"\nupdate {np_['update_seconds']:.1f} s, batch {np_['batch_seconds']:.1f} s")
    (out / 'table.md').write_text('\n'.join(lines) + '\n')
    plots.mkdir(parents=True, exist_ok=True)
    numbers = [st['step'] for st in steps]
    tests = steps[-1]['tests']
    styles = {'batch': 'k-o', 'incremental (earlier rules)': 'c:s', 'incremental': 'b-s',
              'budget (earlier rules)': 'm:^', 'budget': 'r-^'}
    fig, axes = plt.subplots(1, len(tests), figsize=(3.2 * len(tests), 3), sharey=True)
    for ax, t in zip(np.atleast_1d(axes), tests):
        for k in KINDS:
            xs = [st['step'] for st in steps if t in st['tests']]
            ys = [st['models'][k]['rates'][t]['gdas'] for st in steps if t in st['tests']]
            ax.plot(xs, ys, styles[k], label=k, ms=4)
        ax.set_title(f'test: {t}')
        ax.set_xlabel('step')
        ax.set_xticks(numbers)
    np.atleast_1d(axes)[0].set_ylabel('G-DAS place-averaged rate (%)')
    np.atleast_1d(axes)[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(plots / 'rate.png', dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(4.5, 3))
    for k, marker, colour in (('batch', 'o', 'k'), ('incremental', 's', 'b'), ('budget', '^', 'r')):
        for c, ls in (('crfh', '-'), ('sift', '--')):
            ax.plot(numbers, [st['models'][k]['support_vectors'][c] for st in steps], color=colour,
                    marker=marker, linestyle=ls, label=f'{k} {c}', ms=4)
    ax.set_xlabel('step')
    ax.set_ylabel('support vectors')
    ax.set_xticks(numbers)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(plots / 'support_vectors.png', dpi=110)
    plt.close(fig)


if __name__ == '__main__':
    sys.exit(main())
