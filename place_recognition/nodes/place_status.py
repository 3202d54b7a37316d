"""What `place_node` counts and how its diagnostics status reads them (ROS-free: plain dicts in and out)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

WARN_WINDOW = 5      # diagnostics ticks (s): a problem seen within this window keeps the status at WARN


@dataclass
class Counters:
    """What the node itself counts; the streaming cascade's own counts are `engine.stats`."""

    frames_in: int = 0
    frames_dropped: int = 0
    frames_bad: int = 0
    bad_by_kind: dict = field(default_factory=dict)
    frames_missed: int = 0        # frames the camera sent that never arrived (`runtime.stamps.StampGaps`)
    pauses: int = 0               # gaps of the stream that no lost frame explains (the camera paused, restarted)
    longest_pause: float = 0.0    # seconds between the stamps around the longest pause
    hypotheses: int = 0
    uninformative: int = 0
    sift_errors: int = 0          # error replies (model mismatch, bad frame), replies of another model, bad scores
    sift_unreadable: int = 0      # replies on sift_reply that are not a readable SiftReply
    internal_errors: int = 0      # caught in callbacks and the worker (common.internal_errors), logged
    frames_lost: int = 0          # frames DDS reports lost before they reached the node (message_lost event)
    qos_incompatible: int = 0     # image publishers found with a QoS this subscription cannot match


# counters that grew within the window, as the status message says them
PROBLEMS = (('frames_lost', 'frames lost in transport'), ('frames_dropped', 'frames dropped'),
            ('frames_missed', 'frames missed (sent, never received)'),
            ('sift_errors', 'SIFT errors'), ('sift_unreadable', 'unreadable SIFT replies'),
            ('sift_overloaded', 'frames decided without SIFT (overloaded)'), ('frames_bad', 'bad frames'),
            ('filter_restarts', 'temporal filter restarts (stamps went back)'),
            ('internal_errors', 'internal errors (see the log)'))

# diagnostics key -> counter, in the order they are published (frames bad by kind after 'frames bad')
FRAME_VALUES = (('frames in', 'frames_in'), ('frames dropped', 'frames_dropped'), ('frames bad', 'frames_bad'))
COUNT_VALUES = (
    ('frames lost in transport', 'frames_lost'), ('frames missed', 'frames_missed'), ('stream pauses', 'pauses'),
    ('longest stream pause s', 'longest_pause'),
    ('hypotheses', 'hypotheses'), ('decisions', 'decisions'), ('frames uninformative', 'uninformative'),
    ('SIFT requests', 'sift_requests'), ('SIFT replies', 'sift_replies'), ('SIFT timeouts', 'sift_timeouts'),
    ('SIFT errors', 'sift_errors'), ('SIFT unreadable replies', 'sift_unreadable'),
    ('SIFT late replies', 'sift_late_replies'), ('SIFT skipped (no SIFT node)', 'sift_unavailable'),
    ('SIFT skipped (SIFT node absent)', 'sift_absent'), ('SIFT skipped (overloaded)', 'sift_overloaded'),
    ('SIFT skipped (temporal gate)', 'sift_gated'), ('SIFT probes', 'sift_probes'),
    ('frames held for the temporal gate', 'held'), ('temporal filter restarts', 'filter_restarts'),
    ('internal errors', 'internal_errors'))


def window_problems(snapshot: dict, last: dict) -> tuple[list[str], bool]:
    """(problems within the window, whether every frame of it was bad) from two snapshots of the counts."""
    def grown(name: str) -> int:
        return snapshot[name] - last.get(name, 0)
    problems = []
    if grown('sift_timeouts') or grown('sift_unavailable') or grown('sift_absent'):
        problems.append('SIFT node does not answer')
    problems += [f'{grown(k)} {what}' for k, what in PROBLEMS if grown(k)]
    return problems, bool(grown('frames_bad') and not grown('hypotheses'))


def count_values(snapshot: dict) -> list[tuple[str, object]]:
    """The counts as diagnostics key-values, with the fraction of frames that needed SIFT."""
    n = snapshot['hypotheses']
    fraction = (snapshot['sift_requests'] - snapshot['sift_probes']) / n if n else math.nan
    values = [(label, snapshot[k]) for label, k in FRAME_VALUES]
    values += [(f'frames bad: {k}', v) for k, v in sorted(snapshot['bad_by_kind'].items())]
    values += [(label, snapshot[k]) for label, k in COUNT_VALUES]
    after = next(i for i, (label, _) in enumerate(values) if label == 'frames uninformative') + 1
    values.insert(after, ('fraction of frames that needed SIFT', fraction))
    return values
