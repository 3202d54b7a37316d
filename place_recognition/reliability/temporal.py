"""Temporal filtering: an online (causal) Bayes filter over the places plus `unknown`.

A robot does not jump between floors from one frame to the next, so a run of frames is better
judged together than one by one. The filter is a hidden Markov model in continuous time, so that
it does not care whether the camera runs at 5 or 30 frames per second:

* transitions: a continuous-time Markov chain over the places and `unknown`, learned from the
  training sequence in its order (bag stamps; list order or name order at an assumed frame rate,
  `fps`, for files). Place i is left at rate lambda_i = (exits_i + 1) / (T_i + T_mean): exits_i
  transitions out of i were seen in T_i seconds in i, plus one pseudo-exit per mean run length
  T_mean (so a place never left in training is still left eventually). Where it goes is
  J_ij ∝ count(i -> j) + `smoothing` (0.5): every transition never seen in training, into
  `unknown` too, stays possible. `unknown` is left at rate 1 / T_mean, to any place alike.
  Between two frames dt seconds apart the transition matrix is expm(Q dt); however long the gap it
  stays a stochastic matrix, and a huge gap relaxes the belief to the chain's stationary
  distribution. A camera's stamps jitter, so nearly every dt is new: expm runs once per whole
  millisecond of dt, and the rest (under 1 ms) is a short Taylor series (`TransitionModel.matrix`).
* per-frame likelihoods, calibrated on the training set's contiguous hold-out stretches: the gaps of
  the final decision give q_j ∝ exp(-beta_k gap_j) (beta per method and number of cues used, fitted by
  maximum likelihood on the held-out decisions), used as the scaled likelihood M q_j of place j
  against 1 for `unknown` (whose frames favour no place). The novelty evidence multiplies them:
  P(novelty > 1 | known place) is the held-out exceed rate of the cues used (about the unknown
  rate), P(novelty > 1 | unknown place) is assumed to be `UNKNOWN_EXCEED` (0.5) since no unknown
  frames exist at training time. An uninformative frame carries no evidence: the belief only moves
  with time. The belief starts (and restarts after `reset`) at 1/2 on `unknown`.

`TemporalFilter.update(classification, stamp_sec)` costs tens of microseconds per frame (an
(M+1)-state matrix product, plus a few small products for each new dt and a matrix exponential for
each new millisecond of dt; measured in docs/performance.md);
`reset()` forgets the past (a new drive, a relocation)."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.linalg import expm
from scipy.optimize import minimize_scalar

from place_recognition.reliability.novelty import UNKNOWN
from place_recognition.svm.multiclass import METHODS
from place_recognition.util.checks import check_fps

DEFAULT_FPS = 5.0


DEFAULT_SMOOTHING = 0.5


UNKNOWN_EXCEED = 0.5


CURVE_FIELDS = ('slope', 'centre', 'limit')


DEFAULT_NOVELTY_CURVE = {'slope': 1.5, 'centre': 0.5, 'limit': 2.0}   # the filter's novelty evidence (`novelty_ratio`)


RELIABLE_NOVELTY = 0.5         # the largest novelty of a frame the filtered answer may vouch for


RELIABLE_DWELL_SEC = 10.0      # how long the filtered answer must have named its place before it is vouched for
RELIABLE_GAP_SEC = 2.0         # a longer gap between frames (an outage, a restart) starts that dwell again
RELIABLE_QUIET_SEC = 5.0       # how long after a frame decided unknown by its novelty nothing is vouched for
RELIABLE_FAMILIAR_SEC = 30.0   # the stretch whose mean novelty says whether the model knows the conditions
RELIABLE_FAMILIAR_NOVELTY = 0.15   # the largest mean novelty of that stretch at which the filtered answer vouches
GATED_FLAG = 'temporal gate'   # the flag of a frame the temporal gate decided by its first cue alone (`gate`)
NOVELTY_CLIP = 3.0             # each frame's novelty is clipped to +-this in that mean (one frame does not decide it)


BETA_MAX = 1000.0


_MIN_FRAMES_PER_STAGE = 5


_EXPM_SPAN = 64.0      # largest (fastest rate x dt) handed to expm at once (see TransitionModel.matrix)


GRID_NS = 1_000_000    # expm(Q dt) is computed at whole milliseconds of dt (see TransitionModel.matrix)


_SERIES_MAX = 0.5      # largest |Q r|_inf (r < 1 ms) summed as a Taylor series; beyond it, expm(Q dt) itself


_SERIES_TOL = 1e-17    # the series stops at the first term of |.|_inf below this (the rest is smaller, |Q r| <= 0.5)


_CACHE_MAX = 256       # cached matrices of each kind before the cache is emptied


# --------------------------------------------------------------------------- transitions
@dataclass
class TransitionModel:
    """Continuous-time Markov chain over `states` (the places, then `unknown`)."""

    states: list[str]
    rates: np.ndarray     # (S,) rate of leaving each state, per second
    jump: np.ndarray      # (S, S) where a state is left to: zero diagonal, rows sum to 1
    facts: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)
    _grid_cache: dict = field(default_factory=dict, repr=False, compare=False)

    def generator(self) -> np.ndarray:
        q = self.rates[:, None] * self.jump
        np.fill_diagonal(q, -self.rates)
        return q

    def matrix(self, dt: float) -> np.ndarray:
        """P[i, j] = probability of being in j dt seconds after being in i: expm(Q dt), cached per nanosecond of dt.

        Any dt >= 0 gives a stochastic matrix, an infinite one the stationary distribution in every row.
        dt = g + r, g the whole milliseconds (GRID_NS) and r < 1 ms the rest, gives
        P(dt) = P(g) P(r) (the chain's semigroup property: exact, not an approximation). P(g) is
        expm(Q g), computed once per g and cached (a jittered 15 fps camera gives a few dozen g); P(r)
        is the Taylor series of expm(Q r), summed until a term's |.|_inf is below 1e-17 (|Q r|_inf <= 0.5,
        so what is left out is smaller still): a few 5 x 5 products instead of an expm per frame. The
        result agrees with expm(Q dt) to round-off (1e-15, test_temporal.py checks 1e-14 against
        scipy). A dt of whole milliseconds (every stamp of a 5 fps list, a replayed bag of whole
        milliseconds) is expm(Q dt) itself, bit for bit. A model whose fastest rate times 1 ms
        exceeds 0.5 (a place left 250 times a second) gets expm(Q dt) for every new dt.

        expm of a huge Q dt (an hour-long gap, a rate of 1e-20 fps) overflows: its scaling and squaring
        multiplies round-off by 2^(squarings). So a span beyond _EXPM_SPAN is expm of a short step
        squared here instead, the rows renormalised after each squaring, and the squaring stops once
        the rows no longer change (the chain has forgotten its start): at most ~60 small products.
        """
        dt = float(dt)
        if np.isnan(dt):
            raise ValueError('the time between two frames is not a number')
        key = round(max(dt, 0.0), 9) if np.isfinite(dt) else float('inf')   # stamps are nanoseconds
        m = self._cache.get(key)
        if m is None:
            m = self._compose(key)
            if len(self._cache) >= _CACHE_MAX:
                self._cache.clear()
            self._cache[key] = m
        return m

    def _compose(self, dt: float) -> np.ndarray:
        """P(dt) = P(whole milliseconds) P(the rest) (see `matrix`); dt a whole number of nanoseconds or inf."""
        if not dt < 2.0 ** 52 / 1e9:          # 52 days and more (inf too): nanoseconds no longer exact in a double
            return self._propagator(dt)
        ns = round(dt * 1e9)                  # dt == ns / 1e9 (dt was rounded to 9 decimals)
        rest_ns = ns % GRID_NS
        if rest_ns == 0:
            return self._grid(ns)
        powers = self._series_powers()
        if powers is None:
            return self._propagator(dt)
        orders, inverse_factorials, flat = powers
        series = ((rest_ns / 1e9) ** orders * inverse_factorials) @ flat       # sum_k r^k / k! Q^k
        return _stochastic(self._grid(ns - rest_ns) @ series.reshape(len(self.states), -1))

    def _series_powers(self) -> tuple | None:
        """(0..K, 1/k!, Q^k flattened (K+1, S*S)) for the Taylor series of expm(Q r), r < 1 ms: K the first with
        (|Q|_inf 1 ms)^(K+1) / (K+1)! below 1e-17 (what the series leaves out); None when |Q|_inf 1 ms > 0.5."""
        if 'powers' not in self._grid_cache:
            q = self.generator()
            x = float(np.abs(q).sum(axis=1).max()) * GRID_NS / 1e9
            powers = None
            if x <= _SERIES_MAX:
                k, bound = 0, x
                while bound >= _SERIES_TOL:          # bound = x^(k+1) / (k+1)!
                    k += 1
                    bound *= x / (k + 1)
                orders = np.arange(k + 1)
                powers = (orders.astype(np.float64), 1.0 / np.cumprod(np.maximum(orders, 1)).astype(np.float64),
                          np.stack([np.linalg.matrix_power(q, j).ravel() for j in orders]))
            self._grid_cache['powers'] = powers
        return self._grid_cache['powers']

    def _grid(self, ns: int) -> np.ndarray:
        """expm(Q dt) at dt = ns nanoseconds, a whole number of milliseconds, cached."""
        grid = self._grid_cache
        m = grid.get(ns)
        if m is None:
            m = self._propagator(ns / 1e9)
            if len(grid) >= _CACHE_MAX:
                grid.clear()
            grid[ns] = m
        return m

    def _propagator(self, dt: float) -> np.ndarray:
        q = self.generator()
        span = float(self.rates.max()) * dt
        squarings = 0 if span <= _EXPM_SPAN else (
            int(np.ceil(np.log2(span / _EXPM_SPAN))) if np.isfinite(span) else 2048)
        step = dt if squarings == 0 else (np.ldexp(dt, -squarings) if np.isfinite(dt)
                                         else _EXPM_SPAN / float(self.rates.max()))
        m = _stochastic(expm(q * step))
        for _ in range(squarings):
            nxt = _stochastic(m @ m)
            if np.max(np.abs(nxt - m)) <= 1e-15:
                return nxt
            m = nxt
        return m

    def to_dict(self) -> dict:
        return {'states': list(self.states), 'rates_per_sec': [float(r) for r in self.rates],
                'jump': [[float(v) for v in row] for row in self.jump], 'facts': self.facts}

    @classmethod
    def from_dict(cls, d: dict, places: Sequence[str]) -> 'TransitionModel':
        try:
            states = [str(s) for s in d['states']]
            rates = np.asarray(d['rates_per_sec'], np.float64)
            jump = np.asarray(d['jump'], np.float64)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f'malformed transition model ({type(e).__name__}: {e})') from None
        if states != list(places) + [UNKNOWN]:
            raise ValueError(f'transition model states {states} do not match the places {list(places)} + unknown')
        s = len(states)
        if rates.shape != (s,) or jump.shape != (s, s) or not (np.all(np.isfinite(rates)) and np.all(rates > 0)):
            raise ValueError('transition model needs a positive rate per state and an S x S jump matrix')
        if not np.all(np.isfinite(jump)) or np.any(jump < 0) or np.any(np.diag(jump) != 0) \
                or not np.allclose(jump.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError('transition model jump rows must be probabilities with a zero diagonal')
        return cls(states, rates, jump, dict(d.get('facts', {})))


def _stochastic(m: np.ndarray) -> np.ndarray:
    """Rows clipped at 0 and renormalised to sum to 1 (round-off of expm and of squaring)."""
    m = np.clip(m, 0.0, None)
    return m / m.sum(axis=1, keepdims=True)


def sequence_times(n: int, stamps: Sequence[float] | None, fps: float, step: int = 1) -> np.ndarray:
    """Seconds of each frame: the stamps when given, else position * step / fps (list or name order)."""
    if stamps is not None:
        return np.asarray(stamps, np.float64)
    return np.arange(n, dtype=np.float64) * step / check_fps(fps)


def fit_transitions(labels: Sequence[str], times: np.ndarray, places: Sequence[str],
                    smoothing: float = DEFAULT_SMOOTHING) -> TransitionModel:
    """Transition model from a labelled training sequence in drive order (see the module docstring)."""
    places = list(places)
    labels = list(labels)
    t = np.asarray(times, np.float64)
    if len(labels) != len(t) or not labels:
        raise ValueError('the training sequence needs one time per label and at least one frame')
    if smoothing <= 0:
        raise ValueError(f'the transition smoothing must be positive, got {smoothing}')
    steps = np.diff(t)
    positive = steps[steps > 0]
    period = float(np.median(positive)) if positive.size else 1.0 / DEFAULT_FPS
    index = {p: i for i, p in enumerate(places)}
    strangers = sorted(set(labels) - set(index))
    if strangers:
        raise ValueError(f'the training sequence has frames of {strangers[0]!r}, which is not a place of the model')
    s = len(places) + 1
    counts = np.zeros((s, s))
    time_in = np.zeros(s)
    exits = np.zeros(s)
    runs = []
    start = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            a = index[labels[start]]
            duration = max(float(t[i - 1] - t[start]), 0.0) + period
            time_in[a] += duration
            runs.append(duration)
            if i < len(labels):
                counts[a, index[labels[i]]] += 1
                exits[a] += 1
            start = i
    mean_run = float(np.mean(runs))
    rates = (exits + 1.0) / (time_in + mean_run)
    rates[-1] = 1.0 / mean_run
    jump = counts + smoothing
    np.fill_diagonal(jump, 0.0)
    jump[-1, :-1] = 1.0
    jump[-1, -1] = 0.0
    jump /= jump.sum(axis=1, keepdims=True)
    facts = {'runs': len(runs), 'mean_run_sec': mean_run, 'frame_period_sec': period,
             'seconds_in_place': {p: float(time_in[i]) for i, p in enumerate(places)},
             'transitions_seen': {f'{places[i]}->{places[j]}': int(counts[i, j]) for i in range(s - 1)
                                  for j in range(s - 1) if counts[i, j]},
             'smoothing': float(smoothing)}
    return TransitionModel(places + [UNKNOWN], rates, jump, facts)


# --------------------------------------------------------------------------- likelihoods
def softmax_gaps(gaps: np.ndarray, beta: float) -> np.ndarray:
    """q_j ∝ exp(-beta gap_j) per row."""
    a = -beta * np.asarray(gaps, np.float64)
    a -= a.max(axis=-1, keepdims=True)
    e = np.exp(a)
    return e / e.sum(axis=-1, keepdims=True)


def fit_beta(gaps: np.ndarray, y: np.ndarray) -> float:
    """Maximum-likelihood beta of q_j ∝ exp(-beta gap_j) for true places y (held-out decisions)."""
    g = np.asarray(gaps, np.float64)
    y = np.asarray(y, np.int64)
    if g.shape[0] == 0:
        return 1.0
    true_gap = g[np.arange(len(y)), y]

    def nll(beta: float) -> float:
        a = -beta * g
        top = a.max(axis=1)
        return float(np.sum(beta * true_gap + top + np.log(np.exp(a - top[:, None]).sum(axis=1))))

    res = minimize_scalar(nll, bounds=(0.0, BETA_MAX), method='bounded', options={'xatol': 1e-4})
    return float(res.x)


@dataclass
class EvidenceModel:
    """How one final decision weighs on each state (see the module docstring)."""

    beta: dict[str, list[float]]          # method -> beta per number of cues used
    exceed_known: dict[str, float]        # cue subset key -> P(novelty > 1 | known place)
    exceed_unknown: float = UNKNOWN_EXCEED
    novelty_curve: dict[str, dict] = field(default_factory=dict)   # cue subset key -> {slope, centre, limit}
    reliable: dict[str, float | None] = field(default_factory=dict)   # method -> posterior of a reliable answer

    def likelihoods(self, method: str, gaps: np.ndarray, used: int, uninformative: bool,
                    exceeded: bool | None, subset: str | None, novelty: float | None = None) -> np.ndarray:
        """(M + 1,) likelihood of the places and `unknown` for one decision.

        With a novelty curve for the decision's cues (`novelty_curve`) and a finite `novelty`, the
        `unknown` likelihood is multiplied by the ratio of the curve at that novelty; otherwise by the
        exceed rates (novelty above 1 or not)."""
        m = len(gaps)
        if uninformative:
            return np.ones(m + 1)
        betas = self.beta[method]
        q = softmax_gaps(np.asarray(gaps, np.float64)[None, :], betas[min(used, len(betas)) - 1])[0]
        out = np.empty(m + 1)
        out[:m] = m * q
        out[m] = 1.0
        curve = self.novelty_curve.get(subset) if subset is not None else None
        if curve is not None and novelty is not None and np.isfinite(novelty):
            out[m] *= novelty_ratio(float(novelty), curve)
        elif exceeded is not None and subset in self.exceed_known:
            known = self.exceed_known[subset]
            if exceeded:
                out[:m] *= known
                out[m] *= self.exceed_unknown
            else:
                out[:m] *= 1.0 - known
                out[m] *= 1.0 - self.exceed_unknown
        return out

    def to_dict(self) -> dict:
        out = {'beta': {k: [float(b) for b in v] for k, v in self.beta.items()},
               'exceed_known': {k: float(v) for k, v in self.exceed_known.items()},
               'exceed_unknown': float(self.exceed_unknown)}
        if self.novelty_curve:
            out['novelty_curve'] = {k: {f: float(v) for f, v in c.items()} for k, c in self.novelty_curve.items()}
        if self.reliable:
            out['reliable'] = {k: None if v is None else float(v) for k, v in self.reliable.items()}
        return out

    @classmethod
    def from_dict(cls, d: dict, n_cues: int) -> 'EvidenceModel':
        try:
            out = cls({str(k): [float(b) for b in v] for k, v in d['beta'].items()},
                      {str(k): float(v) for k, v in d['exceed_known'].items()}, float(d['exceed_unknown']),
                      {str(k): {f: float(c[f]) for f in CURVE_FIELDS} for k, c in d.get('novelty_curve', {}).items()},
                      {str(k): None if v is None else float(v) for k, v in d.get('reliable', {}).items()})
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'malformed temporal likelihood model ({type(e).__name__}: {e})') from None
        for key, c in out.novelty_curve.items():
            if not (np.isfinite(c['slope']) and c['slope'] >= 0 and np.isfinite(c['centre'])
                    and np.isfinite(c['limit']) and c['limit'] > 0):
                raise ValueError(f'temporal novelty curve of cues {key!r} needs a finite slope >= 0, a finite centre '
                                 'and a positive limit')
        for key, v in out.reliable.items():
            if v is not None and not 0 < v <= 1:
                raise ValueError(f'filtered reliable posterior of method {key!r} must be in (0, 1] or null, got {v}')
        for mth in METHODS:
            b = out.beta.get(mth, [])
            if len(b) != n_cues or not all(np.isfinite(v) and v >= 0 for v in b):
                raise ValueError(f'temporal likelihood model needs {n_cues} betas >= 0 for method {mth!r}')
        if not all(0 < v < 1 for v in out.exceed_known.values()) or not 0 < out.exceed_unknown < 1:
            raise ValueError('temporal likelihood exceed probabilities must be in (0, 1)')
        return out


def calibrate_evidence(holdout_gaps: dict[str, tuple[np.ndarray, np.ndarray]], y: np.ndarray, n_cues: int,
                       holdout_exceed: dict[str, float] | None, n_holdout: int) -> EvidenceModel:
    """betas per method and number of cues from the held-out final decisions {method: (gaps, used)}."""
    beta = {}
    for method, (gaps, used) in holdout_gaps.items():
        pooled = fit_beta(gaps, y)
        beta[method] = []
        for k in range(1, n_cues + 1):
            sel = used == k
            beta[method].append(fit_beta(gaps[sel], y[sel]) if sel.sum() >= _MIN_FRAMES_PER_STAGE else pooled)
    floor = 1.0 / (n_holdout + 1)
    exceed = {k: float(min(max(v, floor), 1 - floor)) for k, v in (holdout_exceed or {}).items()}
    return EvidenceModel(beta, exceed)


def state_dwell(states: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(n,) seconds each filtered answer has named its state: the time since the first frame of its run of equal
    states (0 on the frame where the answer changed), a run ending at a gap of more than `RELIABLE_GAP_SEC` between
    two frames: what the camera did not see in between, the filter did not hold."""
    states = np.asarray(states, np.int64)
    times = np.asarray(times, np.float64)
    if states.size == 0:
        return np.zeros(0)
    change = np.r_[True, (states[1:] != states[:-1]) | (np.diff(times) > RELIABLE_GAP_SEC)]
    start = np.maximum.accumulate(np.where(change, np.arange(len(states)), 0))
    return times - times[start]


def since_novel(unknown: np.ndarray, uninformative: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(n,) seconds since the last frame decided unknown by its novelty (unknown and not uninformative), up to
    each frame (0 on such a frame, inf before the first)."""
    times = np.asarray(times, np.float64)
    novel = np.asarray(unknown, bool) & ~np.asarray(uninformative, bool)
    if novel.size == 0:
        return np.zeros(0)
    last = np.maximum.accumulate(np.where(novel, np.arange(len(novel)), -1))
    return np.where(last >= 0, times - times[np.maximum(last, 0)], np.inf)


def recent_novelty(novelty: np.ndarray, times: np.ndarray, window: float = RELIABLE_FAMILIAR_SEC) -> np.ndarray:
    """(n,) mean novelty of the frames of the last `window` seconds up to each frame (this one included), each
    clipped to +-`NOVELTY_CLIP`; frames without a novelty (nan) are left out, nan where no frame has one."""
    times = np.asarray(times, np.float64)
    nov = np.asarray(novelty, np.float64)
    if nov.size == 0:
        return np.zeros(0)
    finite = np.isfinite(nov)
    sums = np.r_[0.0, np.cumsum(np.where(finite, np.clip(nov, -NOVELTY_CLIP, NOVELTY_CLIP), 0.0))]
    counts = np.r_[0, np.cumsum(finite)]
    start = np.searchsorted(times, times - float(window), side='left')
    end = np.arange(1, len(times) + 1)
    n = counts[end] - counts[start]
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(n > 0, (sums[end] - sums[start]) / np.maximum(n, 1), np.nan)


def filtered_reliable(states: np.ndarray, posterior: np.ndarray, best: np.ndarray, unknown: np.ndarray,
                      novelty: np.ndarray, threshold: float | None, n_places: int, dwell: np.ndarray,
                      novelty_max: float | None = None, dwell_min: float | None = None,
                      quiet: np.ndarray | None = None, quiet_min: float | None = None,
                      recent: np.ndarray | None = None, recent_max: float | None = None) -> np.ndarray:
    """(n,) whether each filtered answer is reliable (see `reliability.filtered`); all False without a threshold.

    dwell: seconds each answer has named its state (`state_dwell`); it must reach `dwell_min` (default
    `RELIABLE_DWELL_SEC`). quiet: seconds since the last frame decided unknown by its novelty (`since_novel`);
    it must exceed `quiet_min` (default `RELIABLE_QUIET_SEC`). recent: the mean novelty of the last
    `RELIABLE_FAMILIAR_SEC` (`recent_novelty`); it must be at most `recent_max` (default
    `RELIABLE_FAMILIAR_NOVELTY`; nan: no novelty to tell, not checked). None: not checked."""
    states = np.asarray(states, np.int64)
    if threshold is None:
        return np.zeros(len(states), bool)
    nov = np.asarray(novelty, np.float64)
    inside = ~(np.nan_to_num(nov, nan=-np.inf) > (RELIABLE_NOVELTY if novelty_max is None else novelty_max))
    held = np.asarray(dwell, np.float64) >= (RELIABLE_DWELL_SEC if dwell_min is None else dwell_min) - 1e-9
    calm = np.ones(len(states), bool) if quiet is None else \
        np.asarray(quiet, np.float64) > (RELIABLE_QUIET_SEC if quiet_min is None else quiet_min)
    familiar = np.ones(len(states), bool) if recent is None else \
        ~(np.asarray(recent, np.float64) > (RELIABLE_FAMILIAR_NOVELTY if recent_max is None else recent_max))
    return ((states < n_places) & (np.asarray(posterior, np.float64) >= threshold)
            & (np.asarray(best, np.int64) == states) & ~np.asarray(unknown, bool) & inside & held & calm & familiar)


def novelty_ratio(novelty: float, curve: dict) -> float:
    """P(novelty | unknown) / P(novelty | known) of a novelty curve: exp(slope (novelty - centre)), the
    exponent clipped to +-limit (one frame never settles the question alone)."""
    x = curve['slope'] * (float(novelty) - curve['centre'])
    return float(np.exp(min(max(x, -curve['limit']), curve['limit'])))


# --------------------------------------------------------------------------- the filter
@dataclass
class FilteredPlace:
    """The filter's answer after one frame: the state it names, its posterior, every state's probability,
    and whether the answer is reliable (`filtered.filtered_reliable`; None for a model without the threshold)."""

    label: str
    posterior: float
    probabilities: dict[str, float]
    reliable: bool | None = None

    @property
    def unknown(self) -> bool:
        return self.label == UNKNOWN

    def to_dict(self) -> dict:
        out = {'label': self.label, 'posterior': float(self.posterior), 'unknown': self.unknown}
        if self.reliable is not None:
            out['reliable'] = bool(self.reliable)
        return out


class TemporalFilter:
    """Online forward filter: call `update` once per frame in time order; `reset` to start over."""

    def __init__(self, transitions: TransitionModel, evidence: EvidenceModel, method: str):
        self.transitions = transitions
        self.evidence = evidence
        self.method = method
        self.states = list(transitions.states)
        self.places = self.states[:-1]
        self._index = {p: i for i, p in enumerate(self.places)}
        self.reset()

    @classmethod
    def from_model(cls, model, method: str | None = None) -> 'TemporalFilter':
        """The filter of a trained model (ValueError when the model has no temporal calibration)."""
        cal = model.calibration
        if not cal.temporal:
            raise ValueError('this model has no temporal calibration (it was saved before temporal filtering '
                             'existed): retrain it to filter over time')
        return cls(cal.transitions, cal.evidence, method or model.default_method)

    def reset(self) -> None:
        """Forget the past. The belief starts at 1/2 on `unknown` and 1/2 shared by the places: before
        any evidence the filtered place is `unknown`."""
        self.belief = self._start()
        self.last_stamp: float | None = None
        self._state: int | None = None          # the state the filter names, and since when (for the dwell)
        self._since = 0.0
        self._novel_at: float | None = None     # the stamp of the last frame decided unknown by its novelty
        self._recent: deque[tuple[float, float]] = deque()   # (stamp, clipped novelty) of the last 30 s
        self._recent_sum = 0.0

    def _start(self) -> np.ndarray:
        m = len(self.places)
        return np.r_[np.full(m, 0.5 / m), 0.5]

    @property
    def dwell(self) -> float:
        """Seconds the filter has named its current state, up to the last frame folded in (0 before any)."""
        return 0.0 if self.last_stamp is None else float(self.last_stamp - self._since)

    @property
    def quiet(self) -> float:
        """Seconds since the last frame decided unknown by its novelty, up to the last frame folded in (inf
        before any such frame)."""
        if self.last_stamp is None or self._novel_at is None:
            return float('inf')
        return float(self.last_stamp - self._novel_at)

    @property
    def recent_novelty(self) -> float:
        """Mean novelty of the frames of the last `RELIABLE_FAMILIAR_SEC` up to the last frame folded in (each
        clipped to +-`NOVELTY_CLIP`; nan when none of them has a novelty), as `recent_novelty` offline."""
        return self._recent_sum / len(self._recent) if self._recent else float('nan')

    def _remember_novelty(self, stamp: float, novelty: float | None) -> None:
        if novelty is not None and np.isfinite(novelty):
            value = float(min(max(novelty, -NOVELTY_CLIP), NOVELTY_CLIP))
            self._recent.append((stamp, value))
            self._recent_sum += value
        while self._recent and self._recent[0][0] < stamp - RELIABLE_FAMILIAR_SEC:
            self._recent_sum -= self._recent.popleft()[1]
        if not self._recent:
            self._recent_sum = 0.0

    def predict(self, stamp_sec: float) -> np.ndarray:
        """(M + 1,) belief over the states at `stamp_sec`, before that frame is folded in (the prior).

        A stamp earlier than the last one gives the starting belief, as `update` would restart."""
        stamp = float(stamp_sec)
        if self.last_stamp is None:
            return self.belief.copy()
        if stamp < self.last_stamp:
            return self._start()
        return self.belief @ self.transitions.matrix(stamp - self.last_stamp)

    def update(self, classification, stamp_sec: float) -> FilteredPlace:
        """Fold in one frame's `runtime.cascade.Classification` taken at `stamp_sec` seconds.

        Returns the filtered place and its posterior, and records them in `classification.filtered`.
        A stamp earlier than the previous one (a replayed bag) restarts the filter.
        """
        gaps = np.zeros(len(self.places))
        for place, gap in classification.ranking:
            gaps[self._index[place]] = gap
        novelty = classification.novelty
        exceeded = None if novelty is None or not np.isfinite(novelty) else bool(novelty > 1.0)
        gated = any(f.startswith(GATED_FLAG) for f in classification.flags)
        j, posterior = self.update_values(gaps, max(len(classification.cues), 1), classification.uninformative,
                                          exceeded, classification.novelty_cues, stamp_sec, novelty,
                                          recent=not gated)
        if classification.unknown and not classification.uninformative:
            self._novel_at = self.last_stamp
        reliable = None
        if self.method in self.evidence.reliable:
            best = self._index.get(classification.best_guess, -1)
            reliable = bool(filtered_reliable(
                [j], [posterior], [best], [classification.unknown], [np.nan if novelty is None else novelty],
                self.evidence.reliable[self.method], len(self.places), [self.dwell], quiet=[self.quiet],
                recent=[self.recent_novelty])[0])
        out = FilteredPlace(self.states[j], posterior, {s: float(v) for s, v in zip(self.states, self.belief)},
                            reliable)
        classification.filtered = out.to_dict()
        return out

    def update_values(self, gaps: np.ndarray, n_cues: int, uninformative: bool, exceeded: bool | None,
                      novelty_cues: str | None, stamp_sec: float, novelty: float | None = None,
                      recent: bool = True) -> tuple[int, float]:
        """`update` on plain values: gaps in place order; returns (state index, its posterior).

        recent: the frame's novelty counts in `recent_novelty`; not for a frame the temporal gate decided by its
        first cue alone, whose novelty is that cue's where the cascade would have asked both (at 36 cm CRFH's
        reads lower than the two cues', and the gate would make unfamiliar conditions look familiar)."""
        stamp = float(stamp_sec)
        if not np.isfinite(stamp):
            raise ValueError(f'a frame stamp must be a finite number of seconds, got {stamp_sec!r}')
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.reset()
        prior = self.predict(stamp)
        like = self.evidence.likelihoods(self.method, gaps, n_cues, uninformative, exceeded, novelty_cues, novelty)
        post = prior * like
        total = post.sum()
        self.belief = post / total if total > 0 and np.isfinite(total) else prior
        gap = self.last_stamp is not None and stamp - self.last_stamp > RELIABLE_GAP_SEC
        self.last_stamp = stamp
        self._remember_novelty(stamp, novelty if recent else None)
        j = int(np.argmax(self.belief))
        if j != self._state or gap:          # after a gap the dwell starts again (`state_dwell`)
            self._state, self._since = j, stamp
        return j, float(self.belief[j])
