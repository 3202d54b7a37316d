"""A model's reliability chosen on its training frames only: novelty, `reliable`, the temporal filter and the gate.

Known frames: the contiguous hold-out stretches of the training frames, each scored by a model trained
without its stretch. Unknown frames (`UnknownFrames`), which the user's own data always gives: each
place left out in turn (its frames scored by a model trained on the other places: unknown rooms of the
same building, `kind='place left out'`), and optionally frames of another building scored by the model
(`kind='other building'`, e.g. the simulated office rendered by the package for a model of a real one).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from place_recognition.data.quality import calibrate_thresholds
from place_recognition.reliability.calibration import Calibration
from place_recognition.reliability.filtered import DEFAULT_POSTERIOR, filtered_reliable_facts
from place_recognition.reliability.gate import choose_gate
from place_recognition.reliability.novelty import (
    DEFAULT_BOUND_CONFIDENCE,
    DEFAULT_COMBINE,
    DEFAULT_FIRST_FAR,
    DEFAULT_MARGIN,
    DEFAULT_SELF_MARGIN,
    DEFAULT_SEND_RATE,
    DEFAULT_TARGET_PRECISION,
    DEFAULT_UNKNOWN_RATE,
    NoveltyCalibration,
    calibrate_novelty,
    calibrate_reliable,
    dissimilarity,
    finite_or_none,
)
from place_recognition.reliability.temporal import (
    DEFAULT_FPS,
    DEFAULT_NOVELTY_CURVE,
    DEFAULT_SMOOTHING,
    TemporalFilter,
    calibrate_evidence,
    fit_transitions,
)
from place_recognition.runtime.gdas import open_cascade
from place_recognition.svm.multiclass import METHODS

PLACE_LEFT_OUT = 'place left out'
OTHER_BUILDING = 'other building'
CHOICE_RULES = ('min', 'last')  # the rules a model with other-building frames chooses from: SIFT must agree
SEND_CHOICES = (None, 0.5)      # the send rates it chooses from (None: the rate)
CHOICE_TOLERANCE = 0.005        # recall within this of the best: the simpler rule (the default, then less SIFT)


@dataclass
class UnknownFrames:
    """Frames of places a model must not know, as the calibration sees them: per method the per-cue
    scores (n, M') or (n, M', M'), the (n, P) largest kernel value of each cue against the support vectors
    of the model that scored them (0 for an empty feature), and which kind they are."""

    kind: str                                  # PLACE_LEFT_OUT or OTHER_BUILDING
    scores: dict[str, list[np.ndarray]]
    similarity: np.ndarray
    uninformative: np.ndarray | None = None
    facts: dict = field(default_factory=dict)  # what they are ('place': the index of the place left out, ...)
    rows: np.ndarray | None = None             # a place left out: its frames' positions among the training frames

    def dissim(self) -> np.ndarray:
        return dissimilarity(self.similarity)

    def __len__(self) -> int:
        return int(len(self.similarity))


def _unknown_recall(method: str, cal: NoveltyCalibration, unknown: Sequence[UnknownFrames], weights, tau) -> float:
    """Fraction decided unknown by the open-set cascade, averaged over the frames of each kind, then over kinds."""
    by_kind: dict[str, list[np.ndarray]] = {}
    for u in unknown:
        d = open_cascade(method, u.scores[method], weights, tau, u.dissim(), cal, u.uninformative)
        by_kind.setdefault(u.kind, []).append(d.unknown)
    return float(np.mean([np.mean(np.concatenate(v)) for v in by_kind.values()])) if by_kind else 0.0


def choose_novelty(cue_names: Sequence[str], dissim: np.ndarray, holdout_scores: dict, weights: dict, taus: dict,
                   method: str, unknown: Sequence[UnknownFrames], rate: float, combine: str,
                   send_rate: float | None, margin: float, self_margin: float = DEFAULT_SELF_MARGIN,
                   first_far: float | None = DEFAULT_FIRST_FAR) -> tuple[NoveltyCalibration, dict]:
    """The novelty calibration of a model, its rule chosen on its own unknown frames.

    Without frames of another building the rule is the one asked for (`combine`, `send_rate`): unknown
    rooms of the same building alone cannot tell which cue separates buildings. A frame that used every cue
    is then decided by `first_far` (`NoveltyCalibration.first_far`: the last cue beyond its own threshold, or
    the first beyond first_far times its own), where the first cue's threshold is its held-out one (send rate
    = rate); None keeps the combined novelty's threshold. With them, every
    combination of `CHOICE_RULES` and `SEND_CHOICES` is calibrated (its thresholds moved towards the other
    building by `margin`) and the one whose open-set cascade of the default method decides most of the
    unknown frames unknown (the mean over kinds: places left out, other building) is kept; within
    `CHOICE_TOLERANCE` of the best, the asked-for rule, then the one sending fewer held-out frames to the
    next cue. Only rules under which the costly cue must find a frame far are candidates (`min`, `last`):
    under `mean` or `max` a first cue that drifts with a new drive decides known frames unknown by itself
    (a 500-frame multifloor model choosing `max` decided 12.6 % of its known test frames unknown). Every
    frame it reads is a training frame or a frame the package rendered.
    """
    foreign = [u for u in unknown if u.kind == OTHER_BUILDING]
    fd = np.concatenate([u.dissim() for u in foreign]) if foreign else None
    asked = calibrate_novelty(list(cue_names), dissim, rate, combine, send_rate, fd, margin, self_margin)
    if not foreign or len(cue_names) < 2:
        if first_far is not None and len(cue_names) > 1 and asked.send_rate == asked.rate:
            asked.first_far = float(first_far)
        return asked, {'rule': 'asked for (no frames of another building to choose on)' if not foreign else
                       'asked for (one cue)', 'combine': asked.combine, 'send_rate': asked.send_rate,
                       'first_far': asked.first_far}
    w, tau = weights[method], taus[method]
    rows = []
    for comb in CHOICE_RULES:
        for send in SEND_CHOICES:
            cal = asked if (comb, send) == (combine, send_rate) else \
                calibrate_novelty(list(cue_names), dissim, rate, comb, send, fd, margin, self_margin)
            known = open_cascade(method, holdout_scores[method], w, tau, dissim, cal)
            rows.append({'combine': comb, 'send_rate': cal.send_rate,
                         'unknown_recall': _unknown_recall(method, cal, unknown, w, tau),
                         'holdout_known_unknown': float(np.mean(known.unknown)),
                         'holdout_second_cue_fraction': float(np.mean(known.used > 1)), '_cal': cal})
    best = max(r['unknown_recall'] for r in rows)
    near = [r for r in rows if r['unknown_recall'] >= best - CHOICE_TOLERANCE]
    pick = min(near, key=lambda r: (r['_cal'] is not asked, r['holdout_second_cue_fraction']))
    facts = {'rule': f'most unknown frames decided unknown ({method}, mean over kinds), within '
                     f'{CHOICE_TOLERANCE:g} the asked-for rule, then the least SIFT',
             'combine': pick['combine'], 'send_rate': pick['send_rate'],
             'candidates': [{k: v for k, v in r.items() if k != '_cal'} for r in rows]}
    return pick['_cal'], facts


def calibrate_model(places: Sequence[str], cue_names: Sequence[str], y: np.ndarray,
                    holdout_scores: dict[str, list[np.ndarray]], holdout_similarity: np.ndarray,
                    weights: dict, taus: dict, sequence_labels: Sequence[str], sequence_times: np.ndarray,
                    holdout_times: np.ndarray, unknown_rate: float = DEFAULT_UNKNOWN_RATE,
                    target_precision: float = DEFAULT_TARGET_PRECISION, fps: float = DEFAULT_FPS,
                    smoothing: float = DEFAULT_SMOOTHING, combine: str = DEFAULT_COMBINE,
                    bound_confidence: float = DEFAULT_BOUND_CONFIDENCE,
                    send_rate: float | None = DEFAULT_SEND_RATE, unknown: Sequence[UnknownFrames] = (),
                    sharpness: np.ndarray | None = None, default_method: str = 'moaa',
                    margin: float = DEFAULT_MARGIN, self_margin: float = DEFAULT_SELF_MARGIN,
                    novelty_curve: dict | None = DEFAULT_NOVELTY_CURVE,
                    filtered_posterior: float | None = DEFAULT_POSTERIOR,
                    kept: dict[str, dict] | None = None, added: Sequence[str] = (),
                    first_far: float | None = DEFAULT_FIRST_FAR) -> tuple[Calibration, dict]:
    """The calibration of a model and the facts about it (stored under `training.calibration`).

    holdout_scores: method -> per-cue held-out scores (n, M) or (n, M, M); holdout_similarity: (n, P)
    largest kernel value of each held-out frame against the support vectors of the model that scored it;
    sequence_labels / sequence_times: the training sequence in drive order (for the transitions);
    holdout_times: seconds of the held-out (training) frames, in the same order as `y` (for the gate);
    unknown: frames of places the model must not know (`UnknownFrames`); sharpness: of the training frames
    (`quality.assess`), for the blur threshold; novelty_curve: the filter's novelty evidence
    (`temporal.novelty_ratio`; None: the step of the exceed rates); filtered_posterior: the posterior of a
    reliable filtered answer (None: the filtered answer is never flagged); kept: per method, the filtered-reliable
    facts of the model an update starts from, whose check of its places left out stands (an update leaves no
    place out: these frames cannot show it either way), and added: the places the update adds, which that
    check never saw (said in `vouches_why`);
    first_far: the per-frame decision rule of a model without another building (`choose_novelty`).
    """
    y = np.asarray(y, np.int64)
    kept = dict(kept or {})
    dissim = dissimilarity(holdout_similarity)
    novelty, novelty_facts = choose_novelty(cue_names, dissim, holdout_scores, weights, taus, default_method,
                                            unknown, unknown_rate, combine, send_rate, margin, self_margin,
                                            first_far)
    foreign = any(u.kind == OTHER_BUILDING for u in unknown)
    left_out = {method: [(int(u.facts['place']), np.asarray(u.rows, np.int64),
                          open_cascade(method, u.scores[method], weights[method], taus[method], u.dissim(), novelty,
                                       u.uninformative))
                         for u in unknown if u.kind == PLACE_LEFT_OUT and u.rows is not None] for method in METHODS}
    holdout_gaps, plain = {}, {}
    for method in METHODS:
        plain[method] = r = open_cascade(method, holdout_scores[method], weights[method], taus[method], dissim,
                                         novelty)
        holdout_gaps[method] = (r.gaps, r.used)
    reliable = calibrate_reliable(plain, y, len(cue_names), target_precision, bound_confidence,
                                  {m: [d for _, _, d in v] for m, v in left_out.items()})
    evidence = calibrate_evidence(holdout_gaps, y, len(cue_names), novelty.holdout_exceed, len(y))
    # the curve is the default in units of the held-out threshold: the longer unit of a final threshold moved
    # by the self margin is undone (the first cue's send threshold is never moved)
    first = cue_names[0] if len(cue_names) > 1 else None
    evidence.novelty_curve = {}
    for key in novelty.threshold if novelty_curve is not None else ():
        stretch = 1.0 if foreign or key == first else 1.0 + self_margin
        evidence.novelty_curve[key] = {'slope': novelty_curve['slope'] * stretch,
                                       'centre': novelty_curve['centre'] / stretch, 'limit': novelty_curve['limit']}
    transitions = fit_transitions(sequence_labels, sequence_times, places, smoothing)
    times = np.asarray(holdout_times, np.float64)
    filtered_facts = {}
    for method in METHODS if filtered_posterior is not None else ():
        facts_m = filtered_reliable_facts(lambda: TemporalFilter(transitions, evidence, method), plain[method],
                                          times, y, left_out[method], target_precision, posterior=filtered_posterior)
        if method in kept:
            before = kept[method]
            vouches = before.get('vouches') is not False
            unchecked = f'; the places it adds were never left out: {", ".join(added)}' if added and vouches else ''
            why = before.get('vouches_why') or ('vouched' if vouches else 'could not vouch')
            facts_m.update(vouches=vouches, vouches_why=f'{why} (kept from the model updated{unchecked})',
                           left_out_frames=before.get('left_out_frames', facts_m['left_out_frames']),
                           left_out_flagged_share=before.get('left_out_flagged_share'))
        # a model whose left-out places the filter vouches for cannot vouch for any place: never set
        evidence.reliable[method] = filtered_posterior if facts_m['vouches'] else None
        filtered_facts[method] = facts_m
    gates, gate_facts = {}, {}
    for method in METHODS:
        if len(cue_names) < 2:
            gates[method], gate_facts[method] = None, {'chosen': None, 'rule': 'one cue: nothing to gate'}
            continue
        first = open_cascade(method, holdout_scores[method][:1], weights[method][:1], taus[method], dissim[:, :1],
                             novelty)
        gates[method], gate_facts[method] = choose_gate(
            lambda: TemporalFilter(transitions, evidence, method), plain[method], first, times, y, len(places))
    quality = calibrate_thresholds(sharpness)
    cal = Calibration(quality, novelty, reliable, transitions, evidence, fps, gates)
    facts = {
        'on': 'contiguous hold-out stretches of the training frames',
        'unknown_rate': float(unknown_rate), 'novelty_holdout_exceed': dict(novelty.holdout_exceed),
        'novelty_combine': novelty.combine, 'novelty_send_rate': novelty.send_rate, 'novelty_choice': novelty_facts,
        'unknown_frames': {kind: int(sum(len(u) for u in unknown if u.kind == kind))
                           for kind in sorted({u.kind for u in unknown})},
        'quality': quality,
        'target_precision': float(target_precision), 'reliable_bound_confidence': float(bound_confidence),
        'reliable_holdout': {m: {k: v for k, v in f.items()} for m, f in reliable.holdout.items()},
        'temporal': {'beta': evidence.beta, 'novelty_curve': novelty_curve, **transitions.facts},
        'filtered_reliable': filtered_facts,
        'gate': gate_facts,
    }
    return cal, finite_or_none(facts)
