"""The place node in process (not spun) hands every frame to the streaming cascade; zero stamps and stamp
gaps as it sees them."""
from __future__ import annotations

import pytest
from conftest import RecordingLogger, diag_values, image_msg, wait_until
from rclpy.parameter import Parameter

from place_recognition.nodes.place_node import PlaceNode
from place_recognition.runtime.streaming import StreamingCascade
from place_recognition.wire.decisions import PlaceDecision


@pytest.fixture
def node(probe, live_model, monkeypatch):
    made = []

    def factory(ns, **params):
        n = PlaceNode(namespace=ns, parameter_overrides=[
            Parameter('model', value=str(live_model[1])), *[Parameter(k, value=v) for k, v in params.items()]])
        n.published, n.statuses = [], []
        monkeypatch.setattr(n._decision_pub, 'publish', lambda m: n.published.append(PlaceDecision.from_msg(m)))
        monkeypatch.setattr(n._diag_pub, 'publish', lambda m: n.statuses.append(m.status[0]))
        made.append(n)
        return n
    yield factory
    for n in made:
        n.close()
        n.destroy_node()


def frame_msg(image, sec: float):
    msg = image_msg(image, 0)
    total = round(sec * 1e9)
    msg.header.stamp.sec, msg.header.stamp.nanosec = total // 1_000_000_000, total % 1_000_000_000
    return msg


def feed(n, image, stamps) -> None:
    """One frame at a time (each decided before the next: the queue holds 2)."""
    for i, sec in enumerate(stamps):
        n._on_image(frame_msg(image, sec))
        wait_until(lambda i=i: len(n.published) == i + 1, what=f'decision {i}')


def test_every_decision_goes_through_the_streaming_cascade(node, live_frames, monkeypatch):
    n = node('/engine', tau=-1e9)
    assert isinstance(n.engine, StreamingCascade) and n.engine.cascade is n.cascade
    submitted = []
    real = n.engine.submit
    monkeypatch.setattr(n.engine, 'submit', lambda *a, **k: submitted.append(a[1]) or real(*a, **k))
    feed(n, next(live_frames.iter_images()), [10.0, 10.2])
    assert submitted == [10.0, 10.2] and [d.stamp.sec for d in n.published] == [10, 10]
    assert n.engine.stats.decisions == 2 and n.engine.stats.frames == 2


def test_a_first_frame_stamped_zero_does_not_restart_the_filter(node, live_frames):
    """A bag exported from 0 s (export-bag did so): the node put the unstamped first frame on its receive
    clock, saw the second (0.2 s) before it and restarted the filter; the offline cascade kept 0."""
    n = node('/zero_first', tau=-1e9)
    if n.engine.filter is None:
        pytest.skip('the model has no temporal calibration')
    feed(n, next(live_frames.iter_images()), [0.0, 0.2, 0.4])
    assert n.engine.stats.filter_restarts == 0 and n.engine.filter.last_stamp == pytest.approx(0.4)


def feed_numbered(n, image, frames) -> None:
    """(stamp, publisher sequence number) frames, each decided before the next, with rclpy's message info."""
    before = len(n.published)
    for i, (sec, number) in enumerate(frames):
        n._on_image(frame_msg(image, sec), {'publication_sequence_number': number, 'source_timestamp': 0,
                                            'received_timestamp': 0, 'reception_sequence_number': None})
        wait_until(lambda i=i: len(n.published) == before + i + 1, what=f'decision {i}')


def test_frames_missing_between_stamps_are_counted_in_diagnostics(node, live_frames):
    n = node('/gaps', tau=-1e9)
    stamps = [5.0 + 0.2 * i for i in range(8)] + [5.0 + 0.2 * i for i in range(12, 14)]   # frames 8..11 missing
    feed(n, next(live_frames.iter_images()), stamps)
    n._publish_diagnostics()
    status = n.statuses[-1]
    assert diag_values(status)['frames missed'] == '4' and n.counters.frames_missed == 4
    assert '4 frames missed (sent, never received)' in status.message


def test_a_camera_pause_is_reported_as_a_pause_not_as_missing_frames(node, live_frames, monkeypatch):
    """45 frames at 15 fps, 10 s without frames, 45 more (the publisher's sequence numbers go on by one): the
    node said "149 frames missing before frame 45" and warned; it is one pause of 10 s, no frame missed."""
    n = node('/pause', tau=-1e9)
    log = RecordingLogger()
    monkeypatch.setattr(n, 'get_logger', lambda: log)
    frames = [(100.0 + k / 15, k + 1) for k in range(45)]
    frames += [(frames[-1][0] + 10.0 + k / 15, 46 + k) for k in range(45)]
    feed_numbered(n, next(live_frames.iter_images()), frames)
    n._publish_diagnostics()
    status, values = n.statuses[-1], diag_values(n.statuses[-1])
    assert (values['frames missed'], values['stream pauses'], values['longest stream pause s']) == ('0', '1', '10')
    assert 'missed' not in status.message and not log.said('warn', 'never received')
    (line,) = log.said('info', 'after a pause of 10 s')
    assert 'not lost frames' in line[1]
    lost = [(frames[-1][0] + (k + 4) / 15, 94 + k) for k in range(2)]       # 3 frames sent and lost in transport
    feed_numbered(n, next(live_frames.iter_images()), lost)
    assert n.counters.frames_missed == 3 and log.said('warn', '3 frames sent but never received before frame 90')
