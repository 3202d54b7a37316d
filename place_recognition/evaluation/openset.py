"""Evaluation of what the model knows it does not know: open set, `reliable`, temporal filtering.

All three are read off a `ScoredSet` (every cue on every frame), by running the open-set cascade
(`runtime.gdas.open_cascade`) of a method at its tau on those values, exactly as `runtime.cascade.Cascade`
decides frame by frame:

* `open_set_metrics`: AUROC of the novelty for known test frames against frames of places the
  model must not know (test frames labelled with a place the model does not have, e.g. the rooms
  an extended simulated drive enters, and the `--unknown` frames), the fraction of those decided
  unknown (`unknown_recall`) and of known frames decided unknown (`known_false_unknown`, by novelty
  or image quality);
* `reliable_metrics`: precision and coverage of the `reliable` flag on the known frames;
* `temporal_metrics`: the temporal filter run over the known test frames in data set order (bag
  stamps, else frame order at the model's frame rate; a test sequence that also holds frames of
  places the model does not know is filtered whole, in order, and rated on its known frames):
  place-averaged rate of the filtered
  decisions, how often the filtered and the true place change, the delay from a true change to the
  filtered one, and the timeline for the report's plot; with two cues also the temporal gate
  (`gate_metrics`: the cascade that skips the costly cue where the filter's prior backs the first
  cue, at the model's gate and over a sweep of gates).
"""
from __future__ import annotations

import numpy as np

from place_recognition.evaluation.metrics import auroc, compute_saving, imageclef_score
from place_recognition.reliability.gate import GATE_GRID, decided_rate, harm_and_help, run_gated
from place_recognition.reliability.novelty import UNKNOWN, OpenDecisions
from place_recognition.reliability.temporal import (
    TemporalFilter,
    filtered_reliable,
    recent_novelty,
    sequence_times,
    since_novel,
    state_dwell,
)
from place_recognition.runtime.gdas import open_cascade
from place_recognition.svm.rates import avg_class_rate


def open_decisions(model, scored, method: str | None = None, mask: np.ndarray | None = None,
                   n_cues: int | None = None) -> OpenDecisions:
    """The open-set cascade of `method` (default: the model's) at the model's tau on the scored frames,
    with its first `n_cues` cues only when given (1: what a frame the temporal gate stops is decided by)."""
    method = method or model.default_method
    cal = model.calibration
    sel = slice(None) if mask is None else np.asarray(mask, bool)
    cues = slice(None) if n_cues is None else slice(0, n_cues)
    per_cue = [v[sel] for v in scored.per_cue(method)][cues]
    d = scored.dissimilarity()[sel][:, cues] if scored.similarity else None
    bad = None if scored.uninformative is None else np.asarray(scored.uninformative, bool)[sel]
    return open_cascade(method, per_cue, model.weights[method][cues], model.tau[method], d, cal.novelty, bad,
                        cal.reliable)


def _concat(a: OpenDecisions, b: OpenDecisions) -> OpenDecisions:
    return OpenDecisions(*[np.r_[x, y] if isinstance(x, np.ndarray) else list(x) + list(y)
                           for x, y in zip(vars(a).values(), vars(b).values())])


def _unknown_decisions(model, scored, unknown_scored, method: str) -> tuple[OpenDecisions | None, int]:
    """Decisions on every frame of a place the model must not know: the test set's own frames of such
    places, then the `unknown_scored` frames; and how many came from the test set."""
    parts = []
    in_test = ~scored.known
    if in_test.any():
        parts.append(open_decisions(model, scored, method, in_test))
    if unknown_scored is not None and len(unknown_scored.y):
        parts.append(open_decisions(model, unknown_scored, method))
    if not parts:
        return None, 0
    return (parts[0] if len(parts) == 1 else _concat(*parts)), int(in_test.sum())


def _rank_novelty(d: OpenDecisions) -> np.ndarray:
    """Novelty for ranking: an uninformative frame ranks as most novel (it is decided unknown)."""
    v = np.where(np.isfinite(d.novelty), d.novelty, -np.inf)
    return np.where(d.uninformative, np.inf, v)


def open_set_metrics(model, scored, unknown_scored=None, method: str | None = None) -> dict:
    """{auroc, unknown_recall, known_false_unknown, ...} (see the module docstring); None where undefined."""
    method = method or model.default_method
    cal = model.calibration
    known = scored.known
    dk = open_decisions(model, scored, method, known)
    out = {'method': method, 'calibrated': cal.novelty is not None,
           'unknown_rate': None if cal.novelty is None else cal.novelty.rate,
           'n_known': int(known.sum()), 'n_unknown': 0,
           'known_false_unknown': float(np.mean(dk.unknown)) if known.any() else None,
           'known_uninformative': float(np.mean(dk.uninformative)) if known.any() else None,
           'novelty_second_cue_fraction': float(np.mean(dk.novelty_triggered)) if known.any() else None,
           'auroc': None, 'unknown_recall': None, 'unknown_uninformative': None, 'auroc_all_frames': {},
           'known_exceed_all_frames': {}}
    if cal.novelty is not None and scored.similarity and known.any():
        # Each set of cues on its own, on every known frame: how often it alone would call a known frame novel.
        dis = scored.dissimilarity()[known]
        for subset in _subsets(len(model.cue_names)):
            _, exceeded = cal.novelty.score(np.where(subset[None, :], dis, np.nan))
            out['known_exceed_all_frames'][_key(model, subset)] = float(np.mean(exceeded))
    du, n_in_test = _unknown_decisions(model, scored, unknown_scored, method)
    out['imageclef'] = _imageclef_per_frame(model, scored, unknown_scored, method, dk, du)
    if du is None:
        return out
    if n_in_test:
        out['n_unknown_in_test'] = n_in_test
    out['n_unknown'] = int(len(du.best))
    out['unknown_recall'] = float(np.mean(du.unknown))
    out['unknown_uninformative'] = float(np.mean(du.uninformative))
    if cal.novelty is None:
        return out
    is_unknown = np.r_[np.zeros(len(dk.best), bool), np.ones(len(du.best), bool)]
    value, _ = auroc(np.r_[_rank_novelty(dk), _rank_novelty(du)], is_unknown)
    out['auroc'] = value
    finite = [v[np.isfinite(v)] for v in (dk.novelty, du.novelty)]
    top = max([1.5] + [float(np.percentile(v, 99)) for v in finite if v.size])
    edges = np.linspace(min([0.0] + [float(v.min()) for v in finite if v.size]), top, 41)
    out['histogram'] = {'edges': edges.tolist(),
                        'known': np.histogram(np.clip(finite[0], edges[0], edges[-1]), edges)[0].tolist(),
                        'unknown': np.histogram(np.clip(finite[1], edges[0], edges[-1]), edges)[0].tolist()}
    # The same score with a fixed set of cues on every frame (all cues are computed in the evaluation).
    dis = np.r_[scored.dissimilarity()[known], scored.dissimilarity()[~known],
                unknown_scored.dissimilarity() if unknown_scored is not None else np.zeros((0, len(model.cue_names)))]
    for subset in _subsets(len(model.cue_names)):
        nov, _ = cal.novelty.score(np.where(subset[None, :], dis, np.nan))
        v = np.where(np.isfinite(nov), nov, -np.inf)
        out['auroc_all_frames'][_key(model, subset)] = auroc(v, is_unknown)[0]
    return out


def _imageclef_per_frame(model, scored, unknown_scored, method: str, dk: OpenDecisions,
                         du: OpenDecisions | None) -> dict:
    """ImageCLEF scores of the per-frame decisions on the known frames, then the unknown ones: with the open-set
    rules (every frame answered, and refraining unless `reliable`) and without them (the cascade's best place)."""
    known = scored.known
    truth = np.r_[scored.y[known], np.full(0 if du is None else len(du.best), -1)]
    d = dk if du is None else _concat(dk, du)
    answer = np.where(d.unknown, -1, d.best)
    plain = [_plain_decisions(model, scored, method, known)]
    if du is not None:
        if (~known).any():
            plain.append(_plain_decisions(model, scored, method, ~known))
        if unknown_scored is not None and len(unknown_scored.y):
            plain.append(_plain_decisions(model, unknown_scored, method, np.ones(len(unknown_scored.y), bool)))
    plain_best = np.concatenate([p.best for p in plain])
    return {'with_open_set': imageclef_score(truth, answer),
            'with_open_set_refrain_unless_reliable': imageclef_score(truth, answer, ~d.reliable),
            'without_open_set': imageclef_score(truth, plain_best),
            'frames': 'the known test frames, then the unknown ones'}


def _plain_decisions(model, scored, method: str, mask: np.ndarray) -> OpenDecisions:
    """The cascade at the model's tau without any open-set rule (no novelty, no image-quality check)."""
    per_cue = [v[np.asarray(mask, bool)] for v in scored.per_cue(method)]
    return open_cascade(method, per_cue, model.weights[method], model.tau[method])


def _subsets(p: int) -> list[np.ndarray]:
    return [np.array([code >> c & 1 for c in range(p)], bool) for code in range(1, 1 << p)]


def _key(model, subset: np.ndarray) -> str:
    return '+'.join(c for c, used in zip(model.cue_names, subset) if used)


def reliable_metrics(model, scored, method: str | None = None, unknown_scored=None) -> dict:
    """{precision, coverage, target_precision, by_method, ...} of the per-frame `reliable` on the known frames,
    and with frames of places the model must not know (the test set's own and `unknown_scored`) the share of
    them flagged reliable (`unknown_flagged`) and the precision counting each of them as an error
    (`precision_with_unknown`)."""
    method = method or model.default_method
    cal = model.calibration
    known = scored.known
    out = {'method': method, 'calibrated': cal.reliable is not None,
           'target_precision': None if cal.reliable is None else cal.reliable.target,
           'precision': None, 'coverage': None, 'by_method': {}, 'n_unknown': 0, 'unknown_flagged': None,
           'precision_with_unknown': None}
    if cal.reliable is None or not known.any():
        return out
    y = scored.y[known]
    for m in model.weights:
        d = open_decisions(model, scored, m, known)
        right = (d.best == y) & ~d.unknown
        stages = {}
        for k in range(1, len(model.cue_names) + 1):
            sel = d.used == k
            r = d.reliable & sel
            stages[str(k)] = {'frames': int(sel.sum()), 'threshold': cal.reliable.thresholds[m][k - 1],
                              'precision': float(np.mean(right[r])) if r.any() else None,
                              'coverage': float(np.mean(r[sel])) if sel.any() else None}
        entry = {'precision': float(np.mean(right[d.reliable])) if d.reliable.any() else None,
                 'coverage': float(np.mean(d.reliable)), 'by_cues_used': stages,
                 'holdout': cal.reliable.holdout.get(m, {})}
        du, _ = _unknown_decisions(model, scored, unknown_scored, m)
        if du is not None:
            flagged = int(du.reliable.sum())
            entry['n_unknown'] = int(len(du.best))
            entry['unknown_flagged'] = flagged / len(du.best)
            total = int(d.reliable.sum()) + flagged
            entry['precision_with_unknown'] = float(np.sum(right[d.reliable]) / total) if total else None
        out['by_method'][m] = entry
    chosen = out['by_method'][method]
    for key in ('precision', 'coverage', 'n_unknown', 'unknown_flagged', 'precision_with_unknown'):
        out[key] = chosen.get(key, out[key])
    return out


def _filtered_run(model, d: OpenDecisions, first: OpenDecisions, times: np.ndarray, method: str,
                  gate: float | None):
    """The model's filter over frames in time order, with the temporal gate `gate` (None: off), as the node runs
    it: (`GatedRun`, filtered reliable). A gated frame is decided by its first cue alone (`first`) and leaves its
    novelty out of the 30 s mean of the familiar conditions, as `TemporalFilter.update` does."""
    filt = TemporalFilter.from_model(model, method)
    run = run_gated(filt, d, first, times, gate)
    g = run.decisions
    reliable = filtered_reliable(run.states, run.posterior, g.best, g.unknown, g.novelty,
                                 filt.evidence.reliable.get(method), len(filt.places), state_dwell(run.states, times),
                                 quiet=since_novel(g.unknown, g.uninformative, times),
                                 recent=recent_novelty(np.where(run.gated, np.nan, g.novelty), times))
    return run, reliable


def run_filter(model, d: OpenDecisions, times: np.ndarray, method: str
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(filtered state index, its posterior, microseconds per update, filtered reliable) over frames in time order,
    every frame through the cascade (no temporal gate)."""
    run, reliable = _filtered_run(model, d, d, times, method, None)
    return run.states, run.posterior, run.update_us, reliable


def run_gated_filter(model, d: OpenDecisions, first: OpenDecisions, times: np.ndarray, method: str,
                     gate: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(filtered state index, filtered reliable) of the model's filter with the temporal gate `gate`."""
    run, reliable = _filtered_run(model, d, first, times, method, gate)
    return run.states, reliable


def _flag_rates(rel: np.ndarray, states: np.ndarray, truth: np.ndarray) -> dict:
    """precision and coverage of a filtered `reliable` on the known frames (truth >= 0), and with the unknown
    ones: the share of them flagged and the precision counting each as an error."""
    known = truth >= 0
    n_unknown = int(np.sum(~known))
    return {'precision': float(np.mean(states[rel & known] == truth[rel & known])) if (rel & known).any() else None,
            'coverage': float(np.mean(rel[known])) if known.any() else None, 'n_unknown': n_unknown,
            'unknown_flagged': float(np.mean(rel[~known])) if n_unknown else None,
            'precision_with_unknown': float(np.sum(rel & (states == truth)) / rel.sum()) if rel.any() else None}


def run_closed_filter(model, d: OpenDecisions, times: np.ndarray, method: str) -> np.ndarray:
    """(n,) the place the model's filter names over the places alone, fed decisions without any open-set rule
    (no novelty, no image-quality check: `_plain_decisions`): the filtered answer without the open-set rules, never
    `unknown`. A loop over frames, as `run_gated`: each update needs the belief the last one left."""
    filt = TemporalFilter.from_model(model, method)
    m = len(filt.places)
    out = np.empty(len(d.best), np.int64)
    for i in range(len(d.best)):
        filt.update_values(d.gaps[i], int(d.used[i]), False, None, None, float(times[i]), None)
        out[i] = int(np.argmax(filt.belief[:m]))
    return out


def gate_metrics(model, d: OpenDecisions, first: OpenDecisions, y: np.ndarray, times: np.ndarray, method: str,
                 cue_ms=None) -> dict:
    """The gated cascade at the model's gate of `method` against the cascade without it, and a sweep of
    gates (the sweep is for reading only: the model's gate was chosen on held-out frames)."""
    m = len(model.places)
    threshold = model.calibration.gate.get(method)

    def row(g: float | None) -> dict:
        run = run_gated(TemporalFilter.from_model(model, method), d, first, times, g)
        fraction = float(np.mean(run.decisions.used > 1)) if len(y) else 0.0
        harm, help_ = harm_and_help(run.decisions, d, y, m)
        return {'gate': g, 'avg_class_rate': decided_rate(run.decisions, y, m), 'harm': harm, 'help': help_,
                'filtered_avg_class_rate': avg_class_rate(y, run.states, m), 'second_cue_fraction': fraction,
                'gated_fraction': float(np.mean(run.gated)) if len(y) else 0.0,
                'compute_saving': compute_saving(cue_ms, [fraction] * (len(model.cues) - 1))}

    without, sweep = row(None), [row(g) for g in GATE_GRID]
    at_model = without if threshold is None else (next((r for r in sweep if r['gate'] == threshold), None)
                                                  or row(threshold))
    return {'method': method, 'gate': threshold, 'at_model_gate': at_model, 'without': without, 'sweep': sweep}


def switches(labels: np.ndarray) -> int:
    labels = np.asarray(labels)
    return int(np.sum(labels[1:] != labels[:-1])) if len(labels) > 1 else 0


def change_delays(true: np.ndarray, decided: np.ndarray) -> list[int]:
    """Per true change at frame t: frames until `decided` first equals the new place (within its run;
    a change never followed counts the whole run)."""
    true, decided = np.asarray(true), np.asarray(decided)
    starts = np.flatnonzero(true[1:] != true[:-1]) + 1
    ends = np.r_[starts[1:], len(true)]
    out = []
    for a, b in zip(starts, ends):
        hit = np.flatnonzero(decided[a:b] == true[a])
        out.append(int(hit[0]) if hit.size else int(b - a))
    return out


def _times(model, scored, mask=None) -> np.ndarray:
    stamps = scored.stamps
    n = len(scored.y)
    t = sequence_times(n, stamps, model.calibration.fps)
    return t if mask is None else t[np.asarray(mask, bool)]


def temporal_metrics(model, scored, unknown_scored=None, method: str | None = None, cue_ms=None) -> dict:
    """The temporal filter on the known test frames in order (see the module docstring), and with more
    than one cue the temporal gate (`gate`, see `gate_metrics`; cue_ms: mean ms per cue, for its saving)."""
    method = method or model.default_method
    known = scored.known
    y = scored.y[known]
    m = len(model.places)
    d = open_decisions(model, scored, method, known)
    # the known frames decided by the first cue alone (what a gated frame is decided by), and without any
    # open-set rule (what the filter without them is fed): each computed once, for every run below
    first = open_decisions(model, scored, method, known, n_cues=1) if len(model.cues) > 1 else None
    plain = _plain_decisions(model, scored, method, known)
    times = _times(model, scored, known)
    if known.all():
        states, posterior, us, rel = run_filter(model, d, times, method)
        seq_truth, seq_states, seq_rel, seq_d = y, states, rel, d
        closed = run_closed_filter(model, plain, times, method)
        seq_open, seq_first, seq_times = d, first, times
    else:       # the whole sequence in order, unknown places included, rated on its known frames
        d_all = open_decisions(model, scored, method)
        s_all, p_all, us, r_all = run_filter(model, d_all, _times(model, scored), method)
        states, posterior, rel = s_all[known], p_all[known], r_all[known]
        inside = ~known
        unknown_in_test = {'frames': int(inside.sum()), 'filtered_unknown_fraction': float(np.mean(s_all[inside] == m)),
                           'raw_unknown_fraction': float(np.mean(d_all.unknown[inside])),
                           'filtered_reliable_fraction': float(np.mean(r_all[inside]))}
        seq_truth, seq_states, seq_rel, seq_d = np.where(known, scored.y, -1), s_all, r_all, d_all
        closed = run_closed_filter(model, _plain_decisions(model, scored, method, np.ones(len(known), bool)),
                                   _times(model, scored), method)
        seq_open, seq_first, seq_times = d_all, (open_decisions(model, scored, method, n_cues=1)
                                                 if len(model.cues) > 1 else None), _times(model, scored)
    raw = np.where(d.unknown, m, d.best)
    out = {'method': method, 'frames': int(len(y)),
           'avg_class_rate': avg_class_rate(y, states, m), 'accuracy': float(np.mean(states == y)),
           'raw_avg_class_rate': avg_class_rate(y, raw, m), 'raw_accuracy': float(np.mean(raw == y)),
           'switches': switches(states), 'raw_switches': switches(raw), 'true_switches': switches(y),
           'delay_frames_median': None, 'delays_frames': change_delays(y, states),
           'filtered_unknown_fraction': float(np.mean(states == m)),
           'update_us_median': float(np.median(us)) if len(us) else None,
           'timeline': {'states': list(model.places) + [UNKNOWN], 'true': y.tolist(), 'raw': raw.tolist(),
                        'filtered': states.tolist(), 'posterior': posterior.tolist()}}
    evidence = model.calibration.evidence
    out['reliable'] = {'threshold': evidence.reliable.get(method) if evidence is not None else None}
    if out['delays_frames']:
        out['delay_frames_median'] = float(np.median(out['delays_frames']))
    if not known.all():
        out['unknown_in_test'] = unknown_in_test
    if first is not None:
        out['gate'] = gate_metrics(model, d, first, y, times, method, cue_ms)
    tail_gated = None
    if unknown_scored is not None and len(unknown_scored.y):
        # The known test sequence followed by the unknown frames: does the filter move to `unknown`?
        du = open_decisions(model, unknown_scored, method)
        both = _concat(d, du)
        t_known = times
        period = float(np.median(np.diff(t_known))) if len(t_known) > 1 else 1.0 / model.calibration.fps
        t_unknown = t_known[-1] + period * (1 + np.arange(len(du.best))) if len(t_known) else \
            period * np.arange(len(du.best))
        s2, _, _, r2 = run_filter(model, both, np.r_[t_known, t_unknown], method)
        tail = s2[len(y):]
        hit = np.flatnonzero(tail == m)
        out['then_unknown'] = {'frames': int(len(tail)), 'filtered_unknown_fraction': float(np.mean(tail == m)),
                               'delay_frames': int(hit[0]) if hit.size else int(len(tail)),
                               'raw_unknown_fraction': float(np.mean(du.unknown)),
                               'filtered_reliable_fraction': float(np.mean(r2[len(y):]))}
        seq_truth = np.r_[seq_truth, np.full(len(tail), -1)]
        seq_states = np.r_[seq_states, tail]
        seq_rel = np.r_[seq_rel, r2[len(y):]]
        seq_d = _concat(seq_d, du)
        if seq_first is not None and model.calibration.gate.get(method) is not None:
            first_both = _concat(first, open_decisions(model, unknown_scored, method, n_cues=1))
            s3, r3 = run_gated_filter(model, both, first_both, np.r_[t_known, t_unknown], method,
                                      model.calibration.gate.get(method))
            tail_gated = (s3[len(y):], r3[len(y):])
        plain_both = _concat(plain, _plain_decisions(model, unknown_scored, method,
                                                     np.ones(len(unknown_scored.y), bool)))
        closed = np.r_[closed, run_closed_filter(model, plain_both, np.r_[t_known, t_unknown], method)[len(y):]]
    # the same with the model's temporal gate, as the node and `classify --temporal` run it
    gate = model.calibration.gate.get(method) if seq_first is not None else None
    if gate is not None:
        g_states, g_rel = run_gated_filter(model, seq_open, seq_first, seq_times, method, gate)
        if tail_gated is not None:
            g_states, g_rel = np.r_[g_states, tail_gated[0]], np.r_[g_rel, tail_gated[1]]
        out['reliable']['with_gate'] = {'gate': gate, **_flag_rates(g_rel, g_states, seq_truth)}
    # every frame the filter was rated on, known and unknown: the reliable flag counting unknown frames as errors
    out['reliable'].update(_flag_rates(seq_rel, seq_states, seq_truth))
    filtered_answer = np.where(seq_states == m, -1, seq_states)
    raw_answer = np.where(seq_d.unknown, -1, seq_d.best)
    out['imageclef'] = {'filtered': imageclef_score(seq_truth, filtered_answer),
                        'filtered_refrain_unless_reliable': imageclef_score(seq_truth, filtered_answer, ~seq_rel),
                        'filtered_without_open_set': imageclef_score(seq_truth, closed),
                        'per_frame': imageclef_score(seq_truth, raw_answer),
                        'per_frame_refrain_unless_reliable': imageclef_score(seq_truth, raw_answer, ~seq_d.reliable),
                        'frames': 'the rated sequence: the test frames in order, then the unknown frames'}
    return out
