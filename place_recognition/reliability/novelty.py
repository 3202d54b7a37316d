"""Knowing what the model does not know: a novelty score for unknown places and the `reliable` flag.

Novelty (open set). Each cue's SVMs hold the features of their support vectors; with C chosen by
cross-validation nearly every training frame is one. A frame of a place the model was never shown
is far from all of them, so each cue gives the kernel-induced dissimilarity to its nearest support
vector, d_c = -log max_sv K_c(x, sv) (0 for a copy of a support vector; gamma * chi2 distance for
CRFH). Each d_c is standardised with the median and interquartile range of the held-out training
frames, z_c = (d_c - median_c) / IQR_c, and the cues that were computed are combined (`combine_z`;
by default their minimum, s = min_c z_c: a frame is novel only when every cue computed finds it far
from what the model holds; 'mean', 'max' and 'last' are the alternatives). For each final set of
cues S, the threshold t_S is the (1 - rate) quantile of s over the held-out frames (the training
set's contiguous hold-out stretches, as for tau), so about `rate` of known-place frames exceed it.
The cascade's first cues (CRFH of crfh, sift) may get the (1 - send_rate) quantile instead
(default: send rate = rate): with e.g. 0.5 a frame CRFH finds even mildly novel is sent on to SIFT
and judged with both cues, since CRFH alone is fooled by look-alikes; its own threshold then decides
only frames whose SIFT feature is empty. The score reported is normalised,
novelty = (s - c_S) / (t_S - c_S) with c_S the held-out median of s: 0 is a typical known-place frame,
above 1 the frame is decided `unknown`. Where t_S is a send threshold above the rate (at the median for
a send rate of 0.5, where it would be no unit at all) the unit is the (1 - rate) quantile instead
(`unit`), so the novelty of every set of cues is on the same scale; the decision is still t_S's. A
feature that is empty (no SIFT points) says nothing about novelty and is left out of S.

A calibration with `first_far` decides a frame that used every cue differently (the per-frame decision
rule of a model calibrated without another building): unknown when the last cue alone is beyond its own
threshold, or the first cue alone beyond `first_far` times its own (in units of its held-out median to its
threshold), whatever s says. The reported novelty stays s's, since the temporal filter weighs it: the
filter needs every cue's agreement (the other building is far in both), a single frame's decision needs
one cue it can trust (the unknown rooms of one building are far only for SIFT, a change of light or
camera height moves the known frames away from CRFH, and a frame of another building is far beyond
anything for CRFH).

Reliable. Separate from tau (which decides when to spend the next cue), a final decision is
`reliable` when its accumulated confidence is at least a threshold chosen on the held-out frames
for a target precision: per method and per number of cues the decision used (the accumulated
scores of one and of two cues live on different scales), the smallest threshold whose held-out
decisions at or above it reach `target` by the one-sided Clopper-Pearson lower limit of their precision
at `bound_confidence` (default 0.5: at a 99 % target at least 69 held-out decisions of that stage above it
without an error, so that a threshold a few lucky held-out frames would set is not taken; 0: the point
precision). A frame decided unknown or uninformative is never reliable.

`runtime.gdas.open_cascade` runs the cascade with both on arrays of per-frame values (training calibrates on
it, the evaluation scores with it; `OpenDecisions` is what it returns); `runtime.cascade.Cascade` does the same
frame by frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Sequence

import numpy as np

from place_recognition.svm.multiclass import METHODS

UNKNOWN = 'unknown'
DEFAULT_UNKNOWN_RATE = 0.003
DEFAULT_TARGET_PRECISION = 0.99
DEFAULT_COMBINE = 'min'
DEFAULT_SEND_RATE = None           # None: the unknown rate; e.g. 0.5: CRFH sends a frame on above its held-out median
COMBINE_RULES = ('min', 'mean', 'max', 'last')
DEFAULT_MARGIN = 0.75              # share of the way from the held-out threshold to the other building's edge
FOREIGN_QUANTILE = 0.05            # the other building's edge: this quantile of its combined scores
DEFAULT_SELF_MARGIN = 0.1          # without another building: a final threshold this share further from the median
DEFAULT_BOUND_CONFIDENCE = 0.5     # the one-sided 50 % Clopper-Pearson lower limit (0: the point precision)
DEFAULT_FIRST_FAR = 2.75           # without another building: the first cue alone decides beyond 2.75 x its threshold
_MIN_SPREAD = 1e-9


def combine_z(z: np.ndarray, rule: str) -> np.ndarray:
    """(n, k) standardised dissimilarities of the informative cues of one subset -> (n,) combined score.

    'min': far in every cue; 'mean': far on average (far in both cues, or very far in one); 'max': far
    in any cue; 'last': the last cue of the subset in cascade order alone (the costliest, e.g. SIFT).
    """
    z = np.asarray(z, np.float64)
    if rule == 'min':
        return np.min(z, axis=1)
    if rule == 'mean':
        return np.mean(z, axis=1)
    if rule == 'max':
        return np.max(z, axis=1)
    if rule == 'last':
        return z[:, -1]
    raise ValueError(f'unknown novelty combination {rule!r} (one of {", ".join(COMBINE_RULES)})')


def dissimilarity(similarity) -> np.ndarray:
    """d = -log(largest kernel value against the support vectors); inf where it is 0 (empty feature)."""
    s = np.asarray(similarity, np.float64)
    with np.errstate(divide='ignore'):
        return np.where(s > 0, -np.log(np.clip(s, 1e-300, None)), np.inf)


def subset_key(names: Sequence[str]) -> str:
    """'crfh+sift': the key of a set of cues (in cascade order) in the calibration tables."""
    return '+'.join(names)


def finite_or_none(obj):
    """Nested dicts/lists with nan and +-inf replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    return obj


# --------------------------------------------------------------------------- novelty
@dataclass
class NoveltyCalibration:
    """Per-cue standardisation and, per set of cues, the centre and threshold of the combined score."""

    cues: list[str]
    median: list[float]
    scale: list[float]
    center: dict[str, float]         # subset key -> held-out median of s
    threshold: dict[str, float]      # subset key -> (1 - rate) quantile of s
    holdout_exceed: dict[str, float]  # subset key -> fraction of held-out frames above the threshold
    rate: float
    n_holdout: int
    combine: str = DEFAULT_COMBINE    # how the informative cues' z are combined (`combine_z`)
    send_rate: float | None = None    # held-out rate of the cascade's first cues' thresholds (None: rate)
    first_far: float | None = None    # the decision rule of frames with every cue (None: novelty > 1)
    unit: dict[str, float] = field(default_factory=dict)   # key -> the (1 - rate) quantile of s, where the
    #                                   threshold is a send threshold above it: the reported novelty's unit

    def standardise(self, dissim: np.ndarray) -> np.ndarray:
        """(n, P) dissimilarities -> z, nan where a cue's feature was empty (d = inf) or not computed (nan)."""
        d = np.asarray(dissim, np.float64)
        z = (d - np.asarray(self.median)[None, :d.shape[1]]) / np.asarray(self.scale)[None, :d.shape[1]]
        z[~np.isfinite(d)] = np.nan
        return z

    def score(self, dissim: np.ndarray, computed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(novelty, exceeded) of n frames from (n, P) dissimilarities; `computed` (n, P) marks the cues used.

        novelty is nan (and exceeded False) for a frame none of whose computed cues is informative.
        """
        z = self.standardise(dissim)
        if computed is not None:
            z = np.where(np.asarray(computed, bool), z, np.nan)
        n, p = z.shape
        novelty, exceeded = np.full(n, np.nan), np.zeros(n, bool)
        valid = ~np.isnan(z)
        codes = valid @ (1 << np.arange(p))
        for code in np.unique(codes):
            if code == 0:
                continue
            rows = codes == code
            key = subset_key([self.cues[c] for c in range(p) if code >> c & 1])
            s = combine_z(z[rows][:, [c for c in range(p) if code >> c & 1]], self.combine)
            centre, thr = self.center[key], self.threshold[key]
            exceeded[rows] = (s - centre) / max(thr - centre, _MIN_SPREAD) > 1.0
            novelty[rows] = (s - centre) / max(self.unit.get(key, thr) - centre, _MIN_SPREAD)
        if self.first_far is not None and p > 1:
            every = codes == (1 << p) - 1
            if every.any():
                exceeded[every] = (self._own(z[every], p - 1) > 1.0) | (self._own(z[every], 0) > self.first_far)
        return novelty, exceeded

    def _own(self, z: np.ndarray, c: int) -> np.ndarray:
        """Cue c's own normalised novelty (its held-out median 0, its threshold 1)."""
        key = self.cues[c]
        centre, thr = self.center[key], self.threshold[key]
        return (z[:, c] - centre) / max(thr - centre, _MIN_SPREAD)

    def to_dict(self) -> dict:
        return {'cues': list(self.cues), 'median': [float(v) for v in self.median],
                'scale': [float(v) for v in self.scale], 'center': {k: float(v) for k, v in self.center.items()},
                'threshold': {k: float(v) for k, v in self.threshold.items()},
                'holdout_exceed': {k: float(v) for k, v in self.holdout_exceed.items()},
                'rate': float(self.rate), 'n_holdout': int(self.n_holdout), 'combine': self.combine,
                'send_rate': float(self.rate if self.send_rate is None else self.send_rate),
                **({} if self.first_far is None else {'first_far': float(self.first_far)}),
                **({'unit': {k: float(v) for k, v in self.unit.items()}} if self.unit else {})}

    @classmethod
    def from_dict(cls, d: dict, cues: Sequence[str]) -> 'NoveltyCalibration':
        """Rebuild and check a `to_dict()` document for a model with these cues (ValueError if wrong)."""
        try:
            out = cls([str(c) for c in d['cues']], [float(v) for v in d['median']], [float(v) for v in d['scale']],
                      {str(k): float(v) for k, v in d['center'].items()},
                      {str(k): float(v) for k, v in d['threshold'].items()},
                      {str(k): float(v) for k, v in d.get('holdout_exceed', {}).items()},
                      float(d['rate']), int(d.get('n_holdout', 0)), str(d.get('combine', 'min')),
                      float(d.get('send_rate', d['rate'])),
                      None if d.get('first_far') is None else float(d['first_far']),
                      {str(k): float(v) for k, v in (d.get('unit') or {}).items()})
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
            raise ValueError(f'malformed novelty calibration ({type(e).__name__}: {e})') from None
        if out.cues != list(cues):
            raise ValueError(f'novelty calibration is for cues {out.cues}, the model has {list(cues)}')
        p = len(out.cues)
        if len(out.median) != p or len(out.scale) != p or not all(np.isfinite(out.median)) \
                or not all(np.isfinite(s) and s > 0 for s in out.scale):
            raise ValueError('novelty calibration needs a finite median and a positive scale per cue')
        for key in _subset_keys(out.cues):
            for what in (out.center, out.threshold):
                if key not in what or not np.isfinite(what[key]):
                    raise ValueError(f'novelty calibration has no finite centre and threshold for cues {key!r}')
            if out.threshold[key] < out.center[key]:      # the threshold is a quantile above the centre
                raise ValueError(f'novelty threshold for cues {key!r} is below its centre')
        for key, v in out.unit.items():
            if key not in out.center or not np.isfinite(v) or v < out.center[key]:
                raise ValueError(f'novelty unit for cues {key!r} must be a finite value above its centre')
        if out.combine not in COMBINE_RULES:
            raise ValueError(f'novelty combination must be one of {", ".join(COMBINE_RULES)}, got {out.combine!r}')
        if not out.rate <= out.send_rate < 1:
            raise ValueError(f'novelty send rate must be in [rate, 1), got {out.send_rate}')
        if not 0 < out.rate < 1:
            raise ValueError(f'novelty rate must be in (0, 1), got {out.rate}')
        if out.first_far is not None and not (np.isfinite(out.first_far) and out.first_far >= 1):
            raise ValueError(f'novelty first_far must be a finite number >= 1, got {out.first_far}')
        return out


def _subset_keys(cues: Sequence[str]) -> list[str]:
    return [subset_key([cues[i] for i in combo]) for r in range(1, len(cues) + 1)
            for combo in combinations(range(len(cues)), r)]


def calibrate_novelty(cues: Sequence[str], holdout_dissim: np.ndarray, rate: float = DEFAULT_UNKNOWN_RATE,
                      combine: str = DEFAULT_COMBINE, send_rate: float | None = DEFAULT_SEND_RATE,
                      foreign_dissim: np.ndarray | None = None, margin: float = DEFAULT_MARGIN,
                      self_margin: float = DEFAULT_SELF_MARGIN) -> NoveltyCalibration:
    """Novelty calibration from the (n, P) held-out dissimilarities of known-place training frames.

    The threshold of a set of cues the cascade can still add to (its first cues: 'crfh' of crfh, sift)
    is the (1 - send_rate) quantile: above it a frame is sent on to the next cue, whose combined score
    decides; of every other set (the final ones) the (1 - rate) quantile. With `foreign_dissim`, the
    dissimilarities of frames of another building scored by the model, a final threshold below their
    `FOREIGN_QUANTILE` quantile is moved up towards it by `margin` of the way: known frames of a new drive
    (another light, a stretch the training frames did not reach) spread further than the held-out
    ones, and the other building shows how much room there is before its frames begin. Without it, every
    final threshold is moved up by `self_margin` of its distance from the held-out median instead.
    """
    if combine not in COMBINE_RULES:
        raise ValueError(f'novelty combination must be one of {", ".join(COMBINE_RULES)}, got {combine!r}')
    if not 0 < rate < 0.5:
        raise ValueError(f'the unknown rate must be in (0, 0.5), got {rate}')
    send = float(rate if send_rate is None else send_rate)
    if not rate <= send < 1:
        raise ValueError(f'the send rate must be in [rate, 1), got {send_rate}')
    if not 0 <= margin < 1:
        raise ValueError(f'the novelty margin must be in [0, 1), got {margin}')
    if not 0 <= self_margin < 1:
        raise ValueError(f'the novelty self margin must be in [0, 1), got {self_margin}')
    d = np.asarray(holdout_dissim, np.float64)
    median, scale = [], []
    for c in range(d.shape[1]):
        v = d[np.isfinite(d[:, c]), c]
        if v.size < 2:
            raise ValueError(f'cue {cues[c]!r}: fewer than two held-out frames with a feature; cannot calibrate '
                             'novelty')
        q25, q50, q75 = np.percentile(v, [25, 50, 75])
        spread = q75 - q25
        if not spread > 0:
            spread = max(float(np.std(v)), 1e-6 * max(abs(q50), 1.0))
        median.append(float(q50))
        scale.append(float(spread))
    cal = NoveltyCalibration(list(cues), median, scale, {}, {}, {}, float(rate), int(len(d)), combine, send)
    z = cal.standardise(d)
    zf = None if foreign_dissim is None else cal.standardise(np.asarray(foreign_dissim, np.float64))
    for r in range(1, len(cues) + 1):
        for combo in combinations(range(len(cues)), r):
            key = subset_key([cues[i] for i in combo])
            sub = z[:, list(combo)]
            full = sub[~np.isnan(sub).any(axis=1)]
            s = combine_z(full, combine) if len(full) else np.zeros(1)
            first = combo == tuple(range(r)) and r < len(cues)
            thr = float(np.quantile(s, 1.0 - (send if first else rate), method='higher'))
            centre = float(np.median(s))
            if first and send > rate:       # the send threshold (at the median for 0.5) is no unit of novelty
                cal.unit[key] = float(np.quantile(s, 1.0 - rate, method='higher'))
            if zf is not None and not first:
                fs = zf[:, list(combo)]
                fs = fs[~np.isnan(fs).any(axis=1)]
                if len(fs):
                    edge = float(np.quantile(combine_z(fs, combine), FOREIGN_QUANTILE))
                    if edge > thr:
                        thr += margin * (edge - thr)
            elif not first:
                thr += self_margin * max(thr - centre, 0.0)
            cal.center[key] = centre
            cal.threshold[key] = thr
            cal.holdout_exceed[key] = float(np.mean(s > thr))
    return cal


# --------------------------------------------------------------------------- reliable
def precision_lower_bound(right: np.ndarray, count: np.ndarray, confidence: float) -> np.ndarray:
    """One-sided Clopper-Pearson lower limit of a precision of `right` of `count` at `confidence`
    (the point precision right / count when confidence is 0)."""
    right = np.asarray(right, np.float64)
    count = np.asarray(count, np.float64)
    if confidence <= 0:
        return right / np.maximum(count, 1)
    from scipy.stats import beta
    lower = beta.ppf(1.0 - confidence, right, count - right + 1)
    return np.where(right > 0, np.nan_to_num(lower, nan=0.0), 0.0)


def choose_reliable_threshold(confidence: np.ndarray, correct: np.ndarray, target: float,
                              bound_confidence: float = 0.0) -> tuple[float, dict]:
    """The smallest t whose decisions with confidence >= t are right at least `target` of the time
    (with bound_confidence > 0: whose one-sided Clopper-Pearson lower limit of that precision at
    that confidence is at least `target`, so that a few lucky held-out frames do not set it).

    Returns (t, {n, precision, coverage} of the held-out decisions at t); t = inf (never reliable)
    when no threshold reaches the target or there are no decisions.
    """
    conf = np.asarray(confidence, np.float64)
    ok = np.asarray(correct, bool)
    if conf.size == 0:
        return float('inf'), {'n': 0, 'precision': float('nan'), 'coverage': float('nan')}
    order = np.argsort(-conf, kind='stable')
    c, o = conf[order], ok[order]
    last_of_group = np.r_[c[1:] != c[:-1], True]        # sets {conf >= t} end where the value changes
    count = np.arange(1, len(c) + 1)[last_of_group]
    hits = np.cumsum(o)[last_of_group]
    precision = hits / count
    good = np.flatnonzero(precision_lower_bound(hits, count, bound_confidence) >= target - 1e-12)
    if good.size == 0:
        return float('inf'), {'n': int(len(c)), 'precision': float('nan'), 'coverage': 0.0}
    i = int(good[-1])
    return float(c[last_of_group][i]), {'n': int(len(c)), 'precision': float(precision[i]),
                                        'coverage': float(count[i] / len(c))}


@dataclass
class ReliableCalibration:
    """Per method, the confidence a decision of k cues needs to be reliable (index k - 1)."""

    target: float
    thresholds: dict[str, list[float]]
    holdout: dict[str, dict]

    def reliable(self, method: str, confidence: np.ndarray, used: np.ndarray) -> np.ndarray:
        t = np.asarray(self.thresholds[method], np.float64)
        return np.asarray(confidence, np.float64) >= t[np.asarray(used, np.int64) - 1]

    def to_dict(self) -> dict:
        """JSON-able; a threshold of inf (never reliable) is written as null."""
        return {'target_precision': float(self.target),
                'thresholds': {m: [float(t) if np.isfinite(t) else None for t in v]
                               for m, v in self.thresholds.items()},
                'holdout': finite_or_none(self.holdout)}

    @classmethod
    def from_dict(cls, d: dict, n_cues: int) -> 'ReliableCalibration':
        try:
            out = cls(float(d['target_precision']),
                      {str(m): [float('inf') if t is None else float(t) for t in v]
                       for m, v in d['thresholds'].items()},
                      dict(d.get('holdout', {})))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'malformed reliable calibration ({type(e).__name__}: {e})') from None
        for m in METHODS:
            if len(out.thresholds.get(m, [])) != n_cues or any(np.isnan(t) for t in out.thresholds[m]):
                raise ValueError(f'reliable calibration needs {n_cues} thresholds for method {m!r}')
        if not 0 < out.target < 1:
            raise ValueError(f'target precision must be in (0, 1), got {out.target}')
        return out


# --------------------------------------------------------------------------- the cascade on arrays
@dataclass
class OpenDecisions:
    """Final decisions of the open-set cascade for n frames."""

    best: np.ndarray            # (n,) best known place (the best guess, also for unknown frames)
    confidence: np.ndarray      # (n,) confidence of the accumulated scores of the cues used
    gaps: np.ndarray            # (n, M)
    used: np.ndarray            # (n,) number of cues used
    novelty: np.ndarray         # (n,) normalised novelty (nan when not calibrated)
    unknown: np.ndarray         # (n,) decided unknown (novel or uninformative)
    uninformative: np.ndarray   # (n,)
    reliable: np.ndarray        # (n,) bool (False everywhere when not calibrated)
    novelty_triggered: np.ndarray  # (n,) frames sent to a further cue by novelty alone
    novelty_cues: list[str | None]  # (n,) the informative cues the novelty was computed on ('crfh+sift')
    order: np.ndarray           # (n, M) place indices, best first, then by increasing gap (as `Decisions`)


def calibrate_reliable(decisions: dict[str, OpenDecisions], y: np.ndarray, n_cues: int,
                       target: float = DEFAULT_TARGET_PRECISION,
                       bound_confidence: float = DEFAULT_BOUND_CONFIDENCE,
                       unknown: dict[str, list[OpenDecisions]] | None = None) -> ReliableCalibration:
    """Reliable thresholds per method and number of cues (`choose_reliable_threshold` with the point
    precision, or its lower limit at `bound_confidence`), from each method's open-set cascade on the
    held-out frames (`runtime.gdas.open_cascade` of the novelty calibration, without reliable thresholds).

    `unknown`: per method, the decisions of frames of places the model must not know (e.g. each place left
    out of a model trained on the others); any of them that is not decided unknown is a wrong decision, so
    a threshold that would flag it reliable counts it as an error."""
    if not 0 < target < 1:
        raise ValueError(f'the target precision must be in (0, 1), got {target}')
    thresholds, facts = {}, {}
    for method in METHODS:
        r = decisions[method]
        right = (r.best == y) & ~r.unknown
        others = (unknown or {}).get(method, [])
        thresholds[method], stages = [], []
        for k in range(1, n_cues + 1):
            sel = (r.used == k) & ~r.unknown
            conf, ok = [r.confidence[sel]], [right[sel]]
            for u in others:
                s_u = (u.used == k) & ~u.unknown
                conf.append(u.confidence[s_u])
                ok.append(np.zeros(int(s_u.sum()), bool))
            t, f = choose_reliable_threshold(np.concatenate(conf), np.concatenate(ok), target, bound_confidence)
            thresholds[method].append(t)
            stages.append(f)
        calibration = ReliableCalibration(target, {method: thresholds[method]}, {})
        rel = calibration.reliable(method, r.confidence, r.used) & ~r.unknown
        flagged_unknown = sum(int(np.sum(calibration.reliable(method, u.confidence, u.used) & ~u.unknown))
                              for u in others)
        facts[method] = {'holdout_precision': float(np.mean(right[rel])) if rel.any() else float('nan'),
                         'holdout_coverage': float(np.mean(rel)), 'stages': stages,
                         'bound_confidence': float(bound_confidence),
                         'unknown_frames': int(sum(len(u.best) for u in others)),
                         'unknown_flagged': flagged_unknown}
    return ReliableCalibration(target, thresholds, facts)
