"""The place node in process (not spun: its callbacks are called by the test): what it does with frames that
are too large, a passive subscriber on sift_request, odd SIFT replies, stamps, windows of bad or no frames,
and a context shut down under it (Ctrl-C)."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from conftest import RecordingLogger, diag_values, image_msg, png_header, wait_until
from rclpy.parameter import Parameter

from place_recognition.data import frames
from place_recognition.nodes.common import ERROR, WARN
from place_recognition.nodes.place_node import WARN_WINDOW, PlaceNode
from place_recognition.wire.decisions import PlaceDecision, PlaceSet
from place_recognition.wire.sift import OVERLOADED, SiftReply, SiftRequest


class Node:
    """A PlaceNode in namespace `ns` with its decisions, requests and diagnostics captured and its log recorded."""

    def __init__(self, monkeypatch, model_path, ns, **params):
        self.node = PlaceNode(namespace=ns, parameter_overrides=[
            Parameter('model', value=str(model_path)), Parameter('temporal_gate', value=0.0),
            *[Parameter(k, value=v) for k, v in params.items()]])
        self.decisions, self.requests, self.diagnostics, self.places = [], [], [], []
        monkeypatch.setattr(self.node._decision_pub, 'publish',
                            lambda m: self.decisions.append(PlaceDecision.from_msg(m)))
        monkeypatch.setattr(self.node._places_pub, 'publish', lambda m: self.places.append(PlaceSet.from_msg(m)))
        monkeypatch.setattr(self.node._diag_pub, 'publish', lambda m: self.diagnostics.append(m.status[0]))
        if hasattr(self.node, '_request_pub'):
            monkeypatch.setattr(self.node._request_pub, 'publish',
                                lambda m: self.requests.append(SiftRequest.from_json(m.data)))
        self.log = RecordingLogger()
        monkeypatch.setattr(self.node, 'get_logger', lambda: self.log)

    def tick(self):
        """One diagnostics tick (the node's 1 Hz timer); the status it published."""
        self.node._publish_diagnostics()
        return self.diagnostics[-1]

    def close(self):
        self.node.close()
        self.node.destroy_node()


@pytest.fixture
def make(monkeypatch, probe, live_model):
    made = []

    def factory(ns, **params):
        n = Node(monkeypatch, live_model[1], ns, **params)
        made.append(n)
        return n
    yield factory
    for n in made:
        n.close()


def test_frames_above_max_image_pixels_are_bad_frames_refused_before_decoding(make, live_frames, monkeypatch):
    from sensor_msgs.msg import CompressedImage
    n = make('/too_large', max_image_pixels=100 * 100, tau=-1e9)
    compressed = make('/too_large_c', max_image_pixels=100 * 100, tau=-1e9, compressed=True)
    decoded = []
    for name in ('decode_image', 'decode_compressed'):          # the heavy work must not start
        real = getattr(frames, name)
        monkeypatch.setattr(frames, name, lambda *a, _real=real, **k: decoded.append(1) or _real(*a, **k))
    frame = next(live_frames.iter_images())                      # 96x96: within the limit
    n.node._on_image(image_msg(cv2.resize(frame, (200, 150)), 1))
    n.node._on_image(image_msg(frame, 2))
    big_png = CompressedImage(format='png', data=png_header(16000, 16000) + b'\0' * 64)    # header only
    compressed.node._on_image(big_png)
    jpeg = CompressedImage(format='jpeg', data=cv2.imencode('.jpg', cv2.resize(frame, (120, 90)))[1].tobytes())
    compressed.node._on_image(jpeg)
    wait_until(lambda: n.node.counters.frames_bad + n.node.counters.hypotheses == 2, what='the raw frames')
    wait_until(lambda: compressed.node.counters.frames_bad == 2, what='the compressed frames')
    assert n.node.counters.bad_by_kind == {'too large': 1} and [d.stamp.sec for d in n.decisions] == [2]
    assert compressed.node.counters.bad_by_kind == {'too large': 2}
    assert len(decoded) == 1                                     # only the 96x96 frame was decoded
    assert n.log.said('warn', 'too large: image of 200x150 = 30000 pixels, more than max_image_pixels 10000')
    assert compressed.log.said('warn', 'compressed image of 16000x16000')
    assert diag_values(n.tick())['frames bad: too large'] == '1'


def test_a_passive_subscriber_on_sift_request_is_not_a_sift_node(make, probe, live_frames):
    """A bag recorder on sift_request: unsure frames are decided at once, flagged 'no SIFT node', as
    diagnostics and ~/places say (before, each one was sent and waited out its timeout)."""
    from std_msgs.msg import String
    n = make('/recorder', tau=1e9, sift_timeout=5.0)
    probe.record(String, '/recorder/sift_request')
    wait_until(lambda: n.node._request_pub.get_subscription_count() > 0, what='the recorder matched')
    n.node._on_image(image_msg(next(live_frames.iter_images()), 3))
    wait_until(lambda: n.decisions, 4.0, 'a decision before the SIFT timeout (5 s)')
    assert n.decisions[0].flags == ['sift: no SIFT node'] and n.requests == []
    assert n.node.engine.stats.sift_unavailable == 1 and n.node.engine.stats.sift_requests == 0
    assert diag_values(n.tick())['SIFT node connected'] == 'no'


def _ask(n, frame, sec):
    """Send one unsure frame to a (pretended) SIFT node; the request it published."""
    count = len(n.requests)
    n.node._on_image(image_msg(frame, sec))
    wait_until(lambda: len(n.requests) > count, what='a SIFT request')
    return n.requests[-1]


def _reply(n, request, **fields):
    doc = {'schema': 'place_recognition/SiftReply', 'version': 1, 'id': request.request_id,
           'client': request.client, 'model': n.node.model.identity, 'output': None, 'error': None,
           'node': '/fake_sift', **fields}
    from std_msgs.msg import String
    n.node._on_reply(String(data=json.dumps(doc)))


def test_sift_replies_overloaded_another_model_and_unreadable_are_counted_and_flagged(make, live_model, live_frames,
                                                                                     monkeypatch):
    n = make('/replies', tau=1e9, sift_timeout=30.0)
    monkeypatch.setattr(n.node, '_sift_reachable', lambda: True)
    frame = next(live_frames.iter_images())
    _reply(n, _ask(n, frame, 1), error=OVERLOADED)
    _reply(n, _ask(n, frame, 2), error='overloaded: request dropped by the SIFT node')     # an older SIFT node
    request = _ask(n, frame, 3)
    runner_output = {'cue': 'sift', 'f_oaa': [0.0] * len(live_model[0].places), 'f_oao': []}
    _reply(n, request, model='sha256:another', output=runner_output)
    from std_msgs.msg import String
    n.node._on_reply(String(data='{"schema":"place_recognition/SiftReply","version":1,"id":1e400,"client":"c",'
                                 '"model":"m","output":null,"error":"x"}'))
    n.node._on_reply(String(data=SiftReply(1.5, request.client, 'm', error='x').to_json()))
    wait_until(lambda: len(n.decisions) == 3, what='three decisions')
    flags = [d.flags for d in n.decisions]
    assert flags[0] == flags[1] == ['sift: overloaded']
    assert flags[2][0].startswith('sift: model mismatch: the reply names model sha256:another')
    assert n.decisions[2].cues == ['crfh'] and not n.decisions[2].confident
    c, s = n.node.counters, n.node.engine.stats
    assert (s.sift_overloaded, c.sift_errors, c.sift_unreadable, s.sift_late_replies) == (2, 1, 2, 0)
    values = diag_values(n.tick())
    assert values['internal errors'] == '0' and values['SIFT skipped (overloaded)'] == '2'
    assert values['SIFT errors'] == '1'
    assert 'crfh_classify: ' in values['kernels'] and 'sift_classify: ' in values['kernels']   # the path, once
    assert n.log.said('warn', 'is overloaded') and n.log.said('warn', 'replies with model sha256:another')
    assert n.log.said('warn', 'id must be an integer, got inf')


def test_places_says_sift_is_not_connected_while_the_node_counts_absent_and_again_when_it_answers(make, live_frames,
                                                                                                 monkeypatch):
    """A SIGKILLed SIFT node still looks reachable (its DDS endpoints linger): after the timeouts it counts
    absent, and ~/places is published again with sift_connected false, then true once a probe is answered
    (it stayed true through the whole absence)."""
    n = make('/absent_places', tau=1e9, sift_timeout=0.05, sift_absent_after=2, sift_probe_period=0.1)
    monkeypatch.setattr(n.node, '_sift_reachable', lambda: True)       # reachable, and answers nothing
    n.node._watch_sift_node()
    assert n.places[-1].sift_connected is True
    frame = next(live_frames.iter_images())
    for i in range(2):
        n.node._on_image(image_msg(frame, 1 + i))
        wait_until(lambda i=i: len(n.decisions) == i + 1, what=f'timed-out decision {i}')
    assert n.node.stream.absent and n.places[-1].sift_connected is False
    assert diag_values(n.tick())['SIFT node connected'] == 'absent (timeouts)'
    n.node._watch_sift_node()                                           # still reachable: nothing changes
    assert n.places[-1].sift_connected is False
    import time
    time.sleep(0.15)
    count = len(n.requests)
    n.node._on_image(image_msg(frame, 5))                               # decided at once, and probes
    wait_until(lambda: len(n.requests) > count and len(n.decisions) == 3, what='the probe')
    assert n.decisions[-1].flags == ['sift: absent']
    cue = n.node.model.cue('sift')
    _reply(n, n.requests[-1], output=cue.evaluate(cue.cue.extract(frame)).to_dict())
    assert not n.node.stream.absent and n.places[-1].sift_connected is True


def test_sift_timeouts_and_queue_drops_are_logged(make, live_frames, monkeypatch):
    n = make('/timeouts', tau=1e9, sift_timeout=0.05, queue_size=1)
    monkeypatch.setattr(n.node, '_sift_reachable', lambda: True)       # a SIFT node that never answers
    frame = next(live_frames.iter_images())
    n.node._on_image(image_msg(frame, 1))
    wait_until(lambda: n.decisions, what='the timed-out decision')
    assert n.decisions[0].flags == ['sift: timeout']
    timeouts = n.log.said('warn', 'no SIFT reply within 0.05 s')
    assert timeouts and timeouts[0][2].get('throttle_duration_sec')
    slow = n.node.cascade.evaluate
    monkeypatch.setattr(n.node.cascade, 'evaluate', lambda *a, **k: __import__('time').sleep(0.2) or slow(*a, **k))
    for i in range(5):
        n.node._on_image(image_msg(frame, 10 + i))
    assert n.node.counters.frames_dropped >= 2
    drops = n.log.said('warn', 'queue full (queue_size 1)')
    assert drops and drops[0][2].get('throttle_duration_sec')


def test_stamps_going_back_restart_the_filter_counted_and_zero_stamps_follow_the_real_ones(make, live_frames):
    n = make('/stamps', tau=-1e9)
    if n.node._filter is None:
        pytest.skip('the model has no temporal calibration')
    frame = next(live_frames.iter_images())
    for sec in (100, 101, 102, 50, 51, 20):                     # two jumps back
        n.node._on_image(image_msg(frame, sec))
        wait_until(lambda: len(n.decisions) + n.node.counters.frames_dropped == n.node.counters.frames_in,
                   what='the decision')
    assert n.node.engine.stats.filter_restarts == 2
    assert n.log.said('warn', 'before the previous frame') and '2 temporal filter restarts' in n.tick().message
    mixed = make('/stamps_mixed', tau=-1e9)
    for i in range(8):                                           # every other frame stamped 0
        mixed.node._on_image(image_msg(frame, 0 if i % 2 else 1_700_000_000 + 100 * i))
        wait_until(lambda: len(mixed.decisions) == i + 1, what='the decision')
    assert mixed.node.engine.stats.filter_restarts == 0


def test_error_when_every_frame_of_the_window_was_bad_even_after_good_ones(make, live_frames):
    from sensor_msgs.msg import Image
    n = make('/levels', tau=-1e9)
    frame = next(live_frames.iter_images())
    for i in range(3):                                           # one at a time: the queue holds 2
        n.node._on_image(image_msg(frame, i + 1))
        wait_until(lambda: n.node.counters.hypotheses == i + 1, what='the good frame')
    assert n.tick().level[0] != ERROR
    bad = Image(height=96, width=96, encoding='mono16', step=192, data=bytes(96 * 192))       # a depth stream
    for tick in range(WARN_WINDOW + 1):
        n.node._on_image(bad)
        wait_until(lambda: n.node.counters.frames_bad == tick + 1, what='the bad frame')
        status = n.tick()
    assert status.level[0] == ERROR and 'bad frames' in status.message


def test_warn_when_no_frames_come_saying_whether_a_publisher_is_there(make, probe, live_frames):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    n = make('/no_frames', tau=-1e9)
    statuses = [n.tick() for _ in range(WARN_WINDOW)]
    assert all(s.message == 'ok' for s in statuses)              # not before a whole window passed
    status = n.tick()
    assert status.level[0] == WARN and status.message == 'no frames: no publisher on /no_frames/image'
    assert n.log.said('warn', 'no frames: no publisher on /no_frames/image')
    probe.publisher(Image, '/no_frames/image')                    # matched, but sends nothing
    wait_until(lambda: n.tick().message == 'no frames for 5 s from 1 matched publisher(s) on /no_frames/image',
               20, 'the matched publisher named')
    n.node._on_image(image_msg(next(live_frames.iter_images()), 1))
    wait_until(lambda: n.node.counters.hypotheses == 1, what='the frame')
    assert 'no frames' not in n.tick().message and n.log.said('info', 'frames arrive on /no_frames/image')
    other = make('/no_frames_be', tau=-1e9)
    probe.publisher(Image, '/no_frames_be/image', QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT),
                    wait=False)

    def named():
        return 'offer best effort' in other.tick().message
    wait_until(named, 20, 'the best-effort publisher named')
    assert ('set qos_overrides./no_frames_be/image.subscription.reliability:=best_effort'
            in other.diagnostics[-1].message)


def test_frames_lost_in_transport_are_counted_and_warned(make):
    from types import SimpleNamespace
    n = make('/lost', tau=-1e9)
    n.node._on_frames_lost(SimpleNamespace(total_count=7, total_count_change=7))
    status = n.tick()
    assert diag_values(status)['frames lost in transport'] == '7' and '7 frames lost in transport' in status.message
    assert n.log.said('warn', '7 frames on /lost/image lost in transport')


def test_a_publish_after_the_context_was_shut_down_is_neither_logged_nor_counted(probe, live_model, live_frames):
    """Ctrl-C: rclpy's signal handler shuts the context down while the worker still classifies a frame;
    its publish then fails ("publisher's context is invalid"), which is the shutdown, not an error."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    node = PlaceNode(context=context, namespace='/shutdown', parameter_overrides=[
        Parameter('model', value=str(live_model[1])), Parameter('tau', value=-1e9)])
    log = RecordingLogger()
    node._worker._logger = log
    try:
        context.try_shutdown()
        node._on_image(image_msg(next(live_frames.iter_images()), 1))
        node._worker._thread.join(20)              # the worker ends: it has nothing left to publish to
        assert not node._worker.running
        assert node._worker.errors == 0 and not log.said('error', '')
        assert node.counters.frames_in == 1 and node.counters.hypotheses == 0
    finally:
        node.close()
        node.destroy_node()


def test_integers_are_taken_for_double_parameters_at_startup_and_at_run_time(make):
    n = make('/ints', sift_timeout=1, temporal_gate=0, tau=1)      # as a params file's YAML integers give them
    node = n.node
    for name, value in (('sift_timeout', 1.0), ('temporal_gate', 0.0), ('tau', 1.0)):
        param = node.get_parameter(name)
        assert param.type_ == Parameter.Type.DOUBLE and param.value == value, name
    assert node.sift_timeout == 1.0 and node._gate.threshold is None and node.cascade.tau == 1.0
    assert node.set_parameters([Parameter('sift_timeout', value=2)])[0].successful
    assert node.get_parameter('sift_timeout').value == 2.0 and node.sift_timeout == 2.0
    assert node.set_parameters([Parameter('temporal_gate', value=1)])[0].successful and node._gate.threshold == 1.0
    refused = node.set_parameters([Parameter('tau', value='high')])[0]
    assert not refused.successful and refused.reason       # rclpy's: wrong parameter type
    refused = node.set_parameters([Parameter('sift_timeout', value=0)])[0]
    assert not refused.successful
    assert math.isclose(node.sift_timeout, 2.0)


def test_the_frame_size_is_read_from_compressed_headers():
    compressed_size = frames.compressed_size
    rng = np.random.default_rng(0)
    for w, h in ((37, 23), (641, 479), (3, 2)):
        image = rng.integers(0, 255, (h, w, 3), np.uint8)
        for ext, params in (('.png', []), ('.jpg', []), ('.jpg', [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), ('.bmp', []),
                            ('.webp', []), ('.webp', [cv2.IMWRITE_WEBP_QUALITY, 101]), ('.tiff', [])):
            data = cv2.imencode(ext, image, params)[1]
            assert compressed_size(data.tobytes()) == (w, h), (ext, params)
            assert compressed_size(data) == (w, h), (ext, params)
    assert compressed_size(png_header(16000, 16000)) == (16000, 16000)
    for junk in (b'', b'\xff\xd8 not really a jpeg', b'\x89PNG\r\n\x1a\n', b'GIF8', bytes(100)):
        assert compressed_size(junk) is None


def test_max_pending_sift_reached_is_flagged_overloaded_counted_and_logged(make, live_frames, monkeypatch):
    n = make('/pending', tau=1e9, sift_timeout=30.0, max_pending_sift=1)
    monkeypatch.setattr(n.node, '_sift_reachable', lambda: True)       # a SIFT node that does not answer yet
    frame = next(live_frames.iter_images())
    _ask(n, frame, 1)
    n.node._on_image(image_msg(frame, 2))
    wait_until(lambda: n.node.engine.stats.sift_overloaded == 1, what='the second frame shed')
    _reply(n, n.requests[0], error=OVERLOADED)
    wait_until(lambda: len(n.decisions) == 2, what='both decisions')
    assert [d.flags for d in n.decisions] == [['sift: overloaded']] * 2 and len(n.requests) == 1
    said = n.log.said('warn', '1 SIFT requests in flight (max_pending_sift)')
    assert said and said[0][2].get('throttle_duration_sec')


def test_each_sift_skip_is_counted_under_one_key_named_as_its_flag(make, live_frames, monkeypatch):
    """`SIFT node absent` read 0 through an absence, whose count was under `SIFT skipped (node absent after
    timeouts)`: one fact, one name, as the decision's flag says it."""
    n = make('/skip_names', tau=1e9, sift_timeout=0.05, sift_absent_after=1, sift_probe_period=600.0)
    frame = next(live_frames.iter_images())
    n.node._on_image(image_msg(frame, 1))                               # no SIFT node reachable
    wait_until(lambda: len(n.decisions) == 1, what='the first decision')
    monkeypatch.setattr(n.node, '_sift_reachable', lambda: True)       # reachable, never answers
    for sec in (2, 3, 4):                                               # a timeout: absent; then skipped twice
        n.node._on_image(image_msg(frame, sec))
        wait_until(lambda sec=sec: len(n.decisions) == sec, what=f'decision {sec}')
    assert [d.flags for d in n.decisions] == [['sift: no SIFT node'], ['sift: timeout'], ['sift: absent'],
                                              ['sift: absent']]
    values = diag_values(n.tick())
    assert (values['SIFT skipped (no SIFT node)'], values['SIFT skipped (SIFT node absent)']) == ('1', '2')
    assert values['SIFT timeouts'] == '1' and values['SIFT node connected'] == 'absent (timeouts)'
    assert not {'SIFT node absent', 'SIFT skipped (node absent after timeouts)'} & set(values)


def test_model_load_s_says_none_yet_before_a_swap(make):
    n = make('/load_s')
    assert diag_values(n.tick())['model load s'] == 'none yet'            # was nan


def test_setting_sift_timeout_is_logged_as_tau_and_the_gate_are(make):
    n = make('/small_ones')
    assert n.node.set_parameters([Parameter('sift_timeout', value=1.5)])[0].successful
    assert n.node.sift_timeout == 1.5 and n.log.said('info', 'sift_timeout set to 1.5 s')
    assert n.node.set_parameters([Parameter('tau', value=0.25)])[0].successful
    assert n.log.said('info', 'tau set to 0.25') and not n.log.said('info', 'sift_timeout set to 0.5')


def test_a_failed_swap_logs_loading_before_failed(make, live_model, live_dir, monkeypatch):
    """The load runs in a thread: a model that fails at once logged "model swap failed" before the node's own
    "loading model" line, which the parameter callback wrote after starting the load."""
    import shutil

    from place_recognition.nodes import place_node
    broken = live_dir / 'broken_for_the_log'
    shutil.copytree(live_model[1], broken, dirs_exist_ok=True)
    (broken / 'model.json').write_text('{"format": ')
    n = make('/swap_log_order')
    real = place_node.resolve_model_path
    slow = lambda value: (__import__('time').sleep(0.3), real(value))[1]       # noqa: E731 (a slow moment)
    monkeypatch.setattr(place_node, 'resolve_model_path', slow)
    assert n.node.set_parameters([Parameter('model', value=str(broken))])[0].successful
    wait_until(lambda: n.node.swap.failed == 1 and n.log.said('info', 'loading model'), what='the failed load')
    texts = [text for _, text, _ in n.log.lines]
    loading = next(i for i, t in enumerate(texts) if t.startswith('loading model'))
    failed = next(i for i, t in enumerate(texts) if t.startswith('model swap failed'))
    assert loading < failed
    assert 'throttle_duration_sec' not in n.log.lines[failed][2]      # each failed swap (a user's action) says why
