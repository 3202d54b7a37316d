"""Rating a replay (ROS-free): the confusion table's `unknown` column and the timeline's `unknown` row."""
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from place_recognition.evaluation.live_rating import draw_timeline, evaluate_live, format_live, write_live_report

PLACES = ['kitchen', 'office']


def decision(label: str, frame: int, sift: bool = False):
    return SimpleNamespace(label=label, confident=label != 'unknown', confidence=0.5, cues=['crfh'] + ['sift'] * sift,
                           flags=[], notes=[], latency_ms=3.0, frame=frame, tau=0.1)


@dataclass
class Frames:
    stamps_ns: list
    labels: list


@dataclass
class Recording:
    decisions: dict
    hypotheses: dict = field(default_factory=dict)
    published_at: dict = field(default_factory=dict)
    duplicates: int = 0
    foreign: int = 0
    diagnostics: dict = field(default_factory=dict)


def replayed():
    """8 frames: 6 rated (2 of them decided unknown), 1 of a place the model does not know, 1 unlabelled."""
    labels = ['kitchen', 'kitchen', 'kitchen', 'office', 'office', 'office', 'garage', None]
    decided = ['kitchen', 'unknown', 'office', 'office', 'unknown', 'office', 'unknown', 'kitchen']
    stamps = [(100 + i) * 10**9 for i in range(len(labels))]
    rec = Recording({k: SimpleNamespace(doc=decision(d, i, sift=i % 2 == 1), at=float(i))
                     for i, (k, d) in enumerate(zip(stamps, decided))})
    return Frames(stamps, labels), rec


def test_confusion_has_an_unknown_column_and_rows_sum_to_the_rated_frames(tmp_path):
    frames, rec = replayed()
    result = evaluate_live(frames, rec, PLACES, None, {'bag': 'b'})
    assert result['rated'] == 6 and result['decided_unknown'] == 2
    assert result['confusion_columns'] == ['kitchen', 'office', 'unknown']
    assert result['confusion'] == [[1, 1, 1], [0, 2, 1]]
    assert sum(map(sum, result['confusion'])) == result['rated']
    assert '2 of the rated frames decided unknown' in format_live(result)
    report = write_live_report(result, frames, rec, tmp_path / 'report').read_text()
    assert '| true \\ decided | kitchen | office | unknown |' in report
    assert '| kitchen | 1 | 1 | 1 |' in report and '| office | 0 | 2 | 1 |' in report


def test_timeline_labels_its_unknown_row():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    frames, rec = replayed()
    fig, ax = plt.subplots()
    try:
        draw_timeline(ax, PLACES, frames, rec)
        ticks = dict(zip(ax.get_yticks(), (t.get_text() for t in ax.get_yticklabels())))
        decided_rows = {float(y) for c in ax.collections for _, y in c.get_offsets()}
    finally:
        plt.close(fig)
    assert ticks == {-1: 'unknown', 0: 'kitchen', 1: 'office'}
    assert -1.0 in decided_rows                      # the unknown decisions are drawn on that row
    assert np.isfinite(list(ticks)).all()
