#!/usr/bin/env python3
"""What `update` should choose, measured: C x gamma search rules, G-DAS weight rules and budget rules.

The runs of scripts/incremental_experiment.py (OUT, default build/incremental: training runs cloudy,
sunny, night and 36 cm of 400 frames, every 4th frame trained on; test runs of 200 frames). Features
and the kernel between every training frame and every training or test frame are computed once and
cached in OUT/cache (CRFH: chi-square distances; SIFT: the match kernel at gamma 2^(k/2), k = -4..8).
`train_model` and `update_model` then run unchanged, each cue's `pairwise` answered from the cache
(the same numbers `pairwise` computes, for any subset of the frames), so a rule costs only its SVM fits.

For each rule, the four-step chain (the step-1 batch model updated with each run in turn) is run and
its G-DAS rate (the default method) compared with batch training on every test run seen so far and the
next unseen one, and the new-place case of the experiment (the cloudy run without the kitchen, updated
with the sunny run). The rules are set through the library's options (`UpdateOptions`) where it has
them; the others (coarse to fine, weights at the hold-out maximum, other choices of the kept support
vectors) replace a function of `training.fit` while their chain runs. CPU seconds are of the learning
alone, the kernels being cached. Writes OUT/choices.json and OUT/choices.md.

    python scripts/update_choices.py --out build/incremental
    python scripts/update_choices.py --out build/incremental-111 --seed 111     # the same on other runs
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import incremental_experiment as ie  # noqa: E402  (the runs, the data set join)

SIFT_GAMMAS = tuple(float(2.0 ** (k / 2)) for k in range(-4, 9))


def log(message: str) -> None:
    print(f'[{time.strftime("%H:%M:%S")}] {message}', flush=True)


# --------------------------------------------------------------------------- the cache
def mean_best_distance(ms, bank) -> np.ndarray:
    """(n, n): mean over both sets' descriptors of the squared distance to the best match in the other set
    (|a - b|^2 = 2 - 2 a.b for unit descriptors); NaN where a set is empty."""
    n = len(bank)
    lengths = bank.lengths
    nonempty = np.flatnonzero(lengths > 0)
    out = np.full((n, n), np.nan)
    d = 2.0 - 2.0 * ms.best_ab.astype(np.float64)
    d[~np.isfinite(d)] = np.nan                    # -inf best match: the other set is empty
    sums = np.add.reduceat(d, bank.offsets[nonempty], axis=0)
    half = sums / lengths[nonempty, None]          # (nonempty, n): set i's descriptors against set j
    out[nonempty] = half
    return 0.5 * (out + out.T)


class Cache:
    """Features of the training (every `every`-th) and test frames of every run, and their kernels."""

    def __init__(self, out: Path, every: int, seed: int = 101, frames: int = 400, test_frames: int = 200):
        from place_recognition.cues.cue import make_cue
        from place_recognition.data.dataset import every_nth
        from place_recognition.data.load import load_dataset
        self.cues = {n: make_cue(n) for n in ('crfh', 'sift')}
        self.names = [r[0] for r in ie.RUNS]
        for k, (name, lighting, height, _) in enumerate(ie.RUNS):     # rendered when missing
            ie.render(out / f'train-{name}', lighting, height, seed + k, frames)
            ie.render(out / f'test-{name}', lighting, height, seed + k + ie.TEST_SEED_OFFSET, test_frames)
        self.train_sets = {n: load_dataset(str(out / f'train-{n}' / 'places.lst')) for n in self.names}
        self.test_sets = {n: load_dataset(str(out / f'test-{n}' / 'places.lst')) for n in self.names}
        self.sub = {n: every_nth(d, every) for n, d in self.train_sets.items()}
        folder = out / 'cache' / f'every{every}'
        folder.mkdir(parents=True, exist_ok=True)
        self.train_feats = {n: self._features(folder / f'train-{n}.npz', self.sub[n]) for n in self.names}
        self.test_feats = {n: self._features(folder / f'test-{n}.npz', self.test_sets[n]) for n in self.names}
        self.train_bank = {c: cue.bank([f for n in self.names for f in self.train_feats[n][c]])
                           for c, cue in self.cues.items()}
        self.test_rows = {}
        start = 0
        for n in self.names:
            self.test_rows[n] = np.arange(start, start + len(self.test_sets[n]))
            start += len(self.test_sets[n])
        self.test_bank = {c: cue.bank([f for n in self.names for f in self.test_feats[n][c]])
                          for c, cue in self.cues.items()}
        from place_recognition.training.reduction import feature_keys
        self.index = {c: {} for c in self.cues}
        for c in self.cues:
            for i, k in enumerate(feature_keys(self.train_bank[c])):
                self.index[c].setdefault(k, i)
        self._kernels(folder)

    def _features(self, path: Path, dataset) -> dict:
        """Features of `dataset` (cached in `path`: CRFH keys, counts and pixel counts, SIFT descriptor sets)."""
        from place_recognition.cues.crfh_format import Histogram
        if path.is_file():
            with np.load(path, allow_pickle=False) as data:
                a = {k: data[k] for k in data.files}
            o, d = a['crfh_offsets'], a['sift_offsets']
            return {'crfh': [Histogram(a['crfh_keys'][o[i]:o[i + 1]], a['crfh_counts'][o[i]:o[i + 1]],
                                       int(a['crfh_pixels'][i])) for i in range(len(o) - 1)],
                    'sift': [a['sift_descriptors'][d[i]:d[i + 1]] for i in range(len(d) - 1)]}
        log(f'extracting {len(dataset)} frames of {dataset.root}')
        feats = ie.extract(dataset, list(self.cues.values()))[0]
        h = feats['crfh']
        arrays = {'crfh_keys': np.concatenate([f.keys for f in h]),
                  'crfh_counts': np.concatenate([f.counts for f in h]),
                  'crfh_offsets': np.concatenate([[0], np.cumsum([len(f) for f in h])]).astype(np.int64),
                  'crfh_pixels': np.array([f.n_pixels for f in h], np.int64)}
        arrays.update(self.cues['sift'].bank(feats['sift']).to_arrays('sift_'))
        np.savez(path, **arrays)
        return self._features(path, dataset)

    def _kernels(self, folder: Path) -> None:
        from place_recognition.cues.chi2 import Chi2Distances
        from place_recognition.cues.match import MatchSimilarities
        path = folder / 'kernels.npz'
        if not path.is_file():
            log('chi-square distances')
            arrays = {'crfh_train': Chi2Distances.compute(self.train_bank['crfh'], workers=2).distances,
                      'crfh_test': Chi2Distances.compute(self.test_bank['crfh'], self.train_bank['crfh'],
                                                         workers=2).distances}
            log('match similarities of the training frames')
            ms = MatchSimilarities.compute(self.train_bank['sift'], workers=2)
            arrays['sift_train'] = np.stack([ms.kernel(g) for g in SIFT_GAMMAS])
            arrays['sift_distance'] = mean_best_distance(ms, self.train_bank['sift'])
            del ms
            blocks = []
            for n in self.names:
                log(f'match similarities of the {n} test frames')
                ms = MatchSimilarities.compute(self.test_bank['sift'].subset(self.test_rows[n]),
                                               self.train_bank['sift'], workers=2)
                blocks.append(np.stack([ms.kernel(g) for g in SIFT_GAMMAS]))
                del ms
            arrays['sift_test'] = np.concatenate(blocks, axis=1)
            np.savez(path, **arrays)
        with np.load(path, allow_pickle=False) as data:
            self.k = {k: data[k] for k in data.files}

    def ids(self, cue: str, bank) -> np.ndarray:
        from place_recognition.training.reduction import feature_keys
        return np.array([self.index[cue][k] for k in feature_keys(bank)], np.int64)

    def gamma_index(self, gamma: float) -> int:
        i = int(np.argmin([abs(np.log(g / gamma)) for g in SIFT_GAMMAS]))
        if abs(np.log(SIFT_GAMMAS[i] / gamma)) > 1e-9:
            raise ValueError(f'SIFT gamma {gamma} is not cached')
        return i

    def test_kernel(self, cue: str, test: str, ids: np.ndarray, gamma: float) -> np.ndarray:
        rows = self.test_rows[test]
        if cue == 'crfh':
            return np.exp(-gamma * self.k['crfh_test'][np.ix_(rows, ids)])
        return self.k['sift_test'][self.gamma_index(gamma)][np.ix_(rows, ids)]

    @contextlib.contextmanager
    def answering_pairwise(self):
        """Every cue's `pairwise` answered from the cache while the block runs."""
        from place_recognition.cues import cue as cue_module
        from place_recognition.cues.chi2 import Chi2Distances
        cache = self

        class CachedMatch:
            def __init__(self, a, b):
                self.a, self.b = a, b

            @property
            def shape(self):
                return len(self.a), len(self.b)

            def gamma_grid(self):
                return [0.5, 1.0, 2.0, 4.0, 8.0]

            def kernel(self, gamma):
                return cache.k['sift_train'][cache.gamma_index(gamma)][np.ix_(self.a, self.b)]

        def chi2(a, b=None, workers=1):
            ia = cache.ids('crfh', a)
            ib = ia if b is None else cache.ids('crfh', b)
            return Chi2Distances(cache.k['crfh_train'][np.ix_(ia, ib)].copy())

        def match(a, b=None, workers=1):
            ia = cache.ids('sift', a)
            return CachedMatch(ia, ia if b is None else cache.ids('sift', b))

        saved = cue_module.CRFHCue.pairwise, cue_module.SIFTCue.pairwise
        cue_module.CRFHCue.pairwise, cue_module.SIFTCue.pairwise = staticmethod(chi2), staticmethod(match)
        try:
            yield
        finally:
            cue_module.CRFHCue.pairwise, cue_module.SIFTCue.pairwise = (staticmethod(saved[0]),
                                                                        staticmethod(saved[1]))

    def rates(self, model, test: str, places_of_interest=None) -> dict:
        """Place-averaged rate of G-DAS and each cue (default method) on a test run, from the cached kernels."""
        from place_recognition.runtime.gdas import accumulate
        from place_recognition.svm.multiclass import decide, scores
        from place_recognition.svm.rates import avg_class_rate
        method = model.default_method
        index = {p: i for i, p in enumerate(model.places)}
        y = np.array([index.get(lab, -1) for lab in self.test_sets[test].labels])
        known = y >= 0
        per_cue = []
        for c in model.cues:
            rows = self.test_kernel(c.name, test, self.ids(c.name, c.support_bank), c.svm.gamma)
            f_oaa, f_oao = c.svm.decision_function(rows)
            per_cue.append(scores(method, f_oaa, f_oao, c.dhat_for(method))[known])
        y = y[known]
        m = len(model.places)
        out = {c.name: 100 * avg_class_rate(y, decide(method, v).best, m) for c, v in zip(model.cues, per_cue)}
        out['gap'] = {c.name: float(np.mean(np.diff(np.sort(v, axis=1)[:, -2:], axis=1)))
                      for c, v in zip(model.cues, per_cue)}
        best = decide(method, accumulate(per_cue, model.weights[method])).best
        out['gdas'] = 100 * avg_class_rate(y, best, m)
        out['per_place_gdas'] = {p: 100 * float(np.mean(best[y == j] == j)) for j, p in enumerate(model.places)
                                 if np.any(y == j)}
        return out


# --------------------------------------------------------------------------- the chains
def choice(model) -> dict:
    return {'C': {c.name: float(c.svm.C) for c in model.cues},
            'gamma': {c.name: float(c.svm.gamma) for c in model.cues},
            'weights': [float(w) for w in model.weights[model.default_method]],
            'sv': {c.name: int(len(c.svm.support_)) for c in model.cues}}


def run_batch(cache: Cache, every: int) -> list:
    from place_recognition.training.train import TrainingOptions, train_model
    out = []
    opt = TrainingOptions(every=every, workers=1)
    for s in range(1, len(cache.names) + 1):
        seen = cache.names[:s]
        data = ie.concat([cache.sub[n] for n in seen])
        feats = {c: [f for n in seen for f in cache.train_feats[n][c]] for c in cache.cues}
        t0 = time.process_time()
        with cache.answering_pairwise():
            model = train_model(data, opt, features=feats, sequence=ie.concat([cache.train_sets[n] for n in seen]))
        out.append((model, time.process_time() - t0))
    return out


@contextlib.contextmanager
def patched(patches: dict):
    """`training.fit`'s names replaced by `patches` while the block runs."""
    from place_recognition.training import fit
    saved = {k: getattr(fit, k) for k in patches}
    for k, v in patches.items():
        setattr(fit, k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            setattr(fit, k, v)


def run_chain(cache: Cache, first, every: int, options: dict, patches: dict) -> list:
    from place_recognition.training.incremental import UpdateOptions, update_model
    out = [(first, 0.0)]
    model = first
    for n in cache.names[1:]:
        opt = UpdateOptions(every=every, workers=1, **options)
        t0 = time.process_time()
        with patched(patches), cache.answering_pairwise():
            model = update_model(model, cache.sub[n], opt, features=cache.train_feats[n], sequence=cache.train_sets[n])
        out.append((model, time.process_time() - t0))
    return out


def new_place_models(cache: Cache, every: int, place: str):
    """The cloudy run without `place` trained (before), and batch training on that plus the sunny run."""
    from place_recognition.training.train import TrainingOptions, train_model
    opt = TrainingOptions(every=every, workers=1)
    keep = [i for i, lab in enumerate(cache.sub['cloudy'].labels) if lab != place]
    first = cache.sub['cloudy'].subset(keep)
    first_feats = {c: [cache.train_feats['cloudy'][c][i] for i in keep] for c in cache.cues}
    seq = cache.train_sets['cloudy'].subset([i for i, lab in enumerate(cache.train_sets['cloudy'].labels)
                                             if lab != place])
    with cache.answering_pairwise():
        before = train_model(first, opt, features=first_feats, sequence=seq)
        both = train_model(ie.concat([first, cache.sub['sunny']]), opt,
                           features={c: first_feats[c] + cache.train_feats['sunny'][c] for c in cache.cues},
                           sequence=ie.concat([seq, cache.train_sets['sunny']]))
    return before, both


def run_new_place(cache: Cache, before, every: int, options: dict, patches: dict):
    from place_recognition.training.incremental import UpdateOptions, update_model
    opt = UpdateOptions(every=every, workers=1, **options)
    with patched(patches), cache.answering_pairwise():
        return update_model(before, cache.sub['sunny'], opt, features=cache.train_feats['sunny'],
                            sequence=cache.train_sets['sunny'])


# --------------------------------------------------------------------------- rules the library does not have
def coarse_search(stats, y, n_classes, splits, C_grid, search='full', start=None, progress=False, label='',
                  workers=1, sample_weight=None):
    """Coarse to fine (patched for `fit.search_kernel_parameters`): every other C and gamma of the grid
    (3 x 3 of 5 x 5), then the 3 x 3 block around the best of those."""
    from place_recognition.svm.multiclass import decide
    from place_recognition.svm.rates import avg_class_rate
    from place_recognition.training.folds import CrossValidation, _assemble, _fold_decisions, _parallel_map
    gammas, Cs = list(stats.gamma_grid()), sorted(float(c) for c in C_grid)
    splits = list(splits)
    held = np.unique(np.concatenate([t for _, t in splits]))
    done, kernels = {}, {}

    def evaluate(i, j):
        if (i, j) in done:
            return
        kernels.setdefault(j, stats.kernel(gammas[j]))
        res = _parallel_map(lambda sp: _fold_decisions(kernels[j], y, n_classes, Cs[i], gammas[j], sp[0], sp[1],
                                                       sample_weight), splits, workers)
        oof = _assemble(res, splits, len(y), n_classes)
        done[(i, j)] = (avg_class_rate(y[held], decide('oaa', oof.f_oaa[held]).best, n_classes), oof)

    def best():
        return max(done, key=lambda q: (done[q][0], -Cs[q[0]], -q[1]))
    for i in range(0, len(Cs), 2):
        for j in range(0, len(gammas), 2):
            evaluate(i, j)
    b = best()
    for i in range(max(0, b[0] - 1), min(len(Cs), b[0] + 2)):
        for j in range(max(0, b[1] - 1), min(len(gammas), b[1] + 2)):
            evaluate(i, j)
    i, j = best()
    table = [{'C': Cs[a], 'gamma': gammas[c], 'oof_avg_class_rate': done[(a, c)][0]} for a, c in sorted(done)]
    return CrossValidation(Cs[i], gammas[j], table, kernels[j], done[(i, j)][1])


def best_weights(method, per_cue, y, n_classes, reference=None):
    """G-DAS weights at the hold-out maximum, no one-standard-error rule (patched for `fit.choose_weights`)."""
    from place_recognition.runtime.gdas import accumulate
    from place_recognition.svm.multiclass import decide
    from place_recognition.svm.rates import avg_class_rate
    from place_recognition.training.choices import WEIGHT_GRID
    weights = [1.0]
    for p in range(1, len(per_cue)):
        rates = [avg_class_rate(y, decide(method, accumulate(per_cue[:p + 1], weights + [a])).best, n_classes)
                 for a in WEIGHT_GRID]
        top = max(rates)
        weights.append(min([a for a, r in zip(WEIGHT_GRID, rates) if r == top], key=lambda a: abs(np.log(a))))
    return weights


def _budget_with(keep):
    """`reduction.budget_reduce` projecting onto the support vectors `keep(svm, kernel, y, budget, stands_for)`
    chooses instead of the cover (patched for `fit.budget_reduce`)."""
    from place_recognition.training import reduction

    def reduce(svm, kernel, y, svm_weight, stands_for, budget, rule='project'):
        saved = reduction._choose_kept
        reduction._choose_kept = lambda svm_, kernel_, y_, budget_: keep(svm_, kernel_, y_, budget_, stands_for)
        try:
            return reduction.budget_reduce(svm, kernel, y, svm_weight, stands_for, budget, rule)
        finally:
            reduction._choose_kept = saved
    return reduce


def _shares(labels, n_classes, budget):
    counts = np.bincount(labels, minlength=n_classes)
    share = np.maximum(1, np.floor(budget * counts / counts.sum()).astype(int))
    while share.sum() > budget:
        share[np.argmax(share)] -= 1
    return share


def plain_cover(svm, kernel, y, budget, stands_for):
    """Per place, a greedy facility-location cover of all its support vectors, each weighted by the frames it
    stands for (near duplicates merge into one), not by its coefficient bound."""
    sv, labels = svm.support_, svm.support_labels_
    weight = np.asarray(stands_for, np.float64)[sv]
    k_sv = kernel[np.ix_(sv, sv)]
    keep = np.zeros(len(sv), bool)
    for j, q in enumerate(_shares(labels, svm.n_classes_, budget)):
        members = np.flatnonzero(labels == j)
        sim = k_sv[np.ix_(members, members)]
        covered = np.full(len(members), -np.inf)
        chosen = np.zeros(len(members), bool)
        for _ in range(min(int(q), len(members))):
            gain = (weight[members, None] * np.maximum(sim, covered[:, None])).sum(axis=0)
            gain[chosen] = -np.inf
            c = int(np.argmax(gain))
            chosen[c] = True
            covered = np.maximum(covered, sim[:, c])
        keep[members[chosen]] = True
    return keep


def largest_bound(svm, kernel, y, budget, stands_for):
    """Per place, the support vectors of largest max_m |c_im|."""
    labels = svm.support_labels_
    bound = np.abs(svm.coef_).max(axis=1)
    keep = np.zeros(len(labels), bool)
    for j, q in enumerate(_shares(labels, svm.n_classes_, budget)):
        members = np.flatnonzero(labels == j)
        keep[members[np.argsort(-bound[members])[:q]]] = True
    return keep


EARLIER = {'grid': 'near', 'weights': 'equal', 'fold_rule': 'dealt'}
RULES = {   # name -> (what it is, UpdateOptions fields, patches of training.fit)
    'earlier': ("near grid, weights nearest 1:1, folds dealt kept / new (the earlier rules)", EARLIER, {}),
    'near': ("near grid", {'grid': 'near'}, {}),
    'full': ("full grid", {'grid': 'full'}, {}),
    'coarse': ("coarse to fine", {}, {'search_kernel_parameters': coarse_search}),
    'default': ("climb, weights keeping each cue's say, train's folds (the default)", {}, {}),
    'equal': ("climb, weights nearest 1:1", {'weights': 'equal'}, {}),
    'best': ("climb, weights at the hold-out maximum", {}, {'choose_weights': best_weights}),
    'dealt': ("climb, weights keeping each cue's say, folds dealt kept / new", {'fold_rule': 'dealt'}, {}),
    'budget-earlier': ('budget 150: the earlier rules, retrained on the cover',
                       {**EARLIER, 'budget': 150, 'budget_rule': 'retrain'}, {}),
    'budget-retrain': ('budget 150: retrained on the cover', {'budget': 150, 'budget_rule': 'retrain'}, {}),
    'budget-default': ('budget 150: projected on the cover (the default)', {'budget': 150}, {}),
    'budget-dealt': ('budget 150: projected on the cover, folds dealt kept / new',
                     {'budget': 150, 'fold_rule': 'dealt'}, {}),
    'budget-plain': ('budget 150: projected on a cover weighted by frames', {'budget': 150},
                     {'budget_reduce': _budget_with(plain_cover)}),
    'budget-bound': ('budget 150: projected on the largest coefficient bounds', {'budget': 150},
                     {'budget_reduce': _budget_with(largest_bound)}),
}


def table(results: dict) -> str:
    """Per rule and step: the G-DAS rate against batch's on the test runs seen (lowest, mean) and on the
    unseen one, the update's CPU seconds; then the new place."""
    lines = ['| rule | step 2: seen (lowest, mean), unseen | step 3 | step 4 | CPU s (steps 2-4) |',
             '|---|---|---|---|---|']
    for name, steps in results['rules'].items():
        cells = []
        for st in steps[1:]:
            seen = [st['model'][t] - st['batch'][t] for t in st['model'] if t != st['unseen']]
            unseen = '' if st['unseen'] is None else f", {st['model'][st['unseen']] - st['batch'][st['unseen']]:+.1f}"
            cells.append(f'{min(seen):+.1f}, {np.mean(seen):+.1f}{unseen}')
        cpu = ', '.join(f"{st['cpu_s']:.1f}" for st in steps[1:])
        lines.append(f"| {RULES[name][0]} | " + ' | '.join(cells) + f' | {cpu} |')
    batch_cpu = ', '.join(f"{st['batch_cpu_s']:.1f}" for st in next(iter(results['rules'].values()))[1:])
    lines += ['', f'batch training CPU s (steps 2-4): {batch_cpu}']
    np_ = results['new_place']
    place = np_['place']
    lines += ['', f'| rule | {place}: cloudy, sunny (batch {np_["batch"]["cloudy"][place]:.1f}, '
                  f'{np_["batch"]["sunny"][place]:.1f}) | old places against batch: mean, lowest |', '|---|---|---|']
    for name, per in np_['rules'].items():
        old = [per[t][q] - np_['batch'][t][q] for t in per for q in per[t] if q != place]
        lines.append(f"| {RULES[name][0]} | {per['cloudy'][place]:.1f}, {per['sunny'][place]:.1f} | "
                     f'{np.mean(old):+.1f}, {min(old):+.1f} |')
    return '\n'.join(lines) + '\n'


def summary(cache: Cache, batch: list, chain: list) -> dict:
    steps = []
    for s, ((b, bt), (m, mt)) in enumerate(zip(batch, chain), start=1):
        tests = cache.names[:s + 1]
        rb = {t: cache.rates(b, t) for t in tests}
        rm = {t: cache.rates(m, t) for t in tests}
        steps.append({'step': s, 'unseen': tests[-1] if s < len(cache.names) else None,
                      'batch': {t: r['gdas'] for t, r in rb.items()},
                      'model': {t: r['gdas'] for t, r in rm.items()},
                      'cue': {t: {c: r[c] for c in ('crfh', 'sift')} for t, r in rm.items()},
                      'gap': {t: r['gap'] for t, r in rm.items()},
                      'choice': choice(m), 'batch_choice': choice(b), 'cpu_s': mt, 'batch_cpu_s': bt,
                      'grid_points': {c: len(m.training['cross_validation'][c]['grid']) for c in ('crfh', 'sift')}})
    return steps


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--out', default='build/incremental')
    p.add_argument('--every', type=int, default=4)
    p.add_argument('--rules', default=','.join(RULES), help='comma-separated rules to measure')
    p.add_argument('--json', default=None, help='every number (default OUT/choices.json)')
    p.add_argument('--new-place', default='kitchen', help='room left out of the first run of the new-place case')
    p.add_argument('--seed', type=int, default=101,
                   help="seed of the first training run (the others follow; test runs' are 100 more); default 101, "
                        "the experiment's runs")
    args = p.parse_args()
    out = Path(args.out)
    args.json = args.json or str(out / 'choices.json')
    cache = Cache(out, args.every, args.seed)
    log('batch models')
    batch = run_batch(cache, args.every)
    before, both = new_place_models(cache, args.every, args.new_place)
    tests = ('cloudy', 'sunny')
    results = {'rules': {}, 'new_place': {'place': args.new_place, 'rules': {},
                                          'batch': {t: cache.rates(both, t)['per_place_gdas'] for t in tests},
                                          'before': {t: cache.rates(before, t)['per_place_gdas'] for t in tests}}}
    for name in args.rules.split(','):
        _, options, patches = RULES[name]
        log(f'chain: {name}')
        chain = run_chain(cache, batch[0][0], args.every, options, patches)
        results['rules'][name] = summary(cache, batch, chain)
        upd = run_new_place(cache, before, args.every, options, patches)
        per = {t: cache.rates(upd, t)['per_place_gdas'] for t in ('cloudy', 'sunny')}
        results['new_place']['rules'][name] = per
        batch_np = results['new_place']['batch']
        log('  new place: ' + '  '.join(
            f"{t} {args.new_place} {per[t][args.new_place]:.1f} (batch {batch_np[t][args.new_place]:.1f})"
            f" old worst {min(per[t][q] - batch_np[t][q] for q in per[t] if q != args.new_place):+.1f}"
            for t in per))
        for st in results['rules'][name][1:]:
            diff = ' '.join(f"{t} {st['model'][t] - st['batch'][t]:+.1f}" for t in st['model'])
            log(f"  step {st['step']}: {diff}  C {st['choice']['C']} g "
                f"{ {k: round(v, 2) for k, v in st['choice']['gamma'].items()} } w {st['choice']['weights']} "
                f"| batch C {st['batch_choice']['C']} g "
                f"{ {k: round(v, 2) for k, v in st['batch_choice']['gamma'].items()} }  cpu {st['cpu_s']:.1f}/"
                f"{st['batch_cpu_s']:.1f}")
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1))
    (out / 'choices.md').write_text(table(results))
    print(table(results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
