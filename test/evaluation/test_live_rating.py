"""Rating a replay (ROS-free): the confusion table's `unknown` column and the timeline's `unknown` row."""
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from place_recognition.evaluation.live_rating import draw_timeline, evaluate_live, format_live, write_live_report

PLACES = ['kitchen', 'office']


def decision(label: str, frame: int, sift: bool = False, reliable: bool = False, filtered: str | None = None,
             filtered_reliable: bool = False):
    f = None if filtered is None else {'label': filtered, 'reliable': filtered_reliable}
    return SimpleNamespace(label=label, confident=label != 'unknown', confidence=0.5, cues=['crfh'] + ['sift'] * sift,
                           flags=[], notes=[], latency_ms=3.0, frame=frame, tau=0.1, unknown=label == 'unknown',
                           reliable=reliable, filtered=f, filtered_unknown=filtered == 'unknown',
                           filtered_reliable=None if f is None else filtered_reliable)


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
    assert result['unknown_place'] == {'frames': 1, 'decided_unknown_fraction': 1.0, 'reliable_fraction': 0.0,
                                       'filtered_frames': 0, 'filtered_unknown_fraction': None,
                                       'filtered_reliable_fraction': None, 'labels': ['garage']}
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


def test_frames_of_places_the_model_does_not_know_are_reported_with_what_the_nodes_answered():
    """A replay of a room the model never saw rates nothing, and says how often the nodes called it unknown and
    how often they vouched for a known room there (each such flag a wrong room)."""
    stamps = [(200 + i) * 10**9 for i in range(4)]
    docs = [decision('unknown', 0, filtered='kitchen'), decision('kitchen', 1, reliable=True, filtered='kitchen',
                                                                 filtered_reliable=True),
            decision('office', 2, filtered='unknown'), decision('unknown', 3, filtered='unknown')]
    rec = Recording({k: SimpleNamespace(doc=d, at=float(i)) for i, (k, d) in enumerate(zip(stamps, docs))})
    result = evaluate_live(Frames(stamps, ['garage'] * 4), rec, PLACES, None, {'bag': 'b'})
    assert result['rated'] == 0 and result['unrated_unknown_place'] == 4
    assert result['unknown_place'] == {'frames': 4, 'decided_unknown_fraction': 0.5, 'reliable_fraction': 0.25,
                                       'filtered_frames': 4, 'filtered_unknown_fraction': 0.5,
                                       'filtered_reliable_fraction': 0.25, 'labels': ['garage']}
    assert ('on the 4 frames of places the model does not know: 50.0% decided unknown, 25.0% reliable (each a wrong '
            'room); filtered 50.0% unknown, 25.0% filtered reliable') in format_live(result)
