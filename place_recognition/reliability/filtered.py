"""The filtered answer a navigation stack acts on: `reliable` over a stretch of agreeing frames, and its
calibration on the training frames' held-out sequences, with the places left out as unknown rooms.

A per-frame `reliable` must be right at the target precision from one frame's scores, so it is set on few
frames. The temporal filter sees the stretch: its posterior of the place it names gathers the agreeing
frames before this one. The filtered answer is reliable when

* the filter names a place (not `unknown`) with a posterior of at least the model's threshold,
* this frame's own decision names the same place and is not `unknown` (a frame that disagrees, or is
  uninformative, is not vouched for by the stretch before it),
* this frame's novelty is at most `RELIABLE_NOVELTY` (inside what the model knows: below the centre of the
  filter's novelty curve, where a frame favours a known place),
* the filter has named that place for at least `RELIABLE_DWELL_SEC` (10 s, `temporal.state_dwell`): when the
  robot enters a room it does not know that looks like known ones, the filter follows the frames into a
  look-alike place within a few frames and its posterior is back above the threshold at once; in such a room
  it moves on to another look-alike, or to `unknown`, within seconds, while on a known place it holds one
  answer for the whole visit, and
* no frame in the last `RELIABLE_QUIET_SEC` (5 s, `temporal.since_novel`) was decided unknown by its novelty:
  such a frame says one cue alone finds the view beyond every known frame, so the place is in doubt even
  where the frames around it name a known one (a room entered from the known place it looks like, where the
  filter never changes its answer), and
* the mean novelty of the frames of the last `RELIABLE_FAMILIAR_SEC` (30 s, `temporal.recent_novelty`) is at
  most `RELIABLE_FAMILIAR_NOVELTY` (0.15): the conditions are ones the model knows. A camera lower than the
  trained one, or a light the model never saw, makes every frame a little novel (each inside
  `RELIABLE_NOVELTY`); there the model is right less often, and where it is least sure (a frame just past a
  door that still shows the room behind it, a room it never saw that looks like one it knows) the stretch
  before the frame vouches for the wrong place.

The posterior threshold `DEFAULT_POSTERIOR` (0.999), the dwell, the quiet time and the familiar-conditions bound
are package defaults, chosen over the whole open-set table of docs/open-set.md and checked on sets rendered after
they were fixed. What the training frames decide per model is whether the filtered answer may vouch at all
(`vouches`): when the filter, with those defaults, flags more than `LEFT_OUT_FLAG_LIMIT` (2 %) of the frames of the
places left out in turn (rooms of the same building the model never saw), the model's places look too much alike
for any of them to be vouched for, and its filtered `reliable` is never set (the posterior stored as null; an
update keeps it so).

The held-out sequences cannot choose the posterior or the dwell, and training records why
(`filtered_reliable_facts`): the filter runs over the held-out decisions in drive order (the contiguous
hold-out stretches, as for the gate), and once more for each place with that place's frames replaced by their
leave-one-place-out decisions (an unknown room entered in the middle of a drive; a frame of it flagged
reliable is an error). Each held-out stretch is missing from the model that scores it, so these sequences are
far harder than a drive along the trained route (held-out rates of 55-64 % against 81-88 % on the new drives
of docs/open-set.md), and their frames are `every` frames of the drive apart (1 s for a model of every 5th
frame at 5 fps), so the filter's posterior and dwell there mean something else than on a drive: on them no
posterior of `POSTERIOR_GRID` reaches a 99 % precision for most models. What they do show is a model that
vouches for rooms it was never shown: the share of left-out frames flagged.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from place_recognition.reliability.gate import run_gated
from place_recognition.reliability.novelty import OpenDecisions
from place_recognition.reliability.temporal import (
    filtered_reliable,
    recent_novelty,
    since_novel,
    state_dwell,
)

POSTERIOR_GRID = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999)


DEFAULT_POSTERIOR = 0.999      # the filter's posterior a reliable filtered answer needs


LEFT_OUT_FLAG_LIMIT = 0.02     # the largest share of left-out places' frames the filtered answer may vouch for


LEFT_OUT_GAP = 1.0             # how far behind a left-out place's best other place is put (it was never scored)


def with_place_left_out(d: OpenDecisions, place: int) -> OpenDecisions:
    """Decisions of a model trained without `place` (M - 1 places) as decisions over all M places: the left-out
    place put `LEFT_OUT_GAP` behind the worst other place, indices shifted past it."""
    keep = np.array([j for j in range(d.gaps.shape[1] + 1) if j != place])
    n = len(d.best)
    gaps = np.zeros((n, len(keep) + 1))
    gaps[:, keep] = d.gaps
    gaps[:, place] = d.gaps.max(axis=1) + LEFT_OUT_GAP
    order = np.argsort(gaps, axis=1, kind='stable')
    values = {k: v for k, v in vars(d).items()}
    values.update(best=keep[np.asarray(d.best, np.int64)], gaps=gaps, order=order)
    return OpenDecisions(**values)


def _replace(d: OpenDecisions, rows: np.ndarray, other: OpenDecisions) -> OpenDecisions:
    out = {}
    for name, a in vars(d).items():
        b = getattr(other, name)
        if isinstance(a, np.ndarray):
            a = a.copy()
            a[rows] = b
            out[name] = a
        else:
            a = list(a)
            for r, v in zip(rows, b):
                a[int(r)] = v
            out[name] = a
    return OpenDecisions(**out)


def filtered_reliable_facts(make_filter, known: OpenDecisions, times: np.ndarray, y: np.ndarray,
                            left_out: Sequence[tuple[int, np.ndarray, OpenDecisions]], target: float,
                            grid: Sequence[float] = POSTERIOR_GRID, posterior: float = DEFAULT_POSTERIOR,
                            limit: float = LEFT_OUT_FLAG_LIMIT) -> dict:
    """The filtered `reliable` of one method on the held-out sequences, at each posterior of `grid` and at
    `posterior` (see the module docstring): precision (left-out frames counted as errors), flagged frames, known
    coverage, the smallest posterior reaching `target` there (`holdout_choice`, None when none does), and whether
    the model may vouch at `posterior` (`vouches`: at most `limit` of the left-out frames flagged).

    make_filter() gives a fresh filter; known: held-out decisions in drive order (times, true places y);
    left_out: (place, rows of `known` that are that place's frames, their leave-one-place-out decisions)."""
    if not 0.0 < posterior <= 1.0 or not 0.0 <= limit < 1.0:
        raise ValueError(f'posterior must be in (0, 1] and limit in [0, 1), got {posterior} and {limit}')
    asked = float(posterior)         # (the loops below name each run's posteriors `posterior`)
    grid = sorted({float(t) for t in grid} | {asked})
    y = np.asarray(y, np.int64)
    m = int(known.gaps.shape[1])
    runs = []
    run = run_gated(make_filter(), known, known, times, None)
    runs.append((run.states, run.posterior, known, np.ones(len(y), bool), y))
    dwell = [state_dwell(run.states, times)]
    quiet = [since_novel(known.unknown, known.uninformative, times)]
    recent = [recent_novelty(known.novelty, times)]
    for place, rows, d in left_out:
        seq = _replace(known, np.asarray(rows, np.int64), with_place_left_out(d, place))
        run = run_gated(make_filter(), seq, seq, times, None)
        only = np.zeros(len(y), bool)
        only[np.asarray(rows, np.int64)] = True
        truth = np.where(only, -1, y)
        runs.append((run.states, run.posterior, seq, only, truth))
        dwell.append(state_dwell(run.states, times))
        quiet.append(since_novel(seq.unknown, seq.uninformative, times))
        recent.append(recent_novelty(seq.novelty, times))
    table, chosen = [], None
    for t in grid:
        right = flagged = unknown_flagged = 0
        for (states, posterior, seq, rated, truth), held, calm, mean in zip(runs, dwell, quiet, recent):
            rel = filtered_reliable(states, posterior, seq.best, seq.unknown, seq.novelty, t, m, held,
                                    quiet=calm, recent=mean) & rated
            flagged += int(rel.sum())
            right += int(np.sum(rel & (states == truth)))
            unknown_flagged += int(np.sum(rel & (truth < 0)))
        known_coverage = float(np.mean(filtered_reliable(runs[0][0], runs[0][1], known.best, known.unknown,
                                                         known.novelty, t, m, dwell[0], quiet=quiet[0],
                                                         recent=recent[0])))
        precision = right / flagged if flagged else float('nan')
        table.append({'posterior': float(t), 'precision': precision, 'flagged': flagged,
                      'left_out_flagged': unknown_flagged, 'known_coverage': known_coverage})
        if chosen is None and flagged and precision >= target - 1e-12:
            chosen = float(t)
    n_left_out = int(sum(len(r) for _, r, _ in left_out))
    at = next(r for r in table if r['posterior'] == asked)
    share = at['left_out_flagged'] / n_left_out if n_left_out else None
    vouches = share is None or share <= limit + 1e-12
    why = ('no place left out: nothing says the model cannot vouch' if share is None else
           f"{at['left_out_flagged']} of {n_left_out} frames of places left out flagged ({100 * share:.1f} %, "
           f"limit {100 * limit:g} %)")
    return {'posterior': asked, 'target_precision': float(target), 'left_out_frames': n_left_out,
            'left_out_flagged_share': share, 'left_out_limit': float(limit), 'vouches': bool(vouches),
            'vouches_why': why, 'holdout_grid': table, 'holdout_choice': chosen}
