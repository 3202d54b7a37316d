"""The SIFT node in process: every request it can name is answered (scores or `bad frame: ...`), frames above
max_image_pixels are refused before extraction, a full queue answers `overloaded` and says so in the log."""
from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
from conftest import RecordingLogger, diag_values, png_header, wait_until
from rclpy.parameter import Parameter

from place_recognition.nodes.sift_node import SiftNode
from place_recognition.wire.sift import COMPRESSED, RAW, SiftReply, SiftRequest


@pytest.fixture
def sift(probe, live_model, monkeypatch):
    made = []

    def factory(ns, **params):
        node = SiftNode(namespace=ns, parameter_overrides=[Parameter('model', value=str(live_model[1])),
                                                           *[Parameter(k, value=v) for k, v in params.items()]])
        node.replies = []
        monkeypatch.setattr(node._reply_pub, 'publish', lambda m: node.replies.append(SiftReply.from_json(m.data)))
        node.log = RecordingLogger()
        monkeypatch.setattr(node, 'get_logger', lambda: node.log)
        made.append(node)
        return node
    yield factory
    for node in made:
        node.close()
        node.destroy_node()


def _raw(node, request_id, image):
    h, w = image.shape[:2]
    return SiftRequest(request_id, '/client', node.model.identity, RAW,
                       {'encoding': 'bgr8', 'height': h, 'width': w, 'step': w * 3, 'is_bigendian': 0},
                       image.tobytes()).to_json()


def _compressed(node, request_id, data, fmt='png'):
    return SiftRequest(request_id, '/client', node.model.identity, COMPRESSED, {'format': fmt}, data).to_json()


def _send(node, text):
    from std_msgs.msg import String
    node._on_request(String(data=text))


def test_every_bad_frame_or_malformed_image_is_answered_bad_frame(sift, live_frames):
    node = sift('/sift_bad')
    rng = np.random.default_rng(0)
    good = next(live_frames.iter_images())
    _send(node, _raw(node, 1, rng.integers(0, 255, (2, 2, 3), np.uint8)))         # OpenCV's Harris-Laplace fails
    _send(node, _raw(node, 2, rng.integers(0, 255, (1, 5000, 3), np.uint8)))
    _send(node, _compressed(node, 3, cv2.imencode('.png', np.zeros((2, 2, 3), np.uint8))[1].tobytes()))
    _send(node, _raw(node, 4, good).replace(f'"height":{good.shape[0]}', '"height":1e400'))
    _send(node, _raw(node, 5, good).replace('"id":5', '"id":1.5'))                  # no integral id: no answer
    _send(node, _raw(node, 6, good))
    wait_until(lambda: len(node.replies) == 5, what='five replies')
    by_id = {r.request_id: r for r in node.replies}
    assert sorted(by_id) == [1, 2, 3, 4, 6]
    for i in (1, 2, 3):
        assert by_id[i].error.startswith('bad frame: unusable image: ') and 'Harris-Laplace' in by_id[i].error
        assert '\n' not in by_id[i].error
    assert by_id[4].error.startswith('bad frame: malformed image') and 'height must be an integer' in by_id[4].error
    assert by_id[6].error is None and by_id[6].output['cue'] == 'sift'
    assert node.counts['bad frames'] == 3 and node.counts['bad requests'] == 2
    published = []
    node._diag_pub = type('Recorder', (), {'publish': staticmethod(published.append)})()
    node._publish_diagnostics()
    assert node.counts['internal errors'] == 0 and node._worker.errors == 0 and not node.callback_errors
    assert 'sift_classify: ' in diag_values(published[0].status[0])['kernels']       # the CPU's path, once


def test_frames_above_max_image_pixels_are_refused_before_extraction(sift, live_frames, monkeypatch):
    node = sift('/sift_large', max_image_pixels=100 * 100)
    extracted = []
    real = node._cue.cue.extract
    monkeypatch.setattr(node._cue.cue, 'extract', lambda image: extracted.append(image.shape) or real(image))
    good = next(live_frames.iter_images())                                          # 96x96
    _send(node, _raw(node, 1, cv2.resize(good, (200, 150))))
    _send(node, _compressed(node, 2, png_header(16000, 16000)))
    _send(node, _raw(node, 3, good))
    wait_until(lambda: len(node.replies) == 3, what='three replies')
    by_id = {r.request_id: r for r in node.replies}
    assert by_id[1].error == 'bad frame: too large: image of 200x150 = 30000 pixels, more than max_image_pixels 10000'
    assert by_id[2].error.startswith('bad frame: too large: compressed image of 16000x16000')
    assert by_id[3].error is None and extracted == [good.shape]


def test_a_full_queue_answers_overloaded_and_logs_it(sift, live_frames, monkeypatch):
    node = sift('/sift_full', queue_size=1)
    release = threading.Event()
    answer = node._answer
    monkeypatch.setattr(node, '_answer', lambda request: release.wait(30) and answer(request))   # a busy worker
    good = next(live_frames.iter_images())
    try:
        for i in range(4):
            _send(node, _raw(node, i + 1, good))
        wait_until(lambda: node.counts['dropped'] >= 2, what='requests refused')
    finally:
        release.set()
    wait_until(lambda: len(node.replies) == 4, what='every request answered')
    refused = [r for r in node.replies if r.error is not None]
    assert len(refused) == node.counts['dropped'] and all(r.error == 'overloaded' for r in refused)
    said = node.log.said('warn', 'queue full (1 requests waiting)')
    assert said and said[0][2].get('throttle_duration_sec')


def test_the_first_reply_waits_for_a_reply_reader_then_never_again_in_vain(sift, monkeypatch):
    """A request can come before this node has discovered the requester's reply reader: the first reply
    waits for it (up to REPLY_MATCH_WAIT); a reply that waited in vain makes later ones go at once."""
    import time

    import place_recognition.nodes.sift_node as sift_node
    node = sift('/sift_wait')
    monkeypatch.setattr(sift_node, 'REPLY_MATCH_WAIT', 0.3)
    seen = iter([0, 0, 0, 1])                       # the reader is discovered on the fourth look
    monkeypatch.setattr(node._reply_pub, 'get_subscription_count', lambda: next(seen, 1))
    node._await_reply_reader()
    assert not node._reply_reader_missing
    monkeypatch.setattr(node._reply_pub, 'get_subscription_count', lambda: 0)
    t0 = time.monotonic()
    node._await_reply_reader()                      # none comes: waits REPLY_MATCH_WAIT once
    assert node._reply_reader_missing and time.monotonic() - t0 >= 0.3
    t0 = time.monotonic()
    node._await_reply_reader()                      # and not again
    assert time.monotonic() - t0 < 0.1


def test_model_load_s_says_none_yet_before_a_swap_and_a_failed_swap_logs_loading_first(sift, live_model, live_dir,
                                                                                      monkeypatch):
    import shutil

    from place_recognition.nodes import sift_node
    node = sift('/sift_small_ones')
    statuses = []
    monkeypatch.setattr(node._diag_pub, 'publish', lambda m: statuses.append(m.status[0]))
    node._publish_diagnostics()
    assert {kv.key: kv.value for kv in statuses[-1].values}['model load s'] == 'none yet'      # was nan
    broken = live_dir / 'broken_for_the_sift_log'
    shutil.copytree(live_model[1], broken, dirs_exist_ok=True)
    (broken / 'model.json').write_text('{"format": ')
    real = sift_node.resolve_model_path
    calls = [0]

    def slow(value):             # the log line's own lookup comes after the load started
        calls[0] += 1
        if calls[0] > 1:
            __import__('time').sleep(0.3)
        return real(value)
    monkeypatch.setattr(sift_node, 'resolve_model_path', slow)
    assert node.set_parameters([Parameter('model', value=str(broken))])[0].successful
    wait_until(lambda: node.swaps['failed'] == 1 and node.log.said('info', 'loading model'), what='the failed load')
    texts = [text for _, text, _ in node.log.lines]
    loading = next(i for i, t in enumerate(texts) if t.startswith('loading model'))
    failed = next(i for i, t in enumerate(texts) if t.startswith('model swap failed'))
    assert loading < failed
    assert 'throttle_duration_sec' not in node.log.lines[failed][2]      # each failed swap (a user's action) says why
