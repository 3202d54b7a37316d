"""Rate what the live nodes decided during a bag replay, and check it against the offline cascade.

Inputs are plain data (ROS-free): per frame its true label, the live decision and hypothesis
documents (`wire.decisions.PlaceDecision`) with their arrival times, and the offline cascade's
`Classification` at the same tau. Outputs the `replay --json` document and its report.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from place_recognition.evaluation.metrics import aurc, auroc, confusion_matrix, overall_accuracy, per_place_rate
from place_recognition.evaluation.report_files import LIVE_FILES, LIVE_TITLE, TITLES
from place_recognition.svm.rates import avg_class_rate
from place_recognition.util.files import report_folder_problem
from place_recognition.util.jsonio import jsonable

CONFIDENCE_TOLERANCE = 1e-9
UNKNOWN_COLUMN = 'unknown'      # the confusion column (and timeline row) of decisions outside the model's places


def _stats(values) -> dict:
    v = np.asarray(list(values), np.float64)
    if v.size == 0:
        return {'p50': None, 'p95': None, 'mean': None, 'max': None, 'n': 0}
    return {'p50': float(np.percentile(v, 50)), 'p95': float(np.percentile(v, 95)), 'mean': float(v.mean()),
            'max': float(v.max()), 'n': int(v.size)}


def live_tau(doc) -> float:
    """The tau a live decision was made with ("inf" and "-inf" read as floats; the null tau of an older document
    is taken as +inf when unsure, -inf when confident)."""
    if doc.tau is not None:
        return float(doc.tau)
    return -math.inf if doc.confident else math.inf


def asked_sift(doc) -> bool:
    """Whether the node asked for SIFT on this frame (used it, or flagged why it could not)."""
    return 'sift' in doc.cues or any(f.startswith('sift:') for f in doc.flags)


def compare(live, offline) -> str | None:
    """Why a live decision differs from the offline cascade's, or None when they agree."""
    if isinstance(offline, str):
        return f'offline: {offline}'
    if live.label != offline.label:
        return f'label {live.label} live, {offline.label} offline'
    if list(live.cues) != list(offline.cues):
        return f'cues {"+".join(live.cues)} live, {"+".join(offline.cues)} offline'
    if live.confident != offline.confident:
        return f'confident {live.confident} live, {offline.confident} offline'
    a, b = live.confidence, offline.confidence
    if a is None or not math.isfinite(b):
        if not (a is None and not math.isfinite(b)):
            return f'confidence {a} live, {b} offline'
    elif abs(a - b) > CONFIDENCE_TOLERANCE * max(1.0, abs(b)):
        return f'confidence {a!r} live, {b!r} offline'
    return None


def evaluate_live(frames, recording, places: list[str], offline: dict | None, meta: dict | None = None) -> dict:
    """The replay's result (see README "Bag replay"): rates, SIFT use, latency, drops, live vs offline."""
    index = {p: i for i, p in enumerate(places)}
    keys = list(frames.stamps_ns)
    decided = [k for k in keys if k in recording.decisions]
    rated = [(k, frames.labels[i]) for i, k in enumerate(keys) if k in recording.decisions
             and frames.labels[i] in index]
    unrated_unknown = sum(1 for i, k in enumerate(keys) if k in recording.decisions
                          and frames.labels[i] is not None and frames.labels[i] not in index)
    unlabelled = sum(1 for i, k in enumerate(keys) if k in recording.decisions and frames.labels[i] is None)
    y = np.array([index[label] for _, label in rated], np.int64)
    docs = [recording.decisions[k].doc for k, _ in rated]
    pred = np.array([index.get(d.label, -1) for d in docs], np.int64)
    m = len(places)
    correct = pred == y
    known_pred = pred >= 0
    result: dict = {
        'frames': len(keys), 'decided': len(decided), 'dropped': len(keys) - len(decided),
        'hypotheses': sum(1 for k in keys if k in recording.hypotheses),
        'rated': len(rated), 'unrated_unknown_place': unrated_unknown, 'unlabelled': unlabelled,
        'places': list(places), 'duplicates': recording.duplicates, 'foreign_decisions': recording.foreign,
    }
    if len(rated):
        rate_pred = np.where(known_pred, pred, (y + 1) % m)       # a decision outside the model's places is wrong
        result.update({
            'avg_class_rate': avg_class_rate(y, rate_pred, m), 'accuracy': overall_accuracy(y, rate_pred),
            'per_place_rate': per_place_rate(y, rate_pred, m),
            # columns: the model's places, then `unknown` (every decision outside them): rows sum to the rated frames
            'confusion': confusion_matrix(y, np.where(known_pred, pred, m), m + 1)[:m],
            'confusion_columns': list(places) + [UNKNOWN_COLUMN],
            'decided_unknown': int(np.sum(~known_pred)),
            'confident_fraction': float(np.mean([d.confident for d in docs])),
            'confident_accuracy': (float(np.mean(correct[[d.confident for d in docs]]))
                                   if any(d.confident for d in docs) else None),
        })
        conf = np.array([d.confidence if d.confidence is not None else -np.inf for d in docs])
        result['aurc'] = aurc(conf, correct)
        result['auroc'], result['auroc_note'] = auroc(conf, correct)
    else:
        result.update({'avg_class_rate': None, 'accuracy': None, 'note': 'no decided frame of a known place'})
    result['unknown_place'] = _unknown_place(frames, recording, keys, index)
    all_docs = [recording.decisions[k].doc for k in decided]
    result['sift_fraction'] = float(np.mean([asked_sift(d) for d in all_docs])) if all_docs else None
    result['sift_used_fraction'] = float(np.mean(['sift' in d.cues for d in all_docs])) if all_docs else None
    for key in ('flags', 'notes'):
        counts: dict[str, int] = {}
        for d in all_docs:
            for f in getattr(d, key):
                counts[f] = counts.get(f, 0) + 1
        result[key] = counts
    sift_docs = [d for d in all_docs if 'sift' in d.cues]
    result['latency_ms'] = _stats(d.latency_ms for d in all_docs)
    result['latency_ms_sift_decisions'] = _stats(d.latency_ms for d in sift_docs)
    result['latency_ms_crfh_decisions'] = _stats(d.latency_ms for d in all_docs if 'sift' not in d.cues)
    result['hypothesis_latency_ms'] = _stats(recording.hypotheses[k].doc.latency_ms for k in keys
                                             if k in recording.hypotheses)
    result['end_to_end_ms'] = {
        'hypothesis': _stats(1e3 * (recording.hypotheses[k].at - recording.published_at[k]) for k in keys
                             if k in recording.hypotheses and k in recording.published_at),
        'decision': _stats(1e3 * (recording.decisions[k].at - recording.published_at[k]) for k in decided
                           if k in recording.published_at),
        'decision_sift': _stats(1e3 * (recording.decisions[k].at - recording.published_at[k]) for k in decided
                                if k in recording.published_at and 'sift' in recording.decisions[k].doc.cues),
    }
    order = [recording.decisions[k].doc.frame for k in decided]
    result['decisions_in_frame_order'] = bool(all(a < b for a, b in zip(order, order[1:])))
    if offline is not None:
        mismatches = []
        for k in decided:
            why = compare(recording.decisions[k].doc, offline.get(k, 'not computed'))
            if why is not None:
                mismatches.append({'stamp_ns': k, 'why': why})
        result['live_equals_offline'] = not mismatches if decided else None      # None: no decision to compare
        result['offline_mismatches'] = len(mismatches)
        result['offline_mismatch_examples'] = mismatches[:10]
    else:
        result['live_equals_offline'] = None
    result['node_diagnostics'] = dict(recording.diagnostics)
    result['meta'] = dict(meta or {})
    return jsonable(result)


def _unknown_place(frames, recording, keys: list, index: dict) -> dict | None:
    """What the nodes answered on the decided frames labelled with a place the model does not know: each answer
    naming a known place is wrong there, and a `reliable` one is what must not happen (None: no such frame)."""
    unknown = [(recording.decisions[k].doc, frames.labels[i]) for i, k in enumerate(keys)
               if k in recording.decisions and frames.labels[i] is not None and frames.labels[i] not in index]
    if not unknown:
        return None
    docs = [doc for doc, _ in unknown]
    filtered = [d for d in docs if d.filtered is not None]
    return {'frames': len(docs),
            'decided_unknown_fraction': float(np.mean([d.unknown for d in docs])),
            'reliable_fraction': float(np.mean([bool(d.reliable) for d in docs])),
            'filtered_frames': len(filtered),
            'filtered_unknown_fraction': float(np.mean([d.filtered_unknown for d in filtered])) if filtered else None,
            'filtered_reliable_fraction': (float(np.mean([bool(d.filtered_reliable) for d in filtered]))
                                           if filtered else None),
            'labels': sorted({label for _, label in unknown})}


def comparison_line(result: dict) -> str | None:
    """Whether the live decisions equal the offline cascade, in one line (None: no offline cascade was run)."""
    if 'offline_mismatches' not in result:
        return None
    if not result.get('decided'):
        return 'live decisions equal the offline cascade: nothing to compare (no frame decided)'
    return 'live decisions equal the offline cascade: ' + (
        'yes' if result['live_equals_offline'] else
        f"NO ({result['offline_mismatches']} differ, e.g. {result['offline_mismatch_examples'][:1]})")


def format_live(result: dict) -> str:
    """The terminal summary of a replay."""
    def pct(x):
        return '–' if x is None else f'{100 * x:.1f}%'

    def ms(block):
        return '–' if block.get('p50') is None else f"{block['p50']:.1f} / {block['p95']:.1f}"
    lines = [f"{result['frames']} frames replayed: {result['decided']} decided, {result['dropped']} without a decision "
             f"(dropped or bad); {result['rated']} rated, {result['unrated_unknown_place']} of places the model does "
             f"not know, {result['unlabelled']} unlabelled",
             f"place-averaged rate {pct(result.get('avg_class_rate'))}, accuracy {pct(result.get('accuracy'))}"
             + (f", {result['decided_unknown']} of the rated frames decided unknown" if result.get('decided_unknown')
                else '') + f"; SIFT asked for {pct(result.get('sift_fraction'))} of the frames",
             f"latency p50 / p95 ms: hypothesis {ms(result['hypothesis_latency_ms'])}, "
             f"decision {ms(result['latency_ms'])}, "
             f"decision with SIFT {ms(result['latency_ms_sift_decisions'])} (node clock); end to end: hypothesis "
             f"{ms(result['end_to_end_ms']['hypothesis'])}, decision {ms(result['end_to_end_ms']['decision'])}"]
    unknown = result.get('unknown_place')
    if unknown:
        line = (f"on the {unknown['frames']} frames of places the model does not know: "
                f"{pct(unknown['decided_unknown_fraction'])} decided unknown, {pct(unknown['reliable_fraction'])} "
                'reliable (each a wrong room)')
        if unknown['filtered_frames']:
            line += (f"; filtered {pct(unknown['filtered_unknown_fraction'])} unknown, "
                     f"{pct(unknown['filtered_reliable_fraction'])} filtered reliable")
        lines.append(line)
    if result.get('flags'):
        lines.append('flags: ' + ', '.join(f'{k} x{v}' for k, v in sorted(result['flags'].items())))
    if result.get('notes'):
        lines.append('notes: ' + ', '.join(f'{k} x{v}' for k, v in sorted(result['notes'].items())))
    comparison = comparison_line(result)
    if comparison:
        lines.append(comparison)
    return '\n'.join(lines)


def draw_timeline(ax, places: list[str], frames, recording) -> None:
    """True against decided place per frame on `ax`: a row per model place and an `unknown` row below them
    (decisions outside the model's places, true labels it does not know); red crosses between: no decision."""
    index = {p: i for i, p in enumerate(places)}
    keys = list(frames.stamps_ns)
    t = (np.array(keys, np.float64) - keys[0]) / 1e9
    true_y = [index.get(label, -1) if label is not None else np.nan for label in frames.labels]
    dec = [recording.decisions.get(k) for k in keys]
    ax.plot(t, true_y, color='black', lw=2, label='true place', drawstyle='steps-post')
    for sift, colour, name in ((False, '#2ca02c', 'decided by CRFH'), (True, '#ff7f0e', 'decided with SIFT')):
        pts = [(ti, index.get(d.doc.label, -1)) for ti, d in zip(t, dec)
               if d is not None and ('sift' in d.doc.cues) == sift]
        if pts:
            ax.scatter(*zip(*pts), s=8, color=colour, label=name, zorder=3)
    missing = [ti for ti, d in zip(t, dec) if d is None]
    if missing:
        ax.scatter(missing, [-0.5] * len(missing), marker='x', color='red', s=12, label='no decision')
    # row -1: decisions outside the model's places (and true labels the model does not know); -0.5: no decision
    ax.set_yticks(range(-1, len(places)), [UNKNOWN_COLUMN] + list(places))
    ax.set_xlabel('bag time (s)')
    ax.set_title('live decisions over the replay')
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.2), fontsize=7, ncol=4, frameon=False)


def write_live_report(result: dict, frames, recording, folder, overwrite: bool = False) -> Path:
    """`folder/report.md` with the summary, a timeline of true vs decided places, latency histograms, confusion."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    folder = Path(folder)
    report = folder / 'report.md'
    problem = report_folder_problem(folder, LIVE_FILES, TITLES, overwrite)
    if problem:
        raise FileExistsError(problem)
    folder.mkdir(parents=True, exist_ok=True)
    places = result['places']

    fig, ax = plt.subplots(figsize=(10, 3.6))
    draw_timeline(ax, places, frames, recording)
    fig.tight_layout()
    fig.savefig(folder / 'timeline.png', dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.2))
    series = [('hypothesis', [d.doc.latency_ms for d in recording.hypotheses.values()]),
              ('decision, CRFH only',
               [d.doc.latency_ms for d in recording.decisions.values() if 'sift' not in d.doc.cues]),
              ('decision with SIFT', [d.doc.latency_ms for d in recording.decisions.values() if 'sift' in d.doc.cues])]
    for name, values in series:
        if values:
            ax.hist(values, bins=40, histtype='step', lw=1.5, label=f'{name} (n={len(values)})')
    ax.set_xlabel('latency from image received to message published (ms)')
    ax.set_ylabel('frames')
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / 'latency.png', dpi=110)
    plt.close(fig)

    lines = [LIVE_TITLE, '', '```', format_live(result), '```', '',
             '![timeline](timeline.png)', '', '![latency](latency.png)', '']
    if result.get('confusion') is not None:
        columns = result['confusion_columns']
        lines += ['Confusion (rows: true place, columns: decided place; a row sums to its rated frames)', '',
                  '| true \\ decided | ' + ' | '.join(columns) + ' |', '|---|' + '--:|' * len(columns)]
        for p, row in zip(places, result['confusion']):
            lines.append(f'| {p} | ' + ' | '.join(str(v) for v in row) + ' |')
        lines.append('')
    lines += [f"Model {result['meta'].get('model', '')}, method {result['meta'].get('method', '')}; "
              f"bag {result['meta'].get('bag', '')}, rate {result['meta'].get('rate', '')}.", '']
    report.write_text('\n'.join(lines))
    return report
