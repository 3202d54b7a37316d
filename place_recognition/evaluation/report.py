"""A Markdown report with the paper's plots (Figs. 4, 5, 7), risk-coverage and a confusion matrix.

`write_report(result, folder)` takes the dict of `metrics.evaluate_scored` (or the same dict read
back from JSON, where nan is None) and writes `folder/report.md` plus five PNG files beside it.
Plots are drawn headless (matplotlib's Agg backend).
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from ..multiclass import METHOD_HELP, METHODS  # noqa: E402

FIGURES = ('fig4_confidence.png', 'fig5_gdas.png', 'fig7_cascade.png', 'risk_coverage.png', 'confusion.png')
METHOD_LABEL = {'oao': 'OaO', 'oaa': 'OaA', 'moaa': 'modified OaA', 'moaa-oof': 'modified OaA (OOF)'}
COLOURS = {'oao': '#1f77b4', 'oaa': '#ff7f0e', 'moaa': '#2ca02c', 'moaa-oof': '#d62728'}


# --------------------------------------------------------------------------- formatting
def _num(x) -> float | None:
    if x is None:
        return None
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _pct(x, digits: int = 1) -> str:
    f = _num(x)
    return '–' if f is None else f'{100 * f:.{digits}f}'


def _fix(x, digits: int = 3) -> str:
    f = _num(x)
    return '–' if f is None else f'{f:.{digits}f}'


def _cue_label(cue: str) -> str:
    return 'G-DAS' if cue == 'gdas' else cue.upper()


def _method_label(method: str) -> str:
    return METHOD_LABEL.get(method, method)


def _methods(section: dict) -> list[str]:
    """Methods present in a section, in METHODS order first."""
    return [m for m in METHODS if m in section] + [m for m in section if m not in METHODS]


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join(['---'] + ['--:'] * (len(header) - 1)) + '|']
    lines += ['| ' + ' | '.join(str(c) for c in r) + ' |' for r in rows]
    return '\n'.join(lines)


def _series(points: list[dict], x: str, y: str, scale_x: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for p in points or []:
        a, b = _num(p.get(x)), _num(p.get(y))
        if a is not None and b is not None:
            xs.append(scale_x * a)
            ys.append(100.0 * b)
    return np.array(xs), np.array(ys)


def _empty_panel(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha='center', va='center', transform=ax.transAxes, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110, facecolor='white')
    plt.close(fig)


# --------------------------------------------------------------------------- figures
def _fig4(result: dict, path: Path) -> None:
    conf = result.get('confidence') or {}
    conf_g = result.get('confidence_gdas') or {}
    cues = result.get('cue_names') or ['cue']
    hard = (result.get('methods') or {}).get(cues[0], {})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=True)
    panels = (('confident_avg_class_rate', '(a) confident decisions only'),
              ('soft_avg_class_rate', '(b) all decisions, unsure ones right if the true place is in the unsure set'))
    for ax, (key, title) in zip(axes, panels):
        if not conf:
            _empty_panel(ax, 'no confidence results')
            continue
        for method in _methods(conf):
            colour = COLOURS.get(method)
            xs, ys = _series(conf[method].get('curve'), 'unsure_fraction', key)
            ax.plot(xs, ys, color=colour, label=f'{_method_label(method)} ({_cue_label(cues[0])})')
            if method in conf_g:
                xg, yg = _series(conf_g[method].get('curve'), 'unsure_fraction', key)
                ax.plot(xg, yg, color=colour, ls='--', lw=1, alpha=0.7, label=f'{_method_label(method)} (G-DAS)')
            h = _num((hard.get(method) or {}).get('avg_class_rate'))
            if h is not None:
                ax.plot([0], [100 * h], marker='o', color=colour, ms=6, clip_on=False, zorder=5)
        ax.set_xlim(0, 100)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel('% unsure decisions')
        ax.grid(alpha=0.3)
    axes[0].set_ylabel('place-averaged classification rate (%)')
    if conf:
        axes[1].legend(fontsize=7, loc='lower right')
    fig.suptitle('Fig. 4: confidence estimation (hard-decision rates at x = 0)', fontsize=10)
    _save(fig, path)


def _fig5(result: dict, path: Path) -> None:
    rates = result.get('methods') or {}
    cues = [c for c in (result.get('cue_names') or []) if c in rates] + (['gdas'] if 'gdas' in rates else [])
    methods = [m for m in METHODS if any(m in rates[c] for c in cues)]
    fig, ax = plt.subplots(figsize=(10, 4.6))
    if not cues or not methods:
        _empty_panel(ax, 'no hard-decision results')
        _save(fig, path)
        return
    width = 0.8 / len(cues)
    values = []
    for k, cue in enumerate(cues):
        ys = [_num((rates[cue].get(m) or {}).get('avg_class_rate')) for m in methods]
        xs = np.arange(len(methods)) + (k - (len(cues) - 1) / 2) * width
        heights = [100 * v if v is not None else 0.0 for v in ys]
        bars = ax.bar(xs, heights, width * 0.95, label=_cue_label(cue))
        for b, v in zip(bars, ys):
            if v is not None:
                values.append(100 * v)
                ax.text(b.get_x() + b.get_width() / 2, b.get_height(), f'{100 * v:.1f}', ha='center',
                        va='bottom', fontsize=7)
    styles = [':', '-.', '--', (0, (1, 3)), (0, (5, 2, 1, 2))]
    for i, (name, peer) in enumerate((result.get('peers') or {}).items()):
        v = _num((peer or {}).get('avg_class_rate')) if isinstance(peer, dict) else None
        if v is not None:
            values.append(100 * v)
            ax.axhline(100 * v, color='0.3', ls=styles[i % len(styles)], lw=1.2, label=f'peer: {name}')
    ax.set_xticks(np.arange(len(methods)), [_method_label(m) for m in methods])
    low = max(0.0, (min(values) if values else 0.0) - 10.0)
    ax.set_ylim(low, 100.0 + 0.06 * (100.0 - low))
    ax.set_ylabel('place-averaged classification rate (%)')
    ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis='y', alpha=0.3)
    ax.set_title('Fig. 5: single cues and G-DAS per multi-class method', fontsize=10)
    _save(fig, path)


def _fig7(result: dict, path: Path) -> None:
    casc = result.get('cascade') or {}
    cues = result.get('cue_names') or ['cue1', 'cue2']
    second = _cue_label(cues[1]) if len(cues) > 1 else 'second cue'
    methods = _methods(casc)
    if not methods:
        fig, ax = plt.subplots(figsize=(6, 4))
        _empty_panel(ax, 'single-cue model: no cascade')
        _save(fig, path)
        return
    cols = 2 if len(methods) > 1 else 1
    rows = int(math.ceil(len(methods) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.8 * rows), sharey=True, squeeze=False)
    for ax in axes.ravel()[len(methods):]:
        ax.set_visible(False)
    for ax, method in zip(axes.ravel(), methods):
        c = casc[method]
        colour = COLOURS.get(method)
        xs, ys = _series(c.get('curve'), 'sift_fraction', 'avg_class_rate')
        ax.plot(xs, ys, color=colour, label='cascade')
        for key, ls, label in (('crfh_avg_class_rate', ':', f'{_cue_label(cues[0])} only'),
                               ('gdas_avg_class_rate', '--', 'G-DAS, every frame')):
            v = _num(c.get(key))
            if v is not None:
                ax.axhline(100 * v, color='0.35', ls=ls, lw=1, label=label)
        for key, marker, label in (('at_gdas', '*', 'at G-DAS level'), ('at_model_tau', 'o', 'at model tau'),
                                   ('oracle', 'D', 'ideal confidence')):
            p = c.get(key) or {}
            x, y = _num(p.get('sift_fraction')), _num(p.get('avg_class_rate'))
            if x is not None and y is not None:
                ax.plot([100 * x], [100 * y], marker=marker, ms=11 if marker == '*' else 6, color='k',
                        mfc='none' if marker == 'D' else 'k', ls='none', label=f'{label} ({100 * x:.0f} %)', zorder=5)
        gate = ((result.get('temporal') or {}).get('gate') or {})
        if gate.get('method') == method and gate.get('gate') is not None:
            # the cascade as it runs on a robot (open-set rules), in frame order, without and with the gate
            for key, marker, label in (('without', 'x', 'model tau, open-set rules'),
                                       ('at_model_gate', 's', f"... and temporal gate {gate['gate']:g}")):
                x, y = _num(gate[key].get('second_cue_fraction')), _num(gate[key].get('avg_class_rate'))
                if x is not None and y is not None:
                    ax.plot([100 * x], [100 * y], marker=marker, ms=7, color='tab:red', ls='none',
                            label=f'{label} ({100 * x:.0f} %)', zorder=6)
        ax.set_xlim(0, 100)
        ax.set_title(_method_label(method), fontsize=10)
        ax.set_xlabel(f'% frames that used {second}')
        ax.set_ylabel('place-averaged rate (%)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='lower right')
    fig.suptitle(f'Fig. 7: confidence-based cue integration, {_cue_label(cues[0])} first', fontsize=10)
    _save(fig, path)


def _risk_coverage(result: dict, path: Path) -> None:
    cues = result.get('cue_names') or ['cue']
    sections = [(result.get('confidence') or {}, _cue_label(cues[0]))]
    if result.get('confidence_gdas'):
        sections.append((result['confidence_gdas'], 'G-DAS'))
    fig, axes = plt.subplots(1, len(sections), figsize=(5.5 * len(sections), 4.2), sharey=True, squeeze=False)
    for ax, (section, name) in zip(axes[0], sections):
        if not section:
            _empty_panel(ax, 'no confidence results')
            continue
        for method in _methods(section):
            xs, ys = _series(section[method].get('risk_coverage'), 'coverage', 'risk')
            ax.plot(xs, ys, color=COLOURS.get(method),
                    label=f"{_method_label(method)} (AURC {_fix(section[method].get('aurc'))})")
        ax.set_xlim(0, 100)
        ax.set_xlabel('coverage: % most confident decisions kept')
        ax.set_title(f'risk-coverage, {name}', fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc='upper left')
    axes[0, 0].set_ylabel('risk: % wrong among the kept decisions')
    _save(fig, path)


def _confusion_choice(result: dict) -> tuple[str, str] | None:
    rates = result.get('methods') or {}
    cues = result.get('cue_names') or list(rates)
    cue = 'gdas' if 'gdas' in rates else (cues[0] if cues and cues[0] in rates else None)
    if cue is None or not rates.get(cue):
        return None
    default = result.get('default_method')
    if default in rates[cue]:
        return cue, default
    best = max(rates[cue], key=lambda m: _num(rates[cue][m].get('avg_class_rate')) or -1.0)
    return cue, best


def _confusion(result: dict, path: Path) -> None:
    choice = _confusion_choice(result)
    places = result.get('places') or []
    fig, ax = plt.subplots(figsize=(max(4.5, 0.9 * len(places) + 2.5), max(3.8, 0.8 * len(places) + 2)))
    cm = None
    if choice is not None:
        cm = np.asarray(result['methods'][choice[0]][choice[1]].get('confusion') or [], np.float64)
    if cm is None or cm.ndim != 2 or cm.size == 0:
        _empty_panel(ax, 'no confusion matrix')
        _save(fig, path)
        return
    n = cm.sum(axis=1, keepdims=True)
    norm = np.divide(cm, n, out=np.zeros_like(cm), where=n > 0)
    im = ax.imshow(norm, cmap='Blues', vmin=0, vmax=1)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(j, i, f'{int(cm[i, j])}', ha='center', va='center', fontsize=8,
                    color='white' if norm[i, j] > 0.5 else 'black')
    labels = places if len(places) == cm.shape[0] else [str(i) for i in range(cm.shape[0])]
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha='right')
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel('decided place')
    ax.set_ylabel('true place')
    fig.colorbar(im, ax=ax, label='fraction of the true place')
    ax.set_title(f'confusion: {_cue_label(choice[0])}, {_method_label(choice[1])}', fontsize=10)
    _save(fig, path)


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
    out = ['# Place recognition evaluation', '']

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
        out.append('- Frames with an empty feature: ' + ', '.join(f'{_cue_label(c)} {_pct(v)} %' for c, v in empty.items()))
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


def _temporal(result: dict, path: Path) -> None:
    """Filtered against per-frame decisions over time, with the true place."""
    t = (result.get('temporal') or {}).get('timeline') or {}
    states = t.get('states') or []
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(11, 4.8), sharex=True, gridspec_kw={'height_ratios': [3, 1]})
    if not t.get('true'):
        _empty_panel(ax, 'no temporal results')
        _save(fig, path)
        return
    x = np.arange(len(t['true']))
    ax.step(x, t['true'], where='mid', color='black', lw=3, alpha=0.25, label='true place')
    ax.plot(x, t['raw'], '.', color='#ff7f0e', ms=3.5, label='per-frame decision')
    ax.step(x, t['filtered'], where='mid', color='#1f77b4', lw=1.3, label='filtered')
    ax.set_yticks(range(len(states)), states)
    ax.set_ylim(-0.5, len(states) - 0.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper left', ncol=3)
    r = result['temporal']
    ax.set_title(f"temporal filter ({_method_label(r.get('method'))}): filtered {_pct(r.get('avg_class_rate'))} %, "
                 f"per frame {_pct(r.get('raw_avg_class_rate'))} % (place-averaged)", fontsize=10)
    bx.plot(x, t.get('posterior') or [], color='#1f77b4', lw=1)
    bx.set_ylim(0, 1.02)
    bx.set_ylabel('posterior')
    bx.set_xlabel('test frame (in order)')
    bx.grid(alpha=0.3)
    _save(fig, path)


def _novelty(result: dict, path: Path) -> None:
    """Histogram of the novelty of known test frames and of unknown frames."""
    h = (result.get('open_set') or {}).get('histogram') or {}
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    if not h.get('edges'):
        _empty_panel(ax, 'no unknown frames')
        _save(fig, path)
        return
    edges = np.asarray(h['edges'], np.float64)
    for key, colour, label in (('known', '#2ca02c', 'known places (test)'), ('unknown', '#d62728', 'unknown places')):
        counts = np.asarray(h[key], np.float64)
        total = counts.sum()
        ax.stairs(counts / total if total else counts, edges, color=colour, label=f'{label} ({int(total)})', lw=1.5)
    ax.axvline(1.0, color='black', ls='--', lw=1, label='threshold (novelty 1)')
    ax.set_xlabel('novelty (last bin: at or above)')
    ax.set_ylabel('fraction of frames')
    ax.set_title(f"novelty: AUROC {_fix((result.get('open_set') or {}).get('auroc'))}", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(fig, path)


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
    if t:
        rows = [['filtered', _pct(t.get('avg_class_rate')), _pct(t.get('accuracy')), str(t.get('switches'))],
                ['per frame', _pct(t.get('raw_avg_class_rate')), _pct(t.get('raw_accuracy')), str(t.get('raw_switches'))],
                ['true', '', '', str(t.get('true_switches'))]]
        out += [f"Temporal filter ({_method_label(t.get('method'))}), {t.get('frames')} test frames in order; median "
                f"delay from a true change to the filtered one: {_fix(t.get('delay_frames_median'), 1)} frames; "
                f"median update {_fix(t.get('update_us_median'), 1)} us:", '',
                _table(['decisions', 'rate (%)', 'accuracy (%)', 'place changes'], rows), '']
        u = t.get('then_unknown')
        if u:
            out += [f"Followed by the {u['frames']} unknown frames: filtered unknown on "
                    f"{_pct(u.get('filtered_unknown_fraction'))} % of them (per frame {_pct(u.get('raw_unknown_fraction'))} %), "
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
    if md.exists() and not overwrite:
        raise FileExistsError(f'{folder_s}/report.md exists; choose another --report folder')
    folder.mkdir(parents=True, exist_ok=True)
    for draw, name in zip((_fig4, _fig5, _fig7, _risk_coverage, _confusion), FIGURES):
        draw(result, folder / name)
    if (result.get('open_set') or {}).get('histogram'):
        _novelty(result, folder / 'novelty.png')
    if result.get('temporal'):
        _temporal(result, folder / 'temporal.png')
    md.write_text(_markdown(result), encoding='utf-8')
    return md
