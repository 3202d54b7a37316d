"""A Markdown report with the paper's plots (Figs. 4, 5, 7), risk-coverage and a confusion matrix.

`write_report(result, folder)` takes the dict of `results.evaluate_scored` (or the same dict read
back from JSON, where nan is None) and writes `folder/report.md` plus five PNG files beside it.
Plots are drawn headless (matplotlib's Agg backend)."""
from __future__ import annotations

from pathlib import Path

import numpy as np  # noqa: E402

from place_recognition.evaluation.figures import (
    FIGURES,
    _confusion,
    _confusion_choice,
    _cue_label,
    _fig4,
    _fig5,
    _fig7,
    _fix,
    _method_label,
    _methods,
    _novelty,
    _num,
    _pct,
    _risk_coverage,
    _temporal,
)
from place_recognition.evaluation.report_files import EVALUATION_FILES, EVALUATION_TITLE, TITLES  # noqa: E402
from place_recognition.svm.multiclass import METHOD_HELP, METHODS  # noqa: E402
from place_recognition.util.files import report_folder_problem  # noqa: E402


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join(['---'] + ['--:'] * (len(header) - 1)) + '|']
    lines += ['| ' + ' | '.join(str(c) for c in r) + ' |' for r in rows]
    return '\n'.join(lines)


# --------------------------------------------------------------------------- markdown
def _first_at(curve: list[dict], fraction: float, key: str):
    """`key` at the first point whose unsure fraction reaches `fraction`."""
    for p in curve or []:
        f = _num(p.get('unsure_fraction'))
        if f is not None and f >= fraction - 1e-12:
            return p.get(key)
    return None


PEER_LABEL = {'platt': 'Platt probabilities on the CRFH SVM', 'bow': 'bag of visual words (tf-idf, linear SVM)'}


def _value(v) -> str:
    """A short readable form of a peer's `info` value: numbers to 4 significant digits, lists and
    tables summarised (the JSON holds them in full)."""
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = _num(v)
        return '–' if f is None else f'{f:.4g}'
    if isinstance(v, dict):
        return ', '.join(f'{k} {_value(x)}' for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return f'{len(v)} entries (in the JSON)'
    return str(v)


def _peers_markdown(peers: dict, places: list[str]) -> list[str]:
    alternatives = sorted({k[:-len('_aurc')] for p in peers.values() for k in p if k.endswith('_aurc')})
    header = ['peer', 'rate (%)', 'accuracy (%)', 'AURC', 'AUROC', 'classify ms, median', 'classify ms, mean']
    header += [f'{a} confidence: AURC / AUROC' for a in alternatives]
    rows = []
    for name, p in peers.items():
        rows.append([PEER_LABEL.get(name, name), _pct(p.get('avg_class_rate')), _pct(p.get('accuracy')),
                     _fix(p.get('aurc')), _fix(p.get('auroc')), _fix(p.get('classify_ms_median'), 2),
                     _fix(p.get('classify_ms_mean'), 2)]
                    + [f"{_fix(p.get(f'{a}_aurc'))} / {_fix(p.get(f'{a}_auroc'))}" for a in alternatives])
    out = [_table(header, rows), '']
    for name, p in peers.items():
        facts = []
        per_place = p.get('per_place_rate') or []
        if len(per_place) == len(places):
            facts.append('per-place rate ' + ', '.join(f'`{q}` {_pct(r)} %' for q, r in zip(places, per_place)))
        if p.get('auroc_note'):
            facts.append(f"AUROC {p['auroc_note']}")
        info = p.get('info') or {}
        if isinstance(info, dict) and info:
            facts.append('; '.join(f'{k} {_value(v)}' for k, v in info.items()))
        if facts:
            out.append(f'- {PEER_LABEL.get(name, name)} (`{name}`): ' + '; '.join(facts))
    out += ['', 'Confusion matrices and the cross-validation tables of the peers are in the JSON (`peers`).', '']
    return out


def _markdown(result: dict) -> str:
    cues = result.get('cue_names') or []
    places = result.get('places') or []
    rates = result.get('methods') or {}
    out = [EVALUATION_TITLE, '']

    out += ['## Data', '']
    n_test, n_known, n_unknown = result.get('n_test'), result.get('n_known'), result.get('n_unknown_label', 0)
    out.append(f'- Test frames: {n_test} ({n_known} of places the model knows; '
               f'{n_unknown} with a label the model does not know, left out of every rate)')
    unknown = result.get('unknown_labels') or {}
    if unknown:
        out.append('- Unknown labels: ' + ', '.join(f'`{k}` ({v})' for k, v in unknown.items()))
    per_place = result.get('test_frames_per_place') or {}
    out.append(f'- Places ({len(places)}): ' + ', '.join(f'`{p}` ({per_place.get(p, "?")})' for p in places))
    if cues:
        out.append('- Cues, in cascade order: ' + ', '.join(_cue_label(c) for c in cues))
    empty = result.get('empty_feature_fraction') or {}
    if any(_num(v) for v in empty.values()):
        out.append('- Frames with an empty feature: '
                   + ', '.join(f'{_cue_label(c)} {_pct(v)} %' for c, v in empty.items()))
    if result.get('default_method'):
        out.append(f"- Default method: {_method_label(result['default_method'])} (`{result['default_method']}`)")
    meta = result.get('meta') or {}
    skipped = meta.get('test_skipped') or {}
    if skipped:
        out.append(f'- Skipped while reading the test set (not rated): {sum(skipped.values())} ('
                   + ', '.join(f'{k}: {v}' for k, v in skipped.items()) + ')')
    if meta.get('test_frames_in_training'):
        out.append(f"- **{meta['test_frames_in_training']} of the {n_known} rated test frames are training frames "
                   'of the model** (identical images): their rates do not measure recognition of new frames')
    elif meta.get('test_frames_in_training') == 0:
        out.append('- Rated test frames identical to a training frame of the model: none')
    for k, v in meta.items():
        if k not in ('test_skipped', 'test_frames_in_training'):
            out.append(f'- {k}: {_value(v)}')
    out.append('- Rates are place-averaged (each place weighs the same; the paper\'s measure) unless marked '
               '"accuracy" (each frame weighs the same).')
    out.append('')

    weights, tau = result.get('weights') or {}, result.get('tau') or {}
    if weights or tau:
        rows = [[f'{_method_label(m)} (`{m}`)', ', '.join(_fix(a) for a in (weights.get(m) or [])),
                 _fix(tau.get(m))] for m in _methods({**weights, **tau})]
        out += ['Model parameters per method:', '', _table(['method', 'G-DAS weights', 'tau'], rows), '']

    out += ['## Single cues and G-DAS (Fig. 5)', '']
    cols = [c for c in cues if c in rates] + (['gdas'] if 'gdas' in rates else [])
    methods = [m for m in METHODS if any(m in rates.get(c, {}) for c in cols)]
    if cols and methods:
        rows = [[_method_label(m)] + [_pct((rates[c].get(m) or {}).get('avg_class_rate')) for c in cols]
                for m in methods]
        out += ['Place-averaged classification rate (%):', '',
                _table(['method'] + [_cue_label(c) for c in cols], rows), '']
        rows = [[_method_label(m)] + [_pct((rates[c].get(m) or {}).get('accuracy')) for c in cols] for m in methods]
        out += ['Overall accuracy (%):', '', _table(['method'] + [_cue_label(c) for c in cols], rows), '']
    for m, reason in (result.get('methods_unusable') or {}).items():
        out += [f'**{_method_label(m)} (`{m}`) is not usable with this model** (found in training, its rates are '
                f'shown only to make that visible): {reason}', '']
    out += ['![Fig. 5](fig5_gdas.png)', '']

    out += ['## Confidence-based cue integration (Fig. 7)', '']
    casc = result.get('cascade') or {}
    second = _cue_label(cues[1]) if len(cues) > 1 else 'second cue'
    if casc:
        rows = []
        for m in _methods(casc):
            c = casc[m]
            for key, label in (('at_model_tau', 'model tau'), ('at_gdas', 'G-DAS level'),
                               ('oracle', 'ideal confidence')):
                p = c.get(key)
                if p is None:
                    continue
                rows.append([_method_label(m), label, _fix(p.get('tau'), 4), _pct(p.get('sift_fraction')),
                             _pct(p.get('avg_class_rate')), _pct(p.get('compute_saving')),
                             _pct(c.get('crfh_avg_class_rate')), _pct(c.get('gdas_avg_class_rate'))])
        out += [f'"G-DAS level": the smallest fraction of frames using {second} whose rate is within 0.5 points '
                f'of G-DAS on every frame. "Ideal confidence": the bound no confidence can beat, sending on '
                f'only the {_cue_label(cues[0])} mistakes that G-DAS mends, as few as reach the G-DAS level. '
                'Compute saving = 1 - cost(cascade) / cost(G-DAS on every frame), '
                'from the mean measured per-frame extraction and classification times.', '',
                _table(['method', 'at', 'tau', f'% frames with {second}', 'rate (%)', 'compute saving (%)',
                        f'{_cue_label(cues[0])} only (%)', 'G-DAS (%)'], rows), '']
    else:
        out += ['Single-cue model: no cascade.', '']
    out += ['![Fig. 7](fig7_cascade.png)', '']

    out += ['## Confidence (Fig. 4) and selective classification', '']
    conf, conf_g = result.get('confidence') or {}, result.get('confidence_gdas') or {}
    first = _cue_label(cues[0]) if cues else 'first cue'
    if conf:
        header = ['method', f'AURC {first}', f'AUROC {first}', f'{first} rate, confident only, 30 % unsure',
                  f'{first} soft rate, 30 % unsure']
        if conf_g:
            header += ['AURC G-DAS', 'AUROC G-DAS']
        rows = []
        notes = []
        for m in _methods(conf):
            c = conf[m]
            row = [_method_label(m), _fix(c.get('aurc')), _fix(c.get('auroc')),
                   _pct(_first_at(c.get('curve'), 0.3, 'confident_avg_class_rate')),
                   _pct(_first_at(c.get('curve'), 0.3, 'soft_avg_class_rate'))]
            if c.get('auroc_note'):
                notes.append(f"- {_method_label(m)}, {first}: AUROC {c['auroc_note']}")
            if conf_g:
                g = conf_g.get(m) or {}
                row += [_fix(g.get('aurc')), _fix(g.get('auroc'))]
                if g.get('auroc_note'):
                    notes.append(f"- {_method_label(m)}, G-DAS: AUROC {g['auroc_note']}")
            rows.append(row)
        out += ['AURC: mean error rate of the k most confident decisions over k = 1..n (lower is better). '
                'AUROC: how well the confidence separates right from wrong decisions (higher is better).', '',
                _table(header, rows), '']
        if notes:
            out += notes + ['']
    out += ['![Fig. 4](fig4_confidence.png)', '', '![risk-coverage](risk_coverage.png)', '']

    out += _open_markdown(result)

    out += ['## Peers', '']
    peers = {str(k): v for k, v in (result.get('peers') or {}).items() if isinstance(v, dict)}
    if peers:
        out += _peers_markdown(peers, places)
    else:
        out += ['No peer results were given.', '']

    out += ['## Timing', '']
    med, mean = result.get('timing_ms') or {}, result.get('timing_ms_mean') or {}
    if cues and (med or mean):
        rows = [[_cue_label(c), _fix(med.get(f'{c}_extract'), 2), _fix(med.get(f'{c}_classify'), 2),
                 _fix(mean.get(f'{c}_extract'), 2), _fix(mean.get(f'{c}_classify'), 2)] for c in cues]
        out += ['Per frame, in ms (every cue was run on every frame):', '',
                _table(['cue', 'extract median', 'classify median', 'extract mean', 'classify mean'], rows), '']
    else:
        out += ['No timings.', '']

    out += ['## Confusion matrix', '']
    choice = _confusion_choice(result)
    if choice:
        out.append(f'{_cue_label(choice[0])} with {_method_label(choice[1])}; rows = true place.')
        out.append('')
    out += ['![confusion](confusion.png)', '']
    out += ['Methods: ' + '; '.join(f'{_method_label(m)} (`{m}`): {METHOD_HELP[m]}' for m in METHODS), '']
    return '\n'.join(out)


def _open_markdown(result: dict) -> list[str]:
    """The section on uninformative and unknown frames, `reliable` and the temporal filter."""
    out = ['## Knowing what it does not know', '']
    o, r, t = result.get('open_set') or {}, result.get('reliable') or {}, result.get('temporal')
    if not o.get('calibrated'):
        out += ['The model has no novelty / reliable calibration (saved before they existed).', '']
    else:
        rows = [['known test frames decided unknown', _pct(o.get('known_false_unknown')),
                 f"novelty calibrated for {_pct(o.get('unknown_rate'))} % of held-out known frames"],
                ['known test frames uninformative', _pct(o.get('known_uninformative')), 'image-quality check'],
                ['known test frames sent to the next cue by novelty alone', _pct(o.get('novelty_second_cue_fraction')),
                 'extra second-cue work']]
        if o.get('n_unknown'):
            rows += [['unknown frames decided unknown', _pct(o.get('unknown_recall')), f"of {o['n_unknown']}"],
                     ['novelty AUROC, known test vs unknown', _fix(o.get('auroc')), 'cues as the cascade used them']]
            rows += [[f'novelty AUROC with {k} on every frame', _fix(v), ''] for k, v in
                     (o.get('auroc_all_frames') or {}).items()]
        out += [f"Open set ({_method_label(o.get('method'))}):", '', _table(['', 'value (%)', 'note'], rows), '']
        if o.get('n_unknown'):
            out += ['![novelty](novelty.png)', '']
    if r.get('calibrated'):
        rows = [[f'{_method_label(m)} (`{m}`)', _pct(v.get('precision')), _pct(v.get('coverage')),
                 _pct((v.get('holdout') or {}).get('holdout_precision')),
                 _pct((v.get('holdout') or {}).get('holdout_coverage'))] for m, v in (r.get('by_method') or {}).items()]
        out += [f"`reliable` at a target precision of {_pct(r.get('target_precision'))} % (thresholds chosen on "
                'held-out training frames):', '',
                _table(['method', 'precision (%)', 'coverage (%)', 'held-out precision (%)', 'held-out coverage (%)'],
                       rows), '']
        if r.get('n_unknown'):
            out += [f"Of the {r['n_unknown']} unknown frames {_pct(r.get('unknown_flagged'))} % are flagged `reliable` "
                    f"({_method_label(r.get('method'))}); counting each of them as an error, `reliable` is "
                    f"{_pct(r.get('precision_with_unknown'))} % precise.", '']
    per_frame = o.get('imageclef') or {}
    clef = [('per frame, every frame answered', per_frame.get('with_open_set')),
            ('per frame, refraining unless `reliable`', per_frame.get('with_open_set_refrain_unless_reliable')),
            ('per frame without the open-set rules', per_frame.get('without_open_set'))]
    if t:
        clef += [('filtered, every frame answered', (t.get('imageclef') or {}).get('filtered')),
                 ('filtered, refraining unless the filtered answer is reliable',
                  (t.get('imageclef') or {}).get('filtered_refrain_unless_reliable')),
                 ('filtered without the open-set rules', (t.get('imageclef') or {}).get('filtered_without_open_set'))]
    clef = [(name, v) for name, v in clef if v]
    if clef:
        out += ['ImageCLEF 2009 RobotVision score (+1 a right room or `unknown` on an unknown room, -0.5 any other '
                'answer, 0 where refrained):', '',
                _table(['answers', 'score', 'frames', 'right', 'wrong', 'refrained'],
                       [[name, _fix(v['score'], 1), str(v['frames']), str(v['right']), str(v['wrong']),
                         str(v['refrained'])] for name, v in clef]), '']
    if t:
        rows = [['filtered', _pct(t.get('avg_class_rate')), _pct(t.get('accuracy')), str(t.get('switches'))],
                ['per frame', _pct(t.get('raw_avg_class_rate')), _pct(t.get('raw_accuracy')),
                 str(t.get('raw_switches'))],
                ['true', '', '', str(t.get('true_switches'))]]
        out += [f"Temporal filter ({_method_label(t.get('method'))}), {t.get('frames')} test frames in order; median "
                f"delay from a true change to the filtered one: {_fix(t.get('delay_frames_median'), 1)} frames; "
                f"median update {_fix(t.get('update_us_median'), 1)} us:", '',
                _table(['decisions', 'rate (%)', 'accuracy (%)', 'place changes'], rows), '']
        fr = t.get('reliable') or {}
        if fr.get('threshold') is not None:
            line = (f"The filtered answer is `reliable` (posterior >= {_fix(fr['threshold'])}, the frame agreeing) on "
                    f"{_pct(fr.get('coverage'))} % of the known frames, {_pct(fr.get('precision'))} % precise")
            if fr.get('n_unknown'):
                line += (f"; {_pct(fr.get('unknown_flagged'))} % of the {fr['n_unknown']} unknown frames are flagged, "
                         f"{_pct(fr.get('precision_with_unknown'))} % precise counting them as errors")
            out += [line + '.', '']
        u = t.get('then_unknown')
        if u:
            out += [f"Followed by the {u['frames']} unknown frames: filtered unknown on "
                    f"{_pct(u.get('filtered_unknown_fraction'))} % of them "
                    f"(per frame {_pct(u.get('raw_unknown_fraction'))} %), "
                    f"first after {u.get('delay_frames')} frames.", '']
        out += ['![temporal](temporal.png)', '']
        g = t.get('gate')
        if g:
            def row(name, v):
                return [name, _pct(v.get('avg_class_rate')), _pct(v.get('filtered_avg_class_rate')),
                        _pct(v.get('second_cue_fraction')), _pct(v.get('compute_saving'))]
            rows = [row('without the gate', g['without']),
                    row(f"the model's gate ({'off' if g['gate'] is None else _fix(g['gate'])})", g['at_model_gate'])]
            rows += [row(f"gate {_fix(v['gate'])}", v) for v in g.get('sweep') or []]
            out += [f"Temporal gate ({_method_label(g.get('method'))}): an unsure frame whose first-cue place the "
                    "filter's prior backs with at least the gate's probability is decided without the next cue. "
                    "The model's gate was chosen on held-out training frames; the sweep is for reading only:", '',
                    _table(['cascade', 'rate per frame (%)', 'filtered rate (%)', 'frames to the next cue (%)',
                            'compute saving (%)'], rows), '']
    return out


def write_report(result: dict, folder, overwrite: bool = False) -> Path:
    """Write `folder/report.md` and the five PNG plots (plus `novelty.png` with unknown frames and
    `temporal.png` with temporal results); returns the path of report.md.

    Refuses (FileExistsError) when folder/report.md exists, unless overwrite=True.
    """
    folder_s = str(folder)
    folder = Path(folder)
    md = folder / 'report.md'
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f'{folder_s} exists and is not a folder; choose another --report folder')
    problem = report_folder_problem(folder, EVALUATION_FILES, TITLES, overwrite)
    if problem:
        raise FileExistsError(problem)
    folder.mkdir(parents=True, exist_ok=True)
    for name in ('novelty.png', 'temporal.png'):      # a replaced report's plot this result does not draw
        (folder / name).unlink(missing_ok=True)
    for draw, name in zip((_fig4, _fig5, _fig7, _risk_coverage, _confusion), FIGURES):
        draw(result, folder / name)
    if (result.get('open_set') or {}).get('histogram'):
        _novelty(result, folder / 'novelty.png')
    if result.get('temporal'):
        _temporal(result, folder / 'temporal.png')
    md.write_text(_markdown(result), encoding='utf-8')
    return md
