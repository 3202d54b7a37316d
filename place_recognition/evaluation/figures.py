"""The report's figures (the paper's Figs. 4, 5 and 7, risk-coverage, confusion, temporal and novelty panels), drawn
with matplotlib's Agg backend."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from place_recognition.evaluation.report_files import FIGURES  # noqa: E402, F401  (the plots' file names)
from place_recognition.svm.multiclass import METHODS  # noqa: E402

matplotlib.use('Agg')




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
