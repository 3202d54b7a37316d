"""The camera subscription's QoS: large frames from a reliable camera arrive, a best-effort camera is named
(with the parameter that matches it), and `qos_overrides.<topic>.subscription.reliability` changes it."""
from __future__ import annotations

import time

import cv2
import pytest
from conftest import diag_values, image_msg, wait_until

pytestmark = pytest.mark.usefixtures('graph')


def _hypotheses(probe, ns):
    from std_msgs.msg import String
    return probe.record(String, f'{ns}/place_node/hypothesis')


def test_large_frames_from_a_reliable_camera_reach_the_node(probe, graph, live_frames):
    """640x480 .. 1920x1080 bgr8 frames (0.9 to 6 MB): with a best-effort subscription DDS lost most of
    them here (docs/ros2.md: 4/10 at 640x480, 1/10 at 1280x720), with the default reliable one none."""
    from sensor_msgs.msg import Image
    got = _hypotheses(probe, '/qos')
    pub = probe.publisher(Image, '/qos/image')
    frame = next(live_frames.iter_images())
    sizes = [(640, 480), (1280, 720), (1920, 1080)] * 2
    for i, (w, h) in enumerate(sizes):          # one at a time: the node's queue holds 2
        pub.publish(image_msg(cv2.resize(frame, (w, h)), 9100 + i))
        wait_until(lambda: len(got) > i, 30, f'the hypothesis of the {w}x{h} frame')
    values = diag_values(probe.diagnostic('qos/place_node: place recognition', newer_than=time.monotonic()))
    assert values['image QoS'] == 'reliable, keep_last 5' and int(values['frames in']) == len(sizes)
    assert int(values['frames lost in transport']) == 0
    assert 'listening on /qos/image (reliable, keep_last 5)' in graph['qos_place'].output


def test_a_best_effort_camera_is_named_with_the_parameter_that_matches_it(probe, graph):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    probe.publisher(Image, '/qos/image', QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT), wait=False)
    node = graph['qos_place']
    node.wait_for('offers a QoS this subscription (reliable, keep_last 5) cannot match (reliability)')
    assert 'set qos_overrides./qos/image.subscription.reliability:=best_effort' in node.output
    values = {}

    def counted():
        values.update(diag_values(probe.diagnostic('qos/place_node: place recognition', newer_than=time.monotonic())))
        return int(values['image publishers incompatible']) >= 1
    wait_until(counted, 20, 'the incompatible publisher in diagnostics')


def test_qos_overrides_make_the_subscription_best_effort(probe, graph, live_frames):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    node = graph['qos_be_place']
    assert 'listening on /qos_be/image (best_effort, keep_last 5)' in node.output
    got = _hypotheses(probe, '/qos_be')
    pub = probe.publisher(Image, '/qos_be/image', QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    frame = next(live_frames.iter_images())          # 320x240: small frames do arrive best effort
    deadline = time.monotonic() + 30
    i = 0
    while not got and time.monotonic() < deadline:   # best effort may lose one; one that arrives is enough
        pub.publish(image_msg(frame, 9200 + i))
        i += 1
        time.sleep(0.5)
    assert got, 'no frame from a best-effort camera reached the best-effort subscription'
    values = diag_values(probe.diagnostic('qos_be/place_node: place recognition', newer_than=time.monotonic()))
    assert values['image QoS'] == 'best_effort, keep_last 5'
    assert int(values['image publishers incompatible']) == 0
