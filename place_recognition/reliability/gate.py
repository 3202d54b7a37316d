"""The temporal gate: no costly cue for a frame whose first cue agrees with a confident temporal prior.

A robot does not change floors between two frames. Before a frame is folded into the temporal
filter, the filter's belief carried forward to the frame's stamp (its prior) says where the robot
probably is. When the first cue is unsure (confidence below tau) but decides the place to which that
prior gives at least the gate's probability, the frame is decided by the first cue alone: the costly
cue would have to overturn both the first cue and the recent past. The gate never applies

* when the first cue decides another place than the prior backs: a change of place (or a first-cue
  mistake) is always checked by the costly cue;
* to frames sent on by the novelty rule (only the cues together may call a place unknown) or
  uninformative frames (which never get a further cue);
* when the first cue decides another place than the last decision the costly cue took part in, or
  that check is `GATE_CHECK_SEC` (2 s) old or more: a first cue that keeps agreeing with a wrong
  belief (a look-alike place after a change) is checked at least that often, and the first check
  that says otherwise stops the gating until the cues agree again, so a mistake cannot lock in.

The gate of a method is chosen when the model is trained, on the held-out decisions in drive order
(the contiguous hold-out stretches of `training.py`, each scored by a model trained without it), as
`choose_gate` says: the threshold of `GATE_GRID` that sends the fewest frames to the costly cue
while the held-out place-averaged rate stays within `GATE_TOLERANCE` of the cascade without a gate
(None, "off", when none does). Nothing of a test set is used."""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from place_recognition.reliability.novelty import OpenDecisions
from place_recognition.reliability.temporal import GATED_FLAG, TemporalFilter

GATE_GRID = (0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999)


GATE_TOLERANCE = 0.005         # held-out place-averaged rate the gate may cost (half a point, as tau's rule)


GATE_CHECK_SEC = 2.0           # the costly cue checks a frame at least this often while frames are gated


FLAG_PREFIX = GATED_FLAG        # `temporal gate: prior >= G`


def check_gate(value) -> float | None:
    """A gate threshold in (0, 1], or None (off); ValueError naming the problem otherwise."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise ValueError(f'a temporal gate must be a number in (0, 1] or null, got {value!r}')
    try:
        g = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'a temporal gate must be a number in (0, 1] or null, got {value!r}') from None
    if not 0 < g <= 1:
        raise ValueError(f'a temporal gate must be in (0, 1], got {g}')
    return g


class TemporalGate:
    """The gate of one stream of frames: its threshold, and what the costly cue said last and when.

    `flag(filt, state, stamp)` is asked for each frame the cascade would send to a further cue, in
    frame order. It returns the flag to record when the frame may stop after its first cue, else None,
    and then the frame goes on and counts as a check. `record(result)` is told each final decision the
    costly cue took part in. A frame is gated only when its first cue decides the place of the last
    such decision, and only while that check is less than `check_sec` seconds old: a first cue that
    agrees with a wrong belief (a look-alike place after a change) is checked at least that often,
    and one check that says otherwise ends the gating until the cues agree again.
    """

    def __init__(self, threshold: float | None, check_sec: float = GATE_CHECK_SEC):
        self.threshold = check_gate(threshold)
        if not check_sec > 0:
            raise ValueError(f'the gate check interval must be positive, got {check_sec}')
        self.check_sec = float(check_sec)
        self.reset()

    def reset(self) -> None:
        self.last_check: float | None = None
        self.last_place: str | None = None

    def allows(self, prior_of_place: float, place: str, stamp_sec: float) -> bool:
        """Whether a frame whose first cue decides `place`, with this prior, may skip the costly cue
        (recording a check when it may not)."""
        stamp = float(stamp_sec)
        recent = self.last_check is not None and 0.0 <= stamp - self.last_check < self.check_sec
        if (self.threshold is not None and recent and place == self.last_place
                and prior_of_place >= self.threshold):
            return True
        self.checked(stamp)
        return False

    def checked(self, stamp_sec: float) -> None:
        """A frame went on to the costly cue at this stamp."""
        self.last_check = float(stamp_sec)

    def record(self, result) -> None:
        """Note a final decision (`runtime.cascade.Classification`); those that used more than one cue count."""
        if len(result.cues) > 1:
            self.record_place(None if result.unknown else result.label)

    def record_place(self, place: str | None) -> None:
        """The place a decision with the costly cue named (None: unknown)."""
        self.last_place = place

    def flag(self, filt: TemporalFilter | None, state, stamp_sec: float) -> str | None:
        """See the class docstring. `state` is a `runtime.cascade.CascadeState` after its first cue; the filter
        holds the decisions of the frames before this one (it is not changed here)."""
        if (self.threshold is None or filt is None or len(state.outputs) != 1 or state.exceeded
                or state.uninformative or state.decisions is None):
            self.checked(stamp_sec)
            return None
        best = int(state.decisions.best[0])
        if self.allows(float(filt.predict(stamp_sec)[best]), filt.places[best], stamp_sec):
            return f'{FLAG_PREFIX}: prior >= {self.threshold:g}'
        return None


@dataclass
class GatedRun:
    """The gated cascade over a sequence of frames, and the filter after each of them."""

    decisions: OpenDecisions      # each frame's decision (its first cue's alone where gated)
    gated: np.ndarray             # (n,) frames the gate kept from further cues
    states: np.ndarray            # (n,) filtered state index after each frame
    posterior: np.ndarray         # (n,) its posterior
    update_us: np.ndarray         # (n,) microseconds per filter update (gate included)


def _pick(plain: OpenDecisions, first: OpenDecisions, gated: np.ndarray) -> OpenDecisions:
    out = {}
    for name, a in vars(plain).items():
        b = getattr(first, name)
        if isinstance(a, np.ndarray):
            mask = gated.reshape((-1,) + (1,) * (a.ndim - 1))
            out[name] = np.where(mask, b, a)
        else:
            out[name] = [y if g else x for x, y, g in zip(a, b, gated)]
    return OpenDecisions(**out)


def run_gated(filt: TemporalFilter, plain: OpenDecisions, first: OpenDecisions, times: np.ndarray,
              threshold: float | None, check_sec: float = GATE_CHECK_SEC) -> GatedRun:
    """Frame by frame in time order, as a node does: gate, decide, fold the decision into `filt`.

    plain: the open-set cascade at the model's tau; first: the same with the first cue only (what a
    gated frame is decided by). With `threshold` None this is the plain cascade, filtered.
    """
    n = len(plain.best)
    # a frame the first cue finds beyond its (send) threshold is decided unknown by it alone: the novelty rule
    # sends it on, as `TemporalGate.flag` reads from the cascade state's `exceeded`
    eligible = (plain.used > 1) & ~plain.uninformative & ~first.unknown
    gated = np.zeros(n, bool)
    states = np.zeros(n, np.int64)
    posterior = np.zeros(n)
    us = np.zeros(n)
    gate = TemporalGate(threshold, check_sec)
    for i in range(n):
        t0 = time.perf_counter()
        if plain.used[i] > 1:            # the cascade would send it on: ask the gate (a check when it says no)
            if eligible[i] and threshold is not None:
                j = int(first.best[i])
                gated[i] = gate.allows(float(filt.predict(times[i])[j]), filt.places[j], times[i])
            else:
                gate.checked(times[i])
            if not gated[i]:
                gate.record_place(None if plain.unknown[i] else filt.places[int(plain.best[i])])
        d = first if gated[i] else plain
        exceeded = None if not np.isfinite(d.novelty[i]) else bool(d.novelty[i] > 1.0)
        states[i], posterior[i] = filt.update_values(d.gaps[i], int(d.used[i]), bool(d.uninformative[i]), exceeded,
                                                     d.novelty_cues[i], times[i], float(d.novelty[i]),
                                                     recent=not gated[i])
        us[i] = 1e6 * (time.perf_counter() - t0)
    return GatedRun(_pick(plain, first, gated), gated, states, posterior, us)


def decided_rate(d: OpenDecisions, y: np.ndarray, n_places: int) -> float:
    """Place-averaged rate of the decisions, an `unknown` one counting as wrong."""
    from place_recognition.svm.rates import avg_class_rate
    return avg_class_rate(np.asarray(y), np.where(d.unknown, n_places, d.best), n_places)


def harm_and_help(gated: OpenDecisions, plain: OpenDecisions, y: np.ndarray, n_places: int) -> tuple[float, float]:
    """Place-averaged fractions of frames the gate made wrong (right without it) and made right."""
    y = np.asarray(y)
    right_gated = ~gated.unknown & (gated.best == y)
    right_plain = ~plain.unknown & (plain.best == y)
    present = [j for j in range(n_places) if np.any(y == j)]
    if not present:
        return 0.0, 0.0
    harm = np.mean([np.mean((right_plain & ~right_gated)[y == j]) for j in present])
    help_ = np.mean([np.mean((right_gated & ~right_plain)[y == j]) for j in present])
    return float(harm), float(help_)


def choose_gate(make_filter, plain: OpenDecisions, first: OpenDecisions, times: np.ndarray, y: np.ndarray,
                n_places: int, grid: Sequence[float] = GATE_GRID,
                tolerance: float = GATE_TOLERANCE) -> tuple[float | None, dict]:
    """The gate of one method from held-out decisions in drive order (see the module docstring).

    make_filter() gives a fresh filter. Returns (threshold or None, facts for `training.calibration`).
    """
    base = decided_rate(plain, y, n_places)
    base_fraction = float(np.mean(plain.used > 1)) if len(plain.used) else 0.0
    rows, best = [], None
    for g in grid:
        run = run_gated(make_filter(), plain, first, times, g)
        harm, help_ = harm_and_help(run.decisions, plain, y, n_places)
        row = {'gate': float(g), 'avg_class_rate': decided_rate(run.decisions, y, n_places),
               'second_cue_fraction': float(np.mean(run.decisions.used > 1)), 'harm': harm, 'help': help_}
        rows.append(row)
        if row['avg_class_rate'] >= base - tolerance and row['second_cue_fraction'] < base_fraction and (
                best is None or row['second_cue_fraction'] <= best['second_cue_fraction']):   # ties: the safer gate
            best = row
    facts = {'rule': f'fewest held-out frames to the next cue within {100 * tolerance:g} points of the cascade '
                     'without a gate', 'holdout_avg_class_rate_without': base,
             'holdout_second_cue_fraction_without': base_fraction, 'grid': rows,
             'chosen': None if best is None else best['gate']}
    return (None if best is None else best['gate']), facts
