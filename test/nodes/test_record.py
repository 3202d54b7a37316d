"""`record`: live topics into a bag read back by the package's readers; the replay's label checks before playing."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import image_msg, wait_until  # test/nodes/conftest.py helpers
from rosbags.rosbag2 import Writer

from place_recognition.cli import main
from place_recognition.data.bags import load_bag, typestore
from place_recognition.nodes.record import RecordError, record
from place_recognition.nodes.replay import read_bag_frames

EPOCH_SEC = 1_712_000_000


def frame(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    return rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)


def stamped(i: int):
    msg = image_msg(frame(i), EPOCH_SEC + i // 2)
    msg.header.stamp.nanosec = 500_000_000 * (i % 2) + i       # distinct, not on whole seconds
    return msg


def stamp_ns(i: int) -> int:
    msg = stamped(i)
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def string(text: str):
    from std_msgs.msg import String
    return String(data=text)


def one_error(capsys, argv, code: int = 2) -> str:
    capsys.readouterr()
    assert main([str(a) for a in argv]) == code
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('place-recognition: error: ') and 'Traceback' not in err, err
    return err


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_recorded_frames_and_labels_read_back_equal(probe, tmp_path, storage):
    """N frames and a label topic published with rclpy, recorded with --frames N: the bag holds exactly those
    frames (pixels and header stamps) and the labels, for the data set reader and the replay reader alike."""
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    ns = f'/rec_{storage}'
    images = probe.publisher(Image, f'{ns}/image', wait=False)
    labels = probe.publisher(String, f'{ns}/label', wait=False)
    out, n = tmp_path / 'bag', 6
    started = threading.Event()
    holder: dict = {}

    def run():
        try:
            holder['done'] = record([f'{ns}/image', f'{ns}/label'], str(out), storage=storage, frames=n, wait=20,
                                    on_start=lambda types: (holder.update(types=types), started.set()))
        except BaseException as e:  # noqa: BLE001 - reported by the test
            holder['error'] = e
            started.set()
    thread = threading.Thread(target=run)
    thread.start()
    try:
        assert started.wait(30) and 'error' not in holder, holder
        wait_until(lambda: images.get_subscription_count() and labels.get_subscription_count(), what='subscribed')
        time.sleep(0.5)                                      # the recorder's reliable readers match our writers
        labels.publish(string('hall'))
        time.sleep(0.3)
        for i in range(n + 2):                               # two more than --frames: not recorded
            if i == 3:
                labels.publish(string('lab'))
                time.sleep(0.3)
            images.publish(stamped(i))
            time.sleep(0.1)
    finally:
        thread.join(30)
    assert not thread.is_alive() and 'error' not in holder, holder
    done = holder['done']
    assert holder['types'] == {f'{ns}/image': 'sensor_msgs/msg/Image', f'{ns}/label': 'std_msgs/msg/String'}
    assert done.frames == n and done.counts == {f'{ns}/image': n, f'{ns}/label': 2}
    assert done.stopped_by == 'the --frames limit'

    ds = load_bag(str(out))
    assert ds.labels == ['hall'] * 3 + ['lab'] * 3
    assert ds.names == [f'{ns}/image@{stamp_ns(i)}' for i in range(n)]           # exact header stamps, ns
    for i in range(n):
        np.testing.assert_array_equal(ds.image(i), frame(i))
    raw = read_bag_frames(str(out))
    assert raw.stamps_ns == [stamp_ns(i) for i in range(n)] and raw.labels == ds.labels and raw.notes == []
    assert raw.frame_ids == ['camera'] * n
    np.testing.assert_array_equal(raw.decode(n - 1), frame(n - 1))


def test_ctrl_c_closes_a_valid_bag(probe, tmp_path):
    """`place-recognition record` in its own process, stopped by SIGINT: exit 0 and a readable bag."""
    import cv2
    from sensor_msgs.msg import CompressedImage
    images = probe.publisher(CompressedImage, '/rec_sigint/image/compressed', wait=False)
    out = tmp_path / 'bag'
    proc = subprocess.Popen([sys.executable, '-m', 'place_recognition.cli', 'record', '/rec_sigint/image/compressed',
                             '--out', str(out), '--storage', 'mcap'], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED='1'))
    try:
        assert 'recording /rec_sigint/image/compressed (sensor_msgs/msg/CompressedImage)' in proc.stdout.readline()
        wait_until(lambda: images.get_subscription_count() > 0, what='subscribed')
        time.sleep(0.5)
        sent = []
        for i in range(4):
            msg = CompressedImage(format='png', data=cv2.imencode('.png', frame(i))[1].tobytes())
            msg.header.stamp.sec, msg.header.stamp.nanosec = EPOCH_SEC, 1000 + i
            images.publish(msg)
            sent.append(EPOCH_SEC * 1_000_000_000 + 1000 + i)
            time.sleep(0.05)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert 'wrote 4 messages (/rec_sigint/image/compressed 4)' in stdout and 'stopped by' in stdout, stdout
    assert 'Traceback' not in stderr, stderr
    frames = read_bag_frames(str(out))
    assert frames.stamps_ns == sent and frames.notes and '--labels' in frames.notes[0]
    np.testing.assert_array_equal(frames.decode(2), frame(2))


def test_record_refuses_an_existing_output_and_a_missing_publisher(probe, tmp_path, capsys):
    existing = tmp_path / 'bag'
    existing.mkdir()
    (existing / 'keep.txt').write_text('mine')
    assert f'{existing} exists; remove it or choose another path' in one_error(
        capsys, ['record', '/camera/image_raw', '--out', existing])
    assert (existing / 'keep.txt').read_text() == 'mine' and sorted(os.listdir(existing)) == ['keep.txt']
    out = tmp_path / 'new'
    assert 'no publisher on /rec_nobody/image within 0.5 s' in one_error(
        capsys, ['record', '/rec_nobody/image', '--out', out, '--wait', '0.5'])
    assert not out.exists()
    assert '--duration must be a number of seconds > 0' in one_error(
        capsys, ['record', '/x', '--out', out, '--duration', '0'])
    with pytest.raises(RecordError, match='a topic is given twice'):
        record(['/x', '/x'], str(out))


def test_record_stops_after_its_duration_with_a_string_topic_only(probe, tmp_path):
    from std_msgs.msg import String
    labels = probe.publisher(String, '/rec_duration/label', wait=False)
    out = tmp_path / 'bag'
    with pytest.raises(RecordError, match='--frames counts image messages'):
        record(['/rec_duration/label'], str(out), frames=3, wait=10)
    assert not out.exists()
    t0 = time.monotonic()
    done = record(['/rec_duration/label'], str(out), duration=1.0, wait=10,
                  on_start=lambda types: threading.Timer(0.5, lambda: labels.publish(string('hall'))).start())
    assert 1.0 <= time.monotonic() - t0 < 10 and done.stopped_by == 'the --duration limit'
    assert done.counts == {'/rec_duration/label': 1}
    from rosbags.rosbag2 import Reader
    with Reader(out) as reader:
        assert [str(typestore().deserialize_cdr(raw, c.msgtype).data) for c, _, raw in reader.messages()] == ['hall']


# ----------------------------------------------------------------------------- replay: labels checked before playing
def epoch_bag(path: Path, with_labels: bool = True) -> Path:
    """10 raw frames at 2 fps stamped on the wall clock (and a label topic, if asked)."""
    from place_recognition.data.bags import encode_frame
    store = typestore()
    types = store.types
    with Writer(path, version=8) as writer:
        cam = writer.add_connection('/cam', 'sensor_msgs/msg/Image', typestore=store)
        if with_labels:
            lab = writer.add_connection('/label', 'std_msgs/msg/String', typestore=store)
            writer.write(lab, EPOCH_SEC * 10**9, store.serialize_cdr(types['std_msgs/msg/String'](data='hall'),
                                                                     'std_msgs/msg/String'))
        for i in range(10):
            t = EPOCH_SEC * 10**9 + i * 500_000_000
            header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=t // 10**9,
                                                                                               nanosec=t % 10**9),
                                                  frame_id='camera')
            msg = encode_frame(types, header, frame(i), False)
            writer.write(cam, t + 1000, store.serialize_cdr(msg, 'sensor_msgs/msg/Image'))
    return path


def test_replay_refuses_a_csv_that_labels_no_frame_before_playing(tmp_path, capsys):
    bag = epoch_bag(tmp_path / 'bag')
    csv = tmp_path / 'labels.csv'
    csv.write_text('0,2,hall\n2,5,lab\n')
    t0 = time.monotonic()
    err = one_error(capsys, ['replay', bag, '--labels', csv, '--no-offline', '--publish-topic', '/rec_nobody/image'])
    assert time.monotonic() - t0 < 10           # before waiting for any node, nothing played
    assert ('the CSV spans 0.000..5.000 s, the frames are stamped 1712000000.000..1712000004.500 s; if the CSV '
            "counts from the bag's first frame, pass --labels-relative") in err
    frames = read_bag_frames(str(bag), labels_csv=str(csv), labels_relative=True)
    assert frames.labels == ['hall'] * 4 + ['lab'] * 6
    csv.write_text('0,3,hall\n2,5,lab\n')
    assert f'{csv}:2 [2, 5) lab overlaps {csv}:1 [0, 3) hall' in one_error(
        capsys, ['replay', bag, '--labels', csv, '--labels-relative', '--no-offline'])


def test_replay_of_a_bag_without_labels_warns_with_the_option(tmp_path, capsys):
    bag = epoch_bag(tmp_path / 'bag', with_labels=False)
    capsys.readouterr()
    assert main(['replay', str(bag), '--no-offline', '--wait', '0', '--quiet',
                 '--publish-topic', '/rec_nobody/image']) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == (f'place-recognition: warning: {bag}: no label topic (std_msgs/msg/String), so the decisions '
                      'are not rated; give the labels as a CSV of start_sec,end_sec,label rows with --labels')
    assert err[1].startswith('place-recognition: error: no node subscribes to /rec_nobody/image'), err
