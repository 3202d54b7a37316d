"""Both nodes as separate processes on loopback DDS: replays, faults, run-time parameters, bad frames, shutdown."""
from __future__ import annotations

import math
import os
import signal
import threading
import time

import cv2
import numpy as np
import pytest
from conftest import CONNECTED, NodeProcess, diag_values, image_msg, wait_until  # test/nodes/conftest.py helpers

from place_recognition.evaluation.live_rating import asked_sift, evaluate_live, live_tau
from place_recognition.nodes.common import SPIN_THREAD
from place_recognition.nodes.replay import offline_decisions, read_bag_frames, replay
from place_recognition.runtime.cascade import Cascade
from place_recognition.wire.decisions import PlaceDecision, PlaceSet, Stamp

pytestmark = pytest.mark.usefixtures('graph')


def run_replay(bag, ns='', rate=0.0, publish='image', **kw):
    frames = read_bag_frames(str(bag))
    prefix = f'{ns}/' if ns else ''
    recording = replay(frames, rate=rate, image_topic=f'{prefix}{publish}',
                       decision_topic=f'{prefix}place_node/decision', **kw)
    return frames, recording


def crfh_confidence(model, frames):
    runner = Cascade(model, 'moaa', np.inf)
    return {k: runner.run(frames.decode(i), stop_after=1).confidence for i, k in enumerate(frames.stamps_ns)}


def test_replay_every_frame_decided_in_order_sift_exactly_when_unsure_and_equal_to_offline(
        live_model, live_bags, tau_split):
    model = live_model[0]
    frames, rec = run_replay(live_bags[0])
    assert rec.places is not None and rec.places.model == model.identity and rec.places.places == model.places
    # a decision for every frame, stamps and frame ids preserved
    assert set(rec.decisions) == set(frames.stamps_ns) and rec.duplicates == 0 and rec.foreign == 0
    for i, key in enumerate(frames.stamps_ns):
        doc = rec.decisions[key].doc
        assert doc.stamp.nanoseconds == key and doc.frame_id == frames.frame_ids[i] == 'camera'
        assert doc.kind == 'decision' and doc.model == model.identity
        assert rec.hypotheses[key].doc.cues == ['crfh']
    # SIFT asked for exactly the frames whose CRFH confidence is below tau
    conf = crfh_confidence(model, frames)
    asked = {k for k, r in rec.decisions.items() if asked_sift(r.doc)}
    assert asked == {k for k, c in conf.items() if c < tau_split}
    assert 0 < len(asked) < len(frames)
    assert all('sift' in rec.decisions[k].doc.cues and not rec.decisions[k].doc.flags for k in asked)
    offline = offline_decisions(model, frames, 'moaa', {k: live_tau(r.doc) for k, r in rec.decisions.items()})
    result = evaluate_live(frames, rec, model.places, offline)
    assert result['live_equals_offline'] is True, result['offline_mismatch_examples']
    assert result['decisions_in_frame_order'] and result['dropped'] == 0 and result['decided'] == len(frames)
    assert result['sift_fraction'] == pytest.approx(len(asked) / len(frames))


def test_replay_command_writes_json_and_report_and_refuses_another_model(probe, live_model, live_bags, tmp_path,
                                                                          capsys):
    import json

    from place_recognition.cli import main
    out = tmp_path / 'replay.json'
    code = main(['replay', str(live_bags[0]), '--model', str(live_model[1]), '--rate', '0', '--json', str(out),
                 '--report', str(tmp_path / 'report'), '--quiet'])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    doc = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f'non-strict JSON {c}'))
    assert doc['frames'] == doc['decided'] == 12 and doc['dropped'] == 0 and doc['live_equals_offline'] is True
    assert 0 < doc['sift_fraction'] < 1 and 0 <= doc['avg_class_rate'] <= 1
    assert doc['latency_ms']['p50'] <= doc['latency_ms']['p95']
    assert 'live decisions equal the offline cascade: yes' in printed.out
    assert (tmp_path / 'report' / 'report.md').is_file() and (tmp_path / 'report' / 'timeline.png').is_file()
    code = main(['replay', str(live_bags[0]), '--model', str(live_model[2]), '--rate', '0', '--quiet'])
    assert code == 2 and 'pass the same model' in capsys.readouterr().err
    spinning = {t for t in threading.enumerate() if t.name == SPIN_THREAD}
    code = main(['replay', str(live_bags[0]), '--publish-topic', '/nobody/image', '--decision-topic',
                 '/nobody/place_node/decision', '--wait', '1', '--no-offline', '--quiet'])
    assert code == 2 and 'no node subscribes to /nobody/image' in capsys.readouterr().err
    code = main(['replay', str(live_bags[1]), '--publish-topic', '/nobody/image/compressed', '--decision-topic',
                 '/nobody/place_node/decision', '--wait', '0', '--no-offline', '--quiet'])
    assert code == 2 and ('no node subscribes to /nobody/image/compressed with sensor_msgs/CompressedImage (is '
                          'place_node running, in this ROS_DOMAIN_ID, with compressed:=true?)'
                          ) in capsys.readouterr().err
    # a failed replay leaves no executor spinning behind it (one busy-waited and starved the test process)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and {t for t in threading.enumerate() if t.name == SPIN_THREAD} - spinning:
        time.sleep(0.05)
    assert not {t for t in threading.enumerate() if t.name == SPIN_THREAD} - spinning


def navigation_example() -> str:
    """The RoomListener snippet of docs/ros2.md, as written."""
    import re
    from pathlib import Path
    page = (Path(__file__).resolve().parents[2] / 'docs' / 'ros2.md').read_text()
    return next(block for block in re.findall(r'```python\n(.*?)```', page, re.S) if 'RoomListener' in block)


def twice_as_large_bag(live_frames, path):
    """The test frames at twice the model's frame size, as a bag (a camera larger than the training one)."""
    from place_recognition.data.bags import export_bag
    from place_recognition.data.dataset import Dataset
    big = Dataset(names=list(live_frames.names), labels=list(live_frames.labels), root='synthetic',
                  _frames=[cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
                           for img in live_frames.iter_images()])
    export_bag(big, str(path), fps=5.0, t0=100.0)
    return path


def test_the_docs_navigation_example_decodes_live_decisions_of_a_larger_camera(probe, live_frames, tmp_path,
                                                                                monkeypatch):
    """Every decision of a camera larger than the training frames carries the `resized` note; the snippet
    acts on exactly the decisions whose filtered answer is reliable, and where a decision carries no filtered
    answer (a producer without the filter), on the frame's own reliable flag without flags."""
    from place_recognition.wire.decisions import PlaceDecision
    namespace: dict = {'__name__': 'room_listener'}
    exec(navigation_example(), namespace)                   # as a user would paste it (main() not run)
    listener = namespace['RoomListener']()
    said = []
    monkeypatch.setattr(listener, 'get_logger', lambda: type('L', (), {'info': lambda self, m: said.append(m)})())
    _, rec = run_replay(twice_as_large_bag(live_frames, tmp_path / 'big_bag'))
    docs = [r.doc for r in rec.decisions.values()]
    assert docs and all(d.notes and d.notes[0].startswith('resized 192x192 to 96x96') for d in docs)
    assert all(d.filtered is not None for d in docs)           # the node filters: the filtered flag is the one

    def variant(d, filtered, **fields):                        # the same decision with another filtered answer
        doc = d.to_dict()
        doc.pop('filtered', None) if filtered is None else doc.update(filtered=filtered)
        return PlaceDecision.from_dict({**doc, **fields})

    # these frames change place every frame, so the filter never vouches for one, and this small model's
    # held-out decisions are too few for a per-frame reliable: the live decisions, then each with a reliable
    # filtered answer of its place, then each without a filtered answer as it is and flagged reliable
    fed = docs + [variant(d, {**d.filtered, 'label': d.label, 'unknown': False, 'reliable': True}) for d in docs] \
        + [variant(d, None) for d in docs] + [variant(d, None, reliable=True) for d in docs]
    for d in fed:
        listener.on_decision(d.to_msg())
    acted = [d for d in fed if d.filtered_reliable or (d.filtered_reliable is None and d.reliable and not d.flags)]
    assert len(said) == len(acted)
    assert sum('(filtered)' in s for s in said) == sum(bool(d.filtered_reliable) for d in fed) == len(docs)
    own = [d for d in fed if d.filtered is None and d.reliable and not d.flags]
    assert sum('(C=' in s for s in said) == len(own) > 0      # the frame's own flag only where none is filtered
    assert all(s.startswith('in ') for s in said)
    listener.destroy_node()


def test_the_docs_navigation_example_runs_as_a_script_and_stops_cleanly_on_ctrl_c(probe, tmp_path):
    """The snippet as a script: it logs a reliable decision without flags (notes do not count), not a
    flagged one, and a reliable filtered answer whatever the frame's own flag; SIGINT ends it with exit code 0
    and no traceback."""
    import subprocess
    import sys

    from std_msgs.msg import String
    script = tmp_path / 'room_listener.py'
    script.write_text(navigation_example())
    pub = probe.publisher(String, '/place_node/decision', wait=False)
    before = pub.get_subscription_count()
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        wait_until(lambda: pub.get_subscription_count() > before, 30, "the listener's subscription")
        note = 'resized 640x480 to 320x240 (the model was trained on 320x240 frames)'
        base = {'kind': 'decision', 'stamp': Stamp(3, 0), 'frame_id': 'camera', 'label': 'kitchen',
                'confidence': 0.75, 'confident': True, 'ranking': [('kitchen', 0.0), ('office', 0.75)],
                'cues': ['crfh'], 'extra': {'reliable': True}}
        pub.publish(PlaceDecision(**base, flags=['sift: timeout'], notes=[note]).to_msg())
        pub.publish(PlaceDecision(**{**base, 'label': 'office'}, notes=[note]).to_msg())
        filtered = {'label': 'hall', 'posterior': 0.9995, 'unknown': False, 'reliable': True}
        pub.publish(PlaceDecision(**{**base, 'label': 'hall', 'stamp': Stamp(4, 0),
                                     'extra': {'reliable': False, 'filtered': filtered}}).to_msg())
        wait_until(lambda: any('in hall' in line for line in lines), 20, 'the listener logging the decisions')
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(15)
        reader.join(2)
        probe.node.destroy_publisher(pub)
    output = ''.join(lines)
    assert code == 0 and 'Traceback' not in output, output
    assert 'in kitchen' not in output and 'in office (C=0.75) at 3.00' in output, output
    assert 'in hall (filtered) at 4.00' in output, output


def test_tau_changes_at_run_time_and_invalid_values_are_refused(probe, live_bags, tau_split):
    from rcl_interfaces.msg import ParameterType  # noqa: F401
    ok = probe.set_parameter('/place_node', 'tau', 1e9)
    assert ok.successful
    frames, rec = run_replay(live_bags[0])
    assert all(asked_sift(r.doc) for r in rec.decisions.values()) and len(rec.decisions) == len(frames)
    assert rec.places.tau == pytest.approx(1e9)                      # ~/places follows tau
    ok = probe.set_parameter('/place_node', 'tau', -1e9)
    assert ok.successful
    frames, rec = run_replay(live_bags[0])
    assert not any(asked_sift(r.doc) for r in rec.decisions.values()) and len(rec.decisions) == len(frames)
    refused = probe.set_parameter('/place_node', 'tau', math.nan)
    assert not refused.successful and 'tau must be a number' in refused.reason
    wrong_type = probe.set_parameter('/place_node', 'tau', 'high')
    assert not wrong_type.successful
    short = probe.set_parameter('/place_node', 'sift_timeout', 0.0)
    assert not short.successful
    assert probe.set_parameter('/place_node', 'tau', tau_split).successful


def test_latched_places_and_current_place_reach_late_subscribers(probe, live_model, live_frames):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    places = probe.record(String, '/place_node/places', latched)
    place = probe.record(String, '/place_node/place', latched)
    deadline = time.monotonic() + 3
    while not place and time.monotonic() < deadline:
        time.sleep(0.05)
    if not place:      # run alone: the node has decided nothing yet, so ~/place has nothing to latch
        probe.publisher(Image, '/image').publish(image_msg(next(iter(live_frames.iter_images())), 9000))
    deadline = time.monotonic() + 10
    while (not places or not place) and time.monotonic() < deadline:
        time.sleep(0.05)
    doc = PlaceSet.from_msg(places[-1][1])
    assert doc.places == live_model[0].places and doc.cues == ['crfh', 'sift'] and doc.method == 'moaa'
    assert place[-1][1].data in live_model[0].places + ['unknown']      # the filtered room (or unknown)


def test_diagnostics_follow_diagnostic_updater_conventions(probe):
    status = probe.diagnostic('place_node: place recognition')
    values = diag_values(status)
    for key in ('frames in', 'frames dropped', 'frames bad', 'decisions', 'fraction of frames that needed SIFT',
                'hypothesis latency p95 ms', 'decision latency p95 ms', 'SIFT timeouts', 'SIFT errors'):
        assert key in values, key
    assert status.hardware_id == 'camera'
    assert status.level in (b'\x00', b'\x01')
    assert int(values['decisions']) >= 12
    sift = probe.diagnostic('sift_node: SIFT cue')
    assert int(diag_values(sift)['replies']) >= 1


def test_place_node_says_when_it_reaches_the_sift_node_and_when_it_loses_it(graph, live_model, probe):
    """A line (and a diagnostics value) when the SIFT node becomes reachable and when it leaves; a place
    node without one never claims it (the demo waits for the first line before it sends frames)."""
    assert CONNECTED in graph['place'].output and CONNECTED not in graph['alone'].output
    values = diag_values(probe.diagnostic('place_node: place recognition'))
    assert values['SIFT node connected'] in ('yes', 'no')
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    places = probe.record(String, '/watch/place_node/places', latched)

    def latest_connected(expected, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if places and PlaceSet.from_msg(places[-1][1]).sift_connected is expected:
                return True
            time.sleep(0.05)
        return False

    common = {'model': str(live_model[1])}
    place = NodeProcess('place_node', common, '/watch')
    sift = NodeProcess('sift_node', common, '/watch')
    try:
        place.wait_ready()
        sift.wait_ready()
        place.wait_for(CONNECTED)
        assert latest_connected(True)            # ~/places says it too
        assert sift.stop() == 0                  # a clean exit removes its endpoints at once
        place.wait_for('SIFT node gone from /watch/sift_request')
        assert 'decided on CRFH alone (flagged)' in place.output
        assert latest_connected(False)
    finally:
        sift.stop()
        place.stop()


def test_replay_waits_for_the_place_node_to_reach_a_sift_node_that_starts_late(live_model, live_bags, tau_split):
    """A SIFT node started after the replay: the replay holds the frames until the place node reports it
    connected, so every frame that needs SIFT gets it (none decided CRFH-only with 'sift: no SIFT node')."""
    common = {'model': str(live_model[1]), 'method': 'moaa', 'tau': f'{tau_split:.12f}', 'sift_timeout': 3.0}
    place = NodeProcess('place_node', common, '/late')
    sift = None
    try:
        place.wait_ready()
        holder = {}
        thread = threading.Thread(target=lambda: holder.update(rec=run_replay(live_bags[0], ns='/late',
                                                                              wait_for_nodes=60)))
        thread.start()
        time.sleep(3.0)                            # the replay is waiting; no SIFT node yet
        assert 'rec' not in holder
        sift = NodeProcess('sift_node', {'model': str(live_model[1])}, '/late')
        thread.join(90)
        frames, rec = holder['rec']
        assert len(rec.decisions) == len(frames)
        asked = [r.doc for r in rec.decisions.values() if asked_sift(r.doc)]
        assert asked and all('sift' in d.cues and not d.flags for d in asked), \
            [(d.stamp.nanoseconds, d.cues, d.flags) for d in asked if d.flags or 'sift' not in d.cues]
    finally:
        if sift is not None:
            sift.stop()
        place.stop()


def test_sift_node_with_another_model_is_refused(probe, live_bags):
    frames, rec = run_replay(live_bags[0], ns='/mismatch')
    assert len(rec.decisions) == len(frames)
    asked = [r.doc for r in rec.decisions.values() if asked_sift(r.doc)]
    assert asked, 'some frames must ask for SIFT'
    for doc in asked:
        assert doc.cues == ['crfh'] and not doc.confident
        assert any(f.startswith('sift: model mismatch') for f in doc.flags), doc.flags
    status = probe.diagnostic('mismatch/place_node: place recognition', newer_than=time.monotonic())
    assert int(diag_values(status)['SIFT errors']) == len(asked)
    assert int(diag_values(probe.diagnostic('mismatch/sift_node: SIFT cue'))['model mismatches']) == len(asked)


def test_without_sift_node_decisions_are_flagged_at_once(probe, live_bags):
    frames, rec = run_replay(live_bags[0], ns='/alone')
    assert len(rec.decisions) == len(frames)
    asked = [r.doc for r in rec.decisions.values() if asked_sift(r.doc)]
    assert asked
    for doc in asked:
        assert doc.flags == ['sift: no SIFT node'] and not doc.confident and doc.cues == ['crfh']
        assert doc.latency_ms < 500                       # no waiting for a node that is not there
    status = probe.diagnostic('alone/place_node: place recognition', newer_than=time.monotonic())
    assert status.level == b'\x01' and 'SIFT node does not answer' in status.message


def test_debug_image_is_published_when_asked(probe, live_frames):
    from sensor_msgs.msg import Image
    got = probe.record(Image, '/alone/place_node/debug_image')
    pub = probe.publisher(Image, '/alone/image')
    pub.publish(image_msg(next(live_frames.iter_images()), 5000))
    deadline = time.monotonic() + 10
    while not got and time.monotonic() < deadline:
        time.sleep(0.05)
    assert got, 'no debug image'
    msg = got[-1][1]
    assert msg.encoding == 'bgr8' and msg.width == 320 and msg.header.stamp.sec == 5000


def test_sift_node_killed_mid_run_gives_flagged_decisions_within_the_timeout(probe, graph, live_bags):
    from std_msgs.msg import String
    frames = read_bag_frames(str(live_bags[0]))
    holder = {}
    seen = probe.record(String, '/killed/place_node/decision')

    def go():
        holder['rec'] = replay(frames, rate=0.5, image_topic='/killed/image',
                               decision_topic='/killed/place_node/decision')
    thread = threading.Thread(target=go)
    thread.start()
    deadline = time.monotonic() + 30        # kill it once it has answered (bag at 5 fps, rate 0.5: 2.5 fps)
    while time.monotonic() < deadline and not any('sift' in PlaceDecision.from_msg(m).cues for _, m in seen):
        time.sleep(0.02)
    graph['killed_sift'].stop(signal.SIGKILL)
    killed_at = time.monotonic()
    thread.join(60)
    rec = holder['rec']
    assert len(rec.decisions) == len(frames)
    late = [r for r in rec.decisions.values() if asked_sift(r.doc) and r.at > killed_at + 0.5]
    early = [r for r in rec.decisions.values() if asked_sift(r.doc) and 'sift' in r.doc.cues]
    assert early, 'SIFT answered before it was killed'
    assert late, 'frames needing SIFT after the kill'
    for r in late:
        assert r.doc.cues == ['crfh'] and not r.doc.confident
        assert r.doc.flags[0] in ('sift: timeout', 'sift: absent', 'sift: no SIFT node'), r.doc.flags
        assert r.doc.latency_ms < 400 + 300          # sift_timeout 0.4 s plus scheduling slack


def _bad_messages(frame):
    from sensor_msgs.msg import Image
    h, w = frame.shape[:2]
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)

    def raw(encoding, data, step, height=h, width=w, sec=0):
        msg = Image(height=height, width=width, encoding=encoding, is_bigendian=0, step=step, data=data)
        msg.header.stamp.sec = 7000 + sec
        return msg
    return {
        'unsupported encoding': raw('32FC1', np.zeros((h, w), np.float32).tobytes(), w * 4, sec=1),
        'unsupported encoding ': raw('bayer_rggb8', grey.tobytes(), w, sec=2),
        '16-bit image': raw('mono16', grey.astype(np.uint16).tobytes(), w * 2, sec=3),
        'size mismatch': raw('bgr8', frame.tobytes()[:-7], w * 3, sec=4),
        'empty image': raw('bgr8', b'', w * 3, sec=5),
        'unusable image': raw('bgr8', cv2.resize(frame, (20, 20)).tobytes(), 60, height=20, width=20, sec=6),
    }


def _black(frame):
    from sensor_msgs.msg import Image
    h, w = frame.shape[:2]
    msg = Image(height=h, width=w, encoding='bgr8', is_bigendian=0, step=w * 3, data=np.zeros_like(frame).tobytes())
    msg.header.stamp.sec = 7050
    return msg


def test_each_kind_of_bad_frame_is_counted_never_decided_and_the_node_goes_on(probe, graph, live_frames):
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import String
    frame = next(live_frames.iter_images())
    decisions = probe.record(String, '/bad/place_node/decision')
    pub = probe.publisher(Image, '/bad/image')
    bad = _bad_messages(frame)
    for msg in bad.values():             # one at a time: a burst would overflow the node's queue (drops)
        pub.publish(msg)
        time.sleep(0.15)
    pub.publish(_black(frame))           # decodable but uninformative (lens cap): decided unknown
    time.sleep(0.15)
    pub.publish(image_msg(frame, 7100))
    comp_decisions = probe.record(String, '/comp/place_node/decision')
    comp = probe.publisher(CompressedImage, '/comp/image/compressed')
    for i, (fmt, data) in enumerate([('jpeg', b'\xff\xd8 not really a jpeg'), ('jpeg', b''),
                                     ('16UC1; compressedDepth png', cv2.imencode('.png', frame)[1].tobytes())]):
        msg = CompressedImage(format=fmt, data=data)
        msg.header.stamp.sec = 7200 + i
        comp.publish(msg)
        time.sleep(0.15)
    good = CompressedImage(format='bgr8; jpeg compressed bgr8', data=cv2.imencode('.jpg', frame)[1].tobytes())
    good.header.stamp.sec = 7300
    comp.publish(good)
    deadline = time.monotonic() + 15
    while (not decisions or not comp_decisions) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.5)
    decided = [PlaceDecision.from_msg(m) for _, m in decisions]
    assert [d.stamp.sec for d in decided] == [7050, 7100]       # bad frames are never decided
    black = decided[0]
    assert black.label == 'unknown' and not black.confident and black.cues == ['crfh']       # no SIFT request
    assert black.extra['uninformative'] is True and black.extra['best_guess'] in ('alpha', 'beta', 'gamma')
    assert [PlaceDecision.from_msg(m).stamp.sec for _, m in comp_decisions] == [7300]
    values = diag_values(probe.diagnostic('bad/place_node: place recognition', newer_than=time.monotonic()))
    assert int(values['frames bad']) == len(bad) and int(values['frames uninformative']) == 1
    for kind in {k.strip() for k in bad}:
        expected = sum(1 for k in bad if k.strip() == kind)
        assert int(values[f'frames bad: {kind}']) == expected, (kind, values)
    comp_values = diag_values(probe.diagnostic('comp/place_node: place recognition', newer_than=time.monotonic()))
    assert int(comp_values['frames bad: undecodable']) == 1
    assert int(comp_values['frames bad: empty image']) == 1
    assert int(comp_values['frames bad: unsupported encoding']) == 1
    assert graph['bad'].proc.poll() is None and graph['comp_place'].proc.poll() is None
    assert 'Traceback' not in graph['bad'].output and 'not classified' in graph['bad'].output


def test_compressed_frames_stay_compressed_to_the_sift_node_and_equal_offline(live_model, live_bags):
    model = live_model[0]
    frames, rec = run_replay(live_bags[1], ns='/comp', publish='image/compressed')
    assert set(rec.decisions) == set(frames.stamps_ns)
    asked = [r.doc for r in rec.decisions.values() if asked_sift(r.doc)]
    assert asked and all('sift' in d.cues and not d.flags for d in asked)
    offline = offline_decisions(model, frames, 'moaa', {k: live_tau(r.doc) for k, r in rec.decisions.items()})
    assert evaluate_live(frames, rec, model.places, offline)['live_equals_offline'] is True


def test_two_robots_share_one_sift_node(live_model, live_bags, probe):
    model = live_model[0]
    results = {}

    def go(ns):
        results[ns] = run_replay(live_bags[0], ns=ns, rate=2.0)
    threads = [threading.Thread(target=go, args=(ns,)) for ns in ('/r1', '/r2')]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    for ns, (frames, rec) in results.items():
        assert set(rec.decisions) == set(frames.stamps_ns), ns
        offline = offline_decisions(model, frames, 'moaa', {k: live_tau(r.doc) for k, r in rec.decisions.items()})
        result = evaluate_live(frames, rec, model.places, offline)
        assert result['live_equals_offline'] is True, (ns, result['offline_mismatch_examples'])
        assert any('sift' in r.doc.cues for r in rec.decisions.values())
    sift = diag_values(probe.diagnostic('shared/sift_node: SIFT cue', newer_than=time.monotonic()))
    asked = sum(sum(asked_sift(r.doc) for r in rec.decisions.values()) for _, rec in results.values())
    assert int(sift['replies']) == asked


def test_sigint_stops_every_node_cleanly(graph):
    for name in ('alone', 'mismatch_place', 'mismatch_sift'):
        node = graph[name]
        assert node.stop(signal.SIGINT) == 0, node.output
        assert 'Traceback' not in node.output, node.output


def test_demo_replays_the_simulated_run_into_both_nodes(sim_run, tmp_path, capsys):
    """`demo` starts place_node and sift_node as processes and what it prints is what place_node decided."""
    from place_recognition.cli import main
    run, _ = sim_run
    model = tmp_path / 'model'
    assert main(['train', str(run / 'places.lst'), '--out', str(model), '--every', '1', '--folds', '2', '--quiet']) == 0
    out = tmp_path / 'demo'
    assert main(['demo', '--model', str(model), '--frames', '20', '--seed', '9', '--every', '5', '--no-report',
                 '--out', str(out), '--quiet']) == 0
    printed = capsys.readouterr().out
    assert 'replaying the run into the nodes' in printed
    assert 'nodes stopped (sift_node exit 0, place_node exit 0)' in printed
    assert sum(' true ' in line for line in printed.splitlines()) == 5
    log = (out / 'nodes' / 'place_node.log').read_text()
    assert 'listening on /place_recognition_demo_' in log and 'Traceback' not in log
    summary = __import__('json').loads((out / 'summary.json').read_text())
    assert summary['n_frames'] == 20 and summary['latency_ms']['median'] > 0


def test_the_temporal_gate_skips_sift_where_the_filter_backs_crfh_and_equals_offline(live_model, live_frames,
                                                                                       live_dir, probe):
    """Frames in runs of one place, every frame unsure: the gated node asks SIFT only for checks and
    decides as the offline cascade with the same gate does."""
    from place_recognition.data.bags import export_bag
    model = live_model[0]
    order = np.argsort(live_frames.labels, kind='stable')       # 4 alpha, 4 beta, 4 gamma
    bag = live_dir / 'runs_bag'
    if not bag.exists():
        export_bag(live_frames.subset(order), str(bag), fps=5.0, t0=200.0)
    frames, rec = run_replay(bag, ns='/gated')                  # rate 0: each decision before the next frame
    assert rec.places.temporal_gate == 0.5 and set(rec.decisions) == set(frames.stamps_ns)
    offline = offline_decisions(model, frames, 'moaa', {k: live_tau(r.doc) for k, r in rec.decisions.items()},
                                rec.places.temporal_gate)
    gated = [k for k, r in rec.decisions.items() if any(f.startswith('temporal gate') for f in r.doc.flags)]
    assert gated and len(gated) < len(frames)                   # some frames gated, the checks not
    assert sum(any(f.startswith('temporal gate') for f in d.flags) for d in offline.values()) == len(gated)
    result = evaluate_live(frames, rec, model.places, offline)
    assert result['live_equals_offline'] is True, result['offline_mismatch_examples']
    for k in gated:
        doc = rec.decisions[k].doc
        assert doc.cues == ['crfh'] and not asked_sift(doc) and not doc.confident
    asked = [k for k, r in rec.decisions.items() if asked_sift(r.doc)]
    assert len(asked) + len(gated) == len(frames)               # tau is huge: every other frame asked SIFT
    place = diag_values(probe.diagnostic('gated/place_node: place recognition', newer_than=time.monotonic()))
    assert int(place['SIFT skipped (temporal gate)']) == len(gated) and place['temporal_gate'] == '0.5'
    assert int(place['SIFT requests']) == len(asked)


def test_frames_twice_the_training_size_are_resized_by_both_nodes(live_model, live_frames, live_bags, tmp_path):
    """A camera at twice the model's frame size: both nodes resize to the training width (framesize.py),
    so every decision is the one of the training-sized frame, noted (not flagged), and equals the offline cascade."""
    model = live_model[0]
    frames, rec = run_replay(twice_as_large_bag(live_frames, tmp_path / 'big_bag'))
    _, plain = run_replay(live_bags[0])
    assert set(rec.decisions) == set(frames.stamps_ns) == set(plain.decisions)
    note = 'resized 192x192 to 96x96 (the model was trained on 96x96 frames)'
    for key, r in rec.decisions.items():
        doc, ref = r.doc, plain.decisions[key].doc
        assert doc.notes == [note] and ref.notes == [] and doc.flags == ref.flags, (doc.flags, doc.notes)
        assert (doc.label, doc.cues, doc.ranking) == (ref.label, ref.cues, ref.ranking)
    assert any('sift' in r.doc.cues for r in rec.decisions.values())
    offline = offline_decisions(model, frames, 'moaa', {k: live_tau(r.doc) for k, r in rec.decisions.items()})
    result = evaluate_live(frames, rec, model.places, offline)
    assert result['live_equals_offline'] is True, result['offline_mismatch_examples']
    assert result['notes'] == {note: len(frames.stamps_ns)} and note not in result['flags']
