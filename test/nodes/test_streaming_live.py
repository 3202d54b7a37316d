"""Freshly started nodes as separate processes: live equals offline from the first frame while the SIFT node
is slow at first, and a SIGKILLed SIFT node holds no confident decision back and is used again once restarted."""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import numpy as np
from conftest import CONNECTED, NodeProcess, image_msg

from place_recognition.evaluation.live_rating import evaluate_live, live_tau
from place_recognition.nodes.replay import offline_decisions, read_bag_frames, replay
from place_recognition.wire.decisions import PlaceDecision

SLOW_SIFT = Path(__file__).with_name('slow_sift_node.py')


def test_live_equals_offline_from_the_first_frame_with_a_sift_node_slow_at_first(live_model, live_frames, tmp_path):
    """Frames in runs of one place at 5 fps, every frame unsure, the temporal gate on, into nodes started for
    this replay; the SIFT node's first 4 answers take 1 s, so frames arrive while earlier ones wait for SIFT.
    The bag is exported as `export-bag` writes it (its first stamp used to be 0)."""
    from place_recognition.data.bags import export_bag
    model = live_model[0]
    order = np.argsort(live_frames.labels, kind='stable')
    export_bag(live_frames.subset(np.r_[order, order]), str(tmp_path / 'bag'), fps=5.0)
    common = {'model': str(live_model[1]), 'method': 'moaa'}
    place = NodeProcess('place_node', {**common, 'tau': 1e9, 'temporal_gate': 0.5, 'sift_timeout': 5.0}, '/fresh')
    sift = NodeProcess('sift_node', common, '/fresh', executable=[sys.executable, str(SLOW_SIFT), '4', '1.0'])
    try:
        place.wait_ready()
        sift.wait_ready()
        place.wait_for(CONNECTED)
        frames = read_bag_frames(str(tmp_path / 'bag'))
        rec = replay(frames, rate=1.0, image_topic='/fresh/image', decision_topic='/fresh/place_node/decision')
    finally:
        sift.stop()
        place.stop()
    assert len(rec.decisions) == len(frames) == 24
    offline = offline_decisions(model, frames, 'moaa', {k: live_tau(r.doc) for k, r in rec.decisions.items()},
                                rec.places.temporal_gate)
    result = evaluate_live(frames, rec, model.places, offline)
    assert result['live_equals_offline'] is True, result['offline_mismatch_examples']
    gated = sum(any(f.startswith('temporal gate') for f in r.doc.flags) for r in rec.decisions.values())
    assert 0 < gated < len(frames)
    assert 'temporal filter starts over' not in place.output


def test_a_killed_sift_node_holds_no_confident_decision_back_and_a_restarted_one_is_used(probe, live_model,
                                                                                         live_frames, tau_split):
    """... and ~/places says sift_connected false once the killed node counts absent, true when one is back."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from place_recognition.wire.decisions import PlaceSet
    common = {'model': str(live_model[1]), 'method': 'moaa'}
    place = NodeProcess('place_node', {**common, 'tau': f'{tau_split:.12f}', 'temporal_gate': 0.0,
                                       'sift_timeout': 0.4, 'sift_absent_after': 3, 'sift_probe_period': 1.0},
                        '/dead')
    sift = NodeProcess('sift_node', common, '/dead')
    restarted = None
    images = list(live_frames.iter_images())
    seen = probe.record(String, '/dead/place_node/decision')
    places = probe.record(String, '/dead/place_node/places', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def connected(after: float) -> list:
        return [PlaceSet.from_msg(m).sift_connected for t, m in list(places) if t > after]
    try:
        place.wait_ready()
        sift.wait_ready()
        place.wait_for(CONNECTED)
        pub = probe.publisher(type(image_msg(images[0], 1)), '/dead/image')
        count = [0]

        def camera(seconds: float, until=None) -> None:
            """Frames at 5 fps for `seconds` (or until `until()`), stamped 0.2 s apart."""
            end = time.monotonic() + seconds
            while time.monotonic() < end and not (until and until()):
                msg = image_msg(images[count[0] % len(images)], 0)
                total = 1_000_000_000 * 100 + 200_000_000 * count[0]
                msg.header.stamp.sec, msg.header.stamp.nanosec = total // 1_000_000_000, total % 1_000_000_000
                pub.publish(msg)
                count[0] += 1
                time.sleep(0.2)

        def decisions(after: float) -> list:
            return [PlaceDecision.from_msg(m) for t, m in list(seen) if t > after]
        camera(3.0)
        assert any('sift' in d.cues for d in decisions(0.0)), 'SIFT answered before the kill'
        sift.stop(signal.SIGKILL)
        killed = time.monotonic()
        camera(6.0)
        absent_from = next(t for t, m in seen if t > killed and 'sift: absent' in PlaceDecision.from_msg(m).flags)
        late = decisions(absent_from)
        confident = [d.latency_ms for d in late if d.confident]
        unsure = [d for d in late if not d.confident]
        assert confident and unsure
        assert max(confident) < 300 and float(np.median(confident)) < 100, confident   # none waited for a timeout
        assert all(d.cues == ['crfh'] and d.flags[0] in ('sift: absent', 'sift: no SIFT node') for d in unsure)
        assert 'the SIFT node counts as absent' in place.output
        assert connected(killed)[:1] == [False], connected(0.0)       # republished when it counts absent
        restarted = NodeProcess('sift_node', common, '/dead')
        restarted.wait_ready()
        back = time.monotonic()
        camera(20.0, until=lambda: any('sift' in d.cues for d in decisions(back)))
        assert any('sift' in d.cues for d in decisions(back)), 'the restarted SIFT node is used again'
        assert connected(killed)[-1] is True, connected(killed)
    finally:
        for node in (restarted, sift, place):
            if node is not None:
                node.stop()
