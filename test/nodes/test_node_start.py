"""A place node started while its camera already runs at 15 fps (a robot's launch): it says at once what it loads,
decides the frames in order (its camera subscription made last), and a pause of the camera afterwards is a pause,
not frames missed. In process: the order of the start-up lines when numba has to compile, and the subscription
made last."""
from __future__ import annotations

import re
import threading
import time

import pytest
from conftest import NodeProcess, RecordingLogger, diag_values, image_msg, wait_until
from rclpy.parameter import Parameter

FPS = 15.0
PAUSE = 2.0          # s without frames: 30 periods


@pytest.fixture(scope='module')
def camera_run(probe, live_model, live_frames):
    """Frames at 15 fps from before the node starts until 3 s after it is ready (longer, until ten decisions were
    heard, on a loaded machine); 2 s of nothing; 20 more frames.
    Returns the node's log, its decisions and its diagnostics after the start and after the pause."""
    from std_msgs.msg import String

    from place_recognition.wire.decisions import PlaceDecision
    images = list(live_frames.iter_images())
    ns = '/running_camera'
    pub = probe.publisher(type(image_msg(images[0], 1)), f'{ns}/image', wait=False)
    seen = probe.record(String, f'{ns}/place_node/decision')
    stamp, sent, stop = [1000.0], [], threading.Event()

    def camera(frames: int | None = None) -> None:
        start, k = time.monotonic(), 0
        while not stop.is_set() and (frames is None or k < frames):
            msg = image_msg(images[len(sent) % len(images)], 0)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(round(stamp[0] * 1e9), 1_000_000_000)
            pub.publish(msg)
            sent.append(time.monotonic())
            stamp[0] += 1 / FPS
            k += 1
            time.sleep(max(0.0, start + k / FPS - time.monotonic()))
    running = threading.Thread(target=camera, daemon=True)
    running.start()
    node = NodeProcess('place_node', {'model': str(live_model[1]), 'tau': -1e9, 'temporal_gate': 0.0}, ns)
    try:
        node.wait_ready()
        time.sleep(3.0)
        # the camera runs on until ten decisions were heard: with the other worker's tests on both cores the
        # test's subscription can match the node's publisher seconds late, and the camera thread sends at half its rate
        wait_until(lambda: len(seen) >= 10, timeout=30.0, what='ten decisions under the running camera')
        stop.set()
        running.join(5)
        wait_until(lambda: time.monotonic() - seen[-1][0] > 1.0, what='the last decisions')
        started = diag_values(probe.diagnostic(f'{ns[1:]}/place_node: place recognition', newer_than=time.monotonic()))
        first = [PlaceDecision.from_msg(m).frame for _, m in seen]
        time.sleep(PAUSE - 1.0)
        stamp[0] += PAUSE
        stop.clear()
        camera(20)
        wait_until(lambda: len(seen) >= len(first) + 20, what='the decisions after the pause')
        paused = diag_values(probe.diagnostic(f'{ns[1:]}/place_node: place recognition', newer_than=time.monotonic()))
    finally:
        stop.set()
        node.stop()
    return {'log': node.lines, 'first': first, 'started': started, 'paused': paused}


def test_a_node_started_under_a_running_camera_decides_its_frames_in_order(camera_run):
    """Started while its camera runs: every frame that came in is decided in order or counted as dropped (a frame
    may be dropped when other work takes the CPU for more than the queue's two frame periods)."""
    started, first = camera_run['started'], camera_run['first']
    came, dropped = int(started['frames in']), int(started['frames dropped'])
    # the node's own account: every frame that came in was decided or dropped
    assert came == int(started['decisions']) + dropped, started
    # the decisions this test heard are in order and none twice; a frame missing between two of them was dropped
    # (the first few decisions may be lost to the test itself: its subscription matches the node's publisher in
    # the background, under load after the node's first frames)
    assert first == sorted(set(first)), first
    assert len(set(range(first[0], first[-1] + 1)) - set(first)) <= dropped, (first, started)
    # 3 s of a 15 fps camera; with other tests on both cores the camera thread itself sent 22 in one run
    assert len(first) >= 10 and first[-1] < came, (first[:12], started)
    lines = camera_run['log']
    assert 'loading model' in lines[0] and any('listening on' in line for line in lines)


def test_the_camera_subscription_is_made_last_after_the_warm_up_and_the_first_lines(probe, live_model, monkeypatch):
    """The camera subscription used to exist half a second before the node spun (its first log line looked up every
    module's source): the camera's frames piled up in the subscription's queue and came in one burst, and
    queue_size 2 dropped frames 1 and 2. Now the subscription is the last thing made, after the model's load,
    the warm-up and every start-up line but the one that says it listens."""
    from place_recognition.nodes import place_node
    log, order = RecordingLogger(), []
    monkeypatch.setattr(place_node.PlaceNode, 'get_logger', lambda self: log)
    real_warm, real_subscribe = place_node.warm_up, place_node.subscribe_images
    monkeypatch.setattr(place_node, 'warm_up', lambda *a: (order.append('warm_up'), real_warm(*a))[1])
    monkeypatch.setattr(place_node, 'subscribe_images',
                        lambda *a: (order.append(('subscribe', len(log.lines))), real_subscribe(*a))[1])
    node = place_node.PlaceNode(namespace='/subscribed_last', parameter_overrides=[
        Parameter('model', value=str(live_model[1])), Parameter('tau', value=-1e9)])
    try:
        assert order[0] == 'warm_up' and order[1][0] == 'subscribe' and len(order) == 2, order
        after = [text for _, text, _ in log.lines[order[1][1]:]]
        assert len(after) == 1 and 'listening on' in after[0], after
    finally:
        node.close()
        node.destroy_node()


def test_a_pause_of_the_camera_is_reported_as_a_pause_with_real_sequence_numbers(camera_run):
    """2 s without frames between two runs of a 15 fps camera: one pause, not frames missed (the node used to count
    29 frames missing and warn)."""
    started, paused = camera_run['started'], camera_run['paused']
    # a pause counted as frames missed is 29 of them at once. What the node missed before the pause is its own
    # account of frames lost under load (a fresh-clone run lost 39 of the first run's frames at once, the node
    # starved while the other worker's tests took both cores): only what it counts across the pause is the pause's.
    # The subscription's queue of two may also lose a frame or two of the second run, which lengthens the pause by
    # a period.
    missed = int(paused['frames missed']) - int(started['frames missed'])
    assert missed < PAUSE * FPS / 4 and paused['stream pauses'] == '1', (started, paused)
    longest = float(paused['longest stream pause s'])
    assert PAUSE + 1 / FPS - 0.01 <= longest <= PAUSE + (1 + missed) / FPS + 0.01, paused
    found = (re.search(r'(\d+) frames sent but never', line) for line in camera_run['log'])
    never = [int(m.group(1)) for m in found if m]               # the warning is throttled: at most all missed
    assert sum(never) <= int(paused['frames missed']), (never, paused)
    assert any('after a pause of' in line for line in camera_run['log'])


def test_the_start_says_what_it_loads_at_once_and_that_numba_compiles(probe, live_model, monkeypatch):
    """A first start after an install was silent for 13-33 s while numba compiled: the node says which model it
    loads before anything slow, and that it compiles the moment numba starts, and then how long it took."""
    from numba import njit

    from place_recognition.nodes import place_node
    log = RecordingLogger()
    monkeypatch.setattr(place_node.PlaceNode, 'get_logger', lambda self: log)
    never_cached = njit(cache=False)(lambda x: x + 1)              # a loop numba must compile
    real = place_node.warm_up
    monkeypatch.setattr(place_node, 'warm_up', lambda model, cues: (never_cached(1), real(model, cues)))
    node = place_node.PlaceNode(namespace='/start_lines', parameter_overrides=[
        Parameter('model', value=str(live_model[1])), Parameter('tau', value=-1e9)])
    try:
        texts = [text for _, text, _ in log.lines]
        assert texts[0] == f'loading model {live_model[1]}'
        assert texts[1].startswith('compiling the numba loops for this CPU (<lambda> first)')
        assert texts[2].startswith(f'model {live_model[0].identity} loaded in ')
        assert '1 numba loops compiled' in texts[2]
        assert 'listening on' in texts[-1]
    finally:
        node.close()
        node.destroy_node()
