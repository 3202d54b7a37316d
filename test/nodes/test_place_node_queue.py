"""The place node's queue, in process: the image callback never waits; under overload the oldest frames go."""
from __future__ import annotations

import time

import numpy as np
from conftest import image_msg
from rclpy.parameter import Parameter

from place_recognition.nodes.place_node import PlaceNode


def test_overload_drops_the_oldest_frames_counts_them_and_keeps_frame_order(probe, live_model, live_frames,
                                                                            monkeypatch):
    node = PlaceNode(namespace='/queue_test', parameter_overrides=[
        Parameter('model', value=str(live_model[1])), Parameter('queue_size', value=1),
        Parameter('tau', value=-1e9)])                       # CRFH only: the test is about the queue
    published = []
    monkeypatch.setattr(node._decision_pub, 'publish', lambda msg: published.append(msg))
    slow = node.cascade.evaluate

    def slow_evaluate(*args, **kwargs):                       # a CRFH that takes 50 ms: the node is overloaded
        time.sleep(0.05)
        return slow(*args, **kwargs)
    monkeypatch.setattr(node.cascade, 'evaluate', slow_evaluate)
    try:
        image = next(live_frames.iter_images())
        t0 = time.monotonic()
        for i in range(20):
            node._on_image(image_msg(image, 100 + i))
        callback_s = time.monotonic() - t0
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (node._queue or len(published) + node.counters.frames_dropped < 20):
            time.sleep(0.02)
        time.sleep(0.2)
    finally:
        node.close()
        node.destroy_node()
    from place_recognition.wire.decisions import PlaceDecision
    stamps = [PlaceDecision.from_msg(m).stamp.sec for m in published]
    c = node.counters
    assert callback_s < 0.05 * 3               # 20 callbacks took less than three classifications: no waiting
    assert c.frames_in == 20 and c.frames_dropped >= 15
    assert len(stamps) + c.frames_dropped == 20
    assert stamps == sorted(stamps) and stamps[-1] == 119      # the newest frame is kept, order preserved
    assert np.all(np.diff(stamps) > 0)
