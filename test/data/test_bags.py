"""rosbag2 data sets: export/load round trips, labels by topic and CSV, encodings, broken bags."""
import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from place_recognition.data.bags import export_bag, load_bag, typestore
from place_recognition.data.dataset import DatasetError
from place_recognition.data.load import load_dataset

STORAGES = ('sqlite3', 'mcap')
PLUGINS = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}
IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED = 'sensor_msgs/msg/CompressedImage'
STRING = 'std_msgs/msg/String'
SEC = 1_000_000_000


def smooth(seed: int, height: int = 24, width: int = 32) -> np.ndarray:
    """A smooth colour pattern (compresses well, so jpeg round trips stay close)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    channels = [127 + 120 * np.sin(x / width * rng.uniform(1, 4) + y / height * rng.uniform(1, 4) + phase)
                for phase in rng.uniform(0, 6, 3)]
    return np.clip(np.stack(channels, axis=2), 0, 255).astype(np.uint8)


@pytest.fixture
def image_set(tmp_path: Path):
    """3 places x 4 frames as a folder data set, with place 'b' visited twice in the sequence."""
    root = tmp_path / 'set'
    for p, place in enumerate('abc'):
        (root / place).mkdir(parents=True)
        for k in range(4):
            assert cv2.imwrite(str(root / place / f'{k}.png'), smooth(10 * p + k))
    ds = load_dataset(str(root))
    return ds.subset([0, 1, 4, 5, 8, 9, 10, 11, 6, 7, 2, 3])  # a a b b c c c c b b a a


def header(store, time_ns: int, frame_id: str = 'camera'):
    types = store.types
    return types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=time_ns // SEC, nanosec=time_ns % SEC), frame_id=frame_id)


def raw_image(store, encoding: str, rows: np.ndarray, width: int, stamp_ns: int = 0, bigendian: bool = False):
    """An Image message whose data are `rows` (height x step bytes, padding included)."""
    height, step = rows.shape
    return store.types[IMAGE](header=header(store, stamp_ns), height=height, width=width, encoding=encoding,
                              is_bigendian=int(bigendian), step=step, data=rows.reshape(-1).astype(np.uint8))


def label(store, text: str):
    return store.types[STRING](data=text)


def write_bag(path: Path, storage: str, messages: list) -> Path:
    """A bag from (topic, msgtype, receive_ns, message-or-raw-bytes) tuples, written in that order."""
    store = typestore()
    with Writer(path, version=8, storage_plugin=PLUGINS[storage]) as writer:
        connections = {}
        for topic, msgtype, time_ns, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = msg if isinstance(msg, bytes) else store.serialize_cdr(msg, msgtype)
            writer.write(connections[topic], time_ns, data)
    return path


def storage_file(bag: Path) -> Path:
    """The .db3 / .mcap file inside a bag folder."""
    (file,) = [p for p in bag.iterdir() if p.suffix in ('.db3', '.mcap')]
    return file


@pytest.mark.parametrize('storage', STORAGES)
def test_raw_round_trip_is_exact(tmp_path: Path, image_set, storage: str) -> None:
    bag = tmp_path / 'out'
    assert export_bag(image_set, str(bag), storage=storage, fps=4.0, t0=100.0) == len(image_set)
    for spec in (bag, storage_file(bag)):  # the bag folder and the bare storage file
        ds = load_dataset(str(spec))
        assert ds.labels == image_set.labels and ds.places == ['a', 'b', 'c']
        assert ds.stamps == pytest.approx([100.0 + i / 4.0 for i in range(len(image_set))])
        assert ds.names[1] == f'/camera/image_raw@{100 * SEC + SEC // 4}'
        assert ds.skipped == {} and ds.root == str(spec)
        for mine, theirs in zip(ds.iter_images(), image_set.iter_images()):
            np.testing.assert_array_equal(mine, theirs)


@pytest.mark.parametrize('storage', STORAGES)
def test_compressed_round_trip_is_close(tmp_path: Path, image_set, storage: str) -> None:
    bag = tmp_path / 'out'
    export_bag(image_set, str(bag), storage=storage, compressed=True, image_topic='/cam/compressed',
               label_topic='/room')
    ds = load_bag(str(bag))
    assert ds.labels == image_set.labels
    for mine, theirs in zip(ds.iter_images(), image_set.iter_images()):
        assert mine.shape == theirs.shape and mine.dtype == np.uint8
        assert np.abs(mine.astype(int) - theirs.astype(int)).mean() < 3


def test_export_message_layout(tmp_path: Path, image_set) -> None:
    bag = tmp_path / 'out'
    export_bag(image_set, str(bag), storage='mcap', fps=5.0)
    store = typestore()
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {'/camera/image_raw': IMAGE,
                                                                     '/place_label': STRING}
        messages = [(c.topic, t, store.deserialize_cdr(raw, c.msgtype)) for c, t, raw in reader.messages()]
    labels = [(t, m.data) for topic, t, m in messages if topic == '/place_label']
    images = [(t, m) for topic, t, m in messages if topic == '/camera/image_raw']
    # one label message per change, at the time of the frame where it changes: a a b b c c c c b b a a
    assert labels == [(SEC, 'a'), (SEC + 2 * SEC // 5, 'b'), (SEC + 4 * SEC // 5, 'c'), (SEC + 8 * SEC // 5, 'b'),
                      (SEC + 10 * SEC // 5, 'a')]
    assert len(images) == 12
    for i, (t, msg) in enumerate(images):           # from 1 s: a stamp of 0 would mean "not stamped" to a node
        assert t == SEC + i * SEC // 5 == msg.header.stamp.sec * SEC + msg.header.stamp.nanosec
        assert msg.header.frame_id == 'camera' and msg.encoding == 'bgr8' and msg.step == 32 * 3


def test_export_refuses_to_overwrite(tmp_path: Path, image_set) -> None:
    folder = tmp_path / 'existing'
    folder.mkdir()
    (folder / 'keep.txt').write_text('mine')
    file = tmp_path / 'existing.mcap'
    file.write_text('mine too')
    for target in (folder, file):
        with pytest.raises(DatasetError, match='exists; remove it or choose another path'):
            export_bag(image_set, str(target), storage='mcap')
    assert (folder / 'keep.txt').read_text() == 'mine' and file.read_text() == 'mine too'


def test_export_failure_leaves_nothing(tmp_path: Path, image_set) -> None:
    Path(image_set.path(3)).write_bytes(b'not a png')
    with pytest.raises(DatasetError, match='not a readable image'):
        export_bag(image_set, str(tmp_path / 'out'))
    assert not (tmp_path / 'out').exists()


def test_export_rejects_bad_options(tmp_path: Path, image_set) -> None:
    with pytest.raises(DatasetError, match='unknown bag storage'):
        export_bag(image_set, str(tmp_path / 'a'), storage='rosbag1')
    with pytest.raises(DatasetError, match='fps'):
        export_bag(image_set, str(tmp_path / 'b'), fps=0)
    for t0 in (0.0, -1.0, float('nan')):
        with pytest.raises(DatasetError, match='first stamp must be a positive'):
            export_bag(image_set, str(tmp_path / 'c'), t0=t0)


def padded(pixels: np.ndarray, pad: int = 3) -> np.ndarray:
    """Image bytes as rows of height x (row bytes + pad), the padding filled with junk."""
    height = pixels.shape[0]
    rows = pixels.reshape(height, -1)
    return np.concatenate([rows, np.full((height, pad), 0xAB, dtype=np.uint8)], axis=1)


@pytest.mark.parametrize('storage', STORAGES)
def test_all_encodings_decode(tmp_path: Path, storage: str) -> None:
    store = typestore()
    height, width = 5, 7
    bgr = np.random.default_rng(1).integers(0, 256, (height, width, 3), dtype=np.uint8)
    grey = bgr[:, :, 1]
    alpha = np.full((height, width, 1), 77, dtype=np.uint8)
    grey16 = grey.astype(np.uint16) * 256 + np.random.default_rng(2).integers(0, 256, grey.shape).astype(np.uint16)
    grey_bgr = np.repeat(grey[:, :, None], 3, axis=2)
    cases = [  # (label = encoding name, encoding, rows, big endian, expected BGR)
        ('bgr8', 'bgr8', padded(bgr), False, bgr),
        ('8UC3', '8UC3', padded(bgr), False, bgr),
        ('rgb8', 'rgb8', padded(bgr[:, :, ::-1]), False, bgr),
        ('bgra8', 'bgra8', padded(np.concatenate([bgr, alpha], axis=2)), False, bgr),
        ('rgba8', 'rgba8', padded(np.concatenate([bgr[:, :, ::-1], alpha], axis=2)), False, bgr),
        ('mono8', 'mono8', padded(grey), False, grey_bgr),
        ('8UC1', '8UC1', padded(grey, pad=0), False, grey_bgr),
        ('mono16 le', 'mono16', padded(grey16.astype('<u2').view(np.uint8)), False, grey_bgr),
        ('mono16 be', 'mono16', padded(grey16.astype('>u2').view(np.uint8), pad=2), True, grey_bgr),
    ]
    messages = []
    for i, (name, encoding, rows, bigendian, _) in enumerate(cases):
        t = (i + 1) * SEC
        messages.append(('/label', STRING, t, label(store, name)))
        messages.append(('/cam', IMAGE, t, raw_image(store, encoding, rows, width, bigendian=bigendian)))
    bag = write_bag(tmp_path / 'enc', storage, messages)
    ds = load_bag(str(bag))
    assert ds.labels == [name for name, *_ in cases]
    assert ds.stamps == [float(i + 1) for i in range(len(cases))]  # zero header stamps: receive time
    assert ds.skipped == {}
    for i, (name, *_, expected) in enumerate(cases):
        image = ds.image(i)
        assert image.shape == (height, width, 3) and image.dtype == np.uint8, name
        np.testing.assert_array_equal(image, expected, err_msg=name)


@pytest.mark.parametrize('storage', STORAGES)
def test_string_labels_and_counted_skips(tmp_path: Path, storage: str) -> None:
    store = typestore()
    ok = padded(np.zeros((4, 6, 3), dtype=np.uint8), pad=0)
    png = cv2.imencode('.png', smooth(3))[1].ravel()
    short = raw_image(store, 'bgr8', ok[:2], 6)
    short.height = 4  # claims 4 rows but carries 2
    messages = [
        ('/cam', IMAGE, 1 * SEC, raw_image(store, 'bgr8', ok, 6)),            # before any label
        ('/cam', IMAGE, 2 * SEC, raw_image(store, 'bgr8', ok, 6)),            # label at same time, later in file
        ('/label', STRING, 2 * SEC, label(store, 'hall')),
        ('/cam', IMAGE, 3 * SEC, raw_image(store, '32FC1', padded(np.zeros((4, 24), np.uint8), 0), 6)),
        ('/cam', IMAGE, 4 * SEC, short),                                       # too few bytes
        ('/cam', IMAGE, 5 * SEC, b'\x00\x01\x00\x00garbage'),                  # not CDR
        ('/label', STRING, 6 * SEC, label(store, 'lab')),
        ('/cam', IMAGE, 6 * SEC + 1, raw_image(store, 'bgr8', ok, 6)),
        ('/label', STRING, 7 * SEC, label(store, 'hall')),
        ('/cam', IMAGE, 8 * SEC, raw_image(store, 'bgr8', ok, 6)),
        ('/other_cam', COMPRESSED, 8 * SEC, store.types[COMPRESSED](header=header(store, 0), format='png',
                                                                     data=png)),
    ]
    bag = write_bag(tmp_path / 'bag', storage, messages)
    ds = load_bag(str(bag), image_topic='/cam')
    assert ds.labels == ['hall', 'lab', 'hall']
    assert ds.stamps == [2.0, 6.0 + 1e-9, 8.0]
    assert ds.skipped == {'no label': 1, 'unsupported encoding 32FC1': 1, 'undecodable frame': 2}
    assert ds.places == ['hall', 'lab']


@pytest.mark.parametrize('storage', STORAGES)
def test_csv_labels_use_header_stamps(tmp_path: Path, storage: str) -> None:
    store = typestore()
    ok = padded(np.full((4, 6, 3), 9, dtype=np.uint8), pad=0)
    header_times = [10.0, 10.5, 11.0, 11.5, 20.0]  # receive times are 100 s later
    messages = [('/cam', IMAGE, round((t + 100) * SEC), raw_image(store, 'bgr8', ok, 6, stamp_ns=round(t * SEC)))
                for t in header_times]
    messages.append(('/label', STRING, 0, label(store, 'ignored when a CSV is given')))
    bag = write_bag(tmp_path / 'bag', storage, messages)
    csv_file = tmp_path / 'labels.csv'
    csv_file.write_text('start_sec,end_sec,label\n10,11,kitchen\n\n# gap: 11.0 is in no interval\n11.2,12,office\n')
    ds = load_bag(str(bag), labels_csv=str(csv_file))
    assert ds.labels == ['kitchen', 'kitchen', 'office']
    assert ds.stamps == [10.0, 10.5, 11.5]
    assert ds.names == ['/cam@10000000000', '/cam@10500000000', '/cam@11500000000']
    assert ds.skipped == {'no label': 2}
    assert load_dataset(str(bag), labels_csv=str(csv_file)).labels == ds.labels


def test_csv_errors(tmp_path: Path, image_set) -> None:
    bag = tmp_path / 'bag'
    export_bag(image_set, str(bag))
    bad = tmp_path / 'bad.csv'
    for text, problem in [('0,1,a\n1,x,b\n', ':2: start and end must be numbers'),
                          ('0,1\n', ':1: expected start_sec,end_sec,label'),
                          ('2,1,a\n', ':1: need start < end'),
                          ('start,end,label\n', 'no label intervals')]:
        bad.write_text(text)
        with pytest.raises(DatasetError, match=re.escape(f'{bad}{problem}' if problem[0] == ':' else problem)):
            load_bag(str(bag), labels_csv=str(bad))
    with pytest.raises(DatasetError, match='labels CSV not found'):
        load_bag(str(bag), labels_csv=str(tmp_path / 'none.csv'))
    bad.write_text('100,200,a\n')
    with pytest.raises(DatasetError, match="no frame on /camera/image_raw falls in a label interval"):
        load_bag(str(bag), labels_csv=str(bad))
    bad.write_text('0,0.3,a\n0.5,0.7,b\n')                 # frames at 0, 0.2, ..., 2.2 s: 0.4 falls in a gap
    bag_only_gaps = tmp_path / 'gaps'
    export_bag(image_set.subset([2]), str(bag_only_gaps), t0=0.4)
    with pytest.raises(DatasetError, match=r"falls in a label interval: the CSV spans 0.000..0.700 s, the frames are "
                                           r"stamped 0.400..0.400 s \(bag [^;]*\)$"):    # ranges overlap: no hint
        load_bag(str(bag_only_gaps), labels_csv=str(bad))


def test_topic_selection_errors(tmp_path: Path) -> None:
    store = typestore()
    ok = padded(np.zeros((2, 2, 3), dtype=np.uint8), pad=0)
    png = cv2.imencode('.png', ok.reshape(2, 2, 3))[1].ravel()
    bag = write_bag(tmp_path / 'bag', 'mcap', [
        ('/left', IMAGE, SEC, raw_image(store, 'bgr8', ok, 2)),
        ('/right', COMPRESSED, SEC, store.types[COMPRESSED](header=header(store, 0), format='png', data=png)),
        ('/room', STRING, 0, label(store, 'a')),
        ('/floor', STRING, 0, label(store, 'b')),
    ])
    with pytest.raises(DatasetError, match=r'several image topics \(/left, /right\)'):
        load_bag(str(bag))
    with pytest.raises(DatasetError, match=r'several label \(String\) topics \(/floor, /room\)'):
        load_bag(str(bag), image_topic='/right')
    with pytest.raises(DatasetError, match=r'choose one with --label-topic or --labels$'):   # the CLI's flags
        load_bag(str(bag), image_topic='/right')
    with pytest.raises(DatasetError, match="topic '/front' is not in the bag; topics: /floor"):
        load_bag(str(bag), image_topic='/front', label_topic='/room')
    with pytest.raises(DatasetError, match="topic '/kitchen' is not in the bag; topics: .*/room"):
        load_bag(str(bag), image_topic='/left', label_topic='/kitchen')
    with pytest.raises(DatasetError, match="'/room' has type std_msgs/msg/String"):
        load_bag(str(bag), image_topic='/room')
    with pytest.raises(DatasetError, match='not both'):
        load_bag(str(bag), label_topic='/room', labels_csv='x.csv')
    ds = load_bag(str(bag), image_topic='/right', label_topic='/floor')
    assert ds.labels == ['b'] and ds.image(0).shape == (2, 2, 3)

    no_labels = write_bag(tmp_path / 'nolabels', 'sqlite3', [('/left', IMAGE, SEC, raw_image(store, 'bgr8', ok, 2))])
    with pytest.raises(DatasetError, match=r'no label \(String\) topic .*; give the labels as a CSV .* with --labels$'):
        load_bag(str(no_labels))


@pytest.mark.parametrize('storage', STORAGES)
def test_truncated_bag_is_a_dataset_error(tmp_path: Path, image_set, storage: str) -> None:
    bag = tmp_path / 'bag'
    export_bag(image_set, str(bag), storage=storage)
    file = storage_file(bag)
    data = file.read_bytes()
    file.write_bytes(data[:len(data) // 2])
    for spec in (bag, file):
        with pytest.raises(DatasetError, match=re.escape(f'{spec}: not a readable rosbag2 bag')) as err:
            load_dataset(str(spec))
        assert '\n' not in str(err.value)


@pytest.mark.parametrize('suffix', ['.mcap', '.db3'])
def test_random_bytes_are_a_dataset_error(tmp_path: Path, suffix: str) -> None:
    file = tmp_path / f'noise{suffix}'
    file.write_bytes(os.urandom(4096))
    with pytest.raises(DatasetError, match='not a readable rosbag2 bag'):
        load_dataset(str(file))


def test_broken_metadata_and_missing_storage(tmp_path: Path, image_set) -> None:
    bag = tmp_path / 'bag'
    export_bag(image_set, str(bag))
    storage_file(bag).unlink()
    with pytest.raises(DatasetError, match='not a readable rosbag2 bag'):
        load_dataset(str(bag))
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, mapping')
    with pytest.raises(DatasetError, match='not a readable rosbag2 bag'):
        load_dataset(str(bag))


def test_bag_folder_without_metadata(tmp_path: Path, image_set) -> None:
    bag = tmp_path / 'bag'
    export_bag(image_set, str(bag), storage='mcap')
    (bag / 'metadata.yaml').unlink()
    with pytest.raises(DatasetError, match='metadata.yaml is missing'):
        load_dataset(str(bag))
    assert len(load_dataset(str(storage_file(bag)))) == len(image_set)


def test_missing_bag() -> None:
    with pytest.raises(DatasetError, match='no such'):
        load_bag('/no/such/bag.mcap')


def test_overlapping_csv_intervals_with_different_labels_are_refused(tmp_path: Path, image_set) -> None:
    bag = tmp_path / 'bag'
    export_bag(image_set, str(bag))
    labels = tmp_path / 'labels.csv'
    labels.write_text('start,end,label\n0,0.5,a\n# comment\n0.5,1.2,b\n1.0,2.0,c\n')
    with pytest.raises(DatasetError, match=re.escape(f'{labels}:5 [1, 2) c overlaps {labels}:4 [0.5, 1.2) b with '
                                                     'another label: contradictory labels')):
        load_bag(str(bag), labels_csv=str(labels))
    # an interval inside a longer one, listed first: still both lines
    labels.write_text('0,10,a\n2,3,b\n')
    with pytest.raises(DatasetError, match=re.escape(f'{labels}:2 [2, 3) b overlaps {labels}:1 [0, 10) a')):
        load_bag(str(bag), labels_csv=str(labels))
    # touching intervals, and overlaps that agree, are fine
    labels.write_text('1,1.5,a\n1.3,2.0,a\n2.0,3.5,b\n')          # export-bag stamps from 1 s
    assert load_bag(str(bag), labels_csv=str(labels)).labels == ['a'] * 5 + ['b'] * 7


EPOCH = 1_712_000_000 * SEC     # header stamps of a bag recorded on a robot (wall clock)


@pytest.fixture
def epoch_bag(tmp_path: Path) -> Path:
    """10 frames at 2 fps stamped on the wall clock (receive time 50 ms later), no label topic."""
    store = typestore()
    ok = padded(np.zeros((4, 6, 3), dtype=np.uint8), pad=0)
    return write_bag(tmp_path / 'epoch', 'sqlite3', [
        ('/cam', IMAGE, EPOCH + i * SEC // 2 + 50_000_000,
         raw_image(store, 'bgr8', ok, 6, stamp_ns=EPOCH + i * SEC // 2))
        for i in range(10)])


def test_csv_counted_from_the_bag_start_is_explained_and_accepted_with_labels_relative(tmp_path: Path,
                                                                                     epoch_bag: Path) -> None:
    labels = tmp_path / 'labels.csv'
    labels.write_text('0,2,hall\n2,4.5,lab\n')
    with pytest.raises(DatasetError) as err:
        load_bag(str(epoch_bag), labels_csv=str(labels))
    assert str(err.value) == (f'{labels}: no frame on /cam falls in a label interval: the CSV spans 0.000..4.500 s, '
                              'the frames are stamped 1712000000.000..1712000004.500 s; if the CSV counts from the '
                              f"bag's first frame, pass --labels-relative (bag {epoch_bag})")
    ds = load_bag(str(epoch_bag), labels_csv=str(labels), labels_relative=True)
    assert ds.labels == ['hall'] * 4 + ['lab'] * 5 and ds.skipped == {'no label': 1}
    assert ds.stamps[0] == EPOCH / 1e9
    assert load_dataset(str(epoch_bag), labels_csv=str(labels), labels_relative=True).labels == ds.labels
    # bag stamps given with --labels-relative: said too
    labels.write_text('1712000000,1712000002,hall\n')
    with pytest.raises(DatasetError, match=r'after the first frame \(1712000000.000 s\), i.e. 3424000000.000\.\.'
                                           r'3424000002.000 s, .*then leave out --labels-relative'):
        load_bag(str(epoch_bag), labels_csv=str(labels), labels_relative=True)
    with pytest.raises(DatasetError, match='--labels-relative applies to a --labels CSV only'):
        load_bag(str(epoch_bag), labels_relative=True)
    with pytest.raises(DatasetError, match='--labels-relative only apply to rosbag2 bags'):
        load_dataset(str(tmp_path), labels_relative=True)


def test_string_labels_after_every_frame_name_both_times(tmp_path: Path) -> None:
    store = typestore()
    ok = padded(np.zeros((4, 6, 3), dtype=np.uint8), pad=0)
    bag = write_bag(tmp_path / 'late', 'mcap', [('/cam', IMAGE, i * SEC, raw_image(store, 'bgr8', ok, 6))
                                                for i in range(1, 4)] + [('/label', STRING, 9 * SEC,
                                                                          label(store, 'a'))])
    with pytest.raises(DatasetError, match=r'no label: 3\); the label messages on /label arrive 9.000..9.000 s, '
                                           r'the frames 1.000..3.000 s \(bag receive times\)$'):
        load_bag(str(bag))


def test_export_jitter_moves_every_stamp_like_a_camera(tmp_path: Path, image_set) -> None:
    """`jitter` stamps the frames as a real camera does: around i / fps, never two alike, in order."""
    bag = tmp_path / 'out'
    export_bag(image_set, str(bag), storage='mcap', fps=15.0, t0=10.0, jitter=0.003)
    store = typestore()
    with Reader(bag) as reader:
        images = [(t, store.deserialize_cdr(raw, c.msgtype)) for c, t, raw in reader.messages()
                  if c.topic == '/camera/image_raw']
    stamps = np.array([m.header.stamp.sec * SEC + m.header.stamp.nanosec for _, m in images])
    assert [t for t, _ in images] == stamps.tolist()                     # bag time = stamp, as recorded
    nominal = 10 * SEC + np.round(np.arange(len(image_set)) * SEC / 15)
    shift = stamps - nominal
    assert np.all(np.diff(stamps) > 0) and len(set(np.diff(stamps))) == len(stamps) - 1
    assert np.all(np.abs(shift) <= 0.4 * SEC / 15) and 0.0005 * SEC < np.std(shift) < 0.01 * SEC
    again = tmp_path / 'again'
    export_bag(image_set, str(again), storage='mcap', fps=15.0, t0=10.0, jitter=0.003)
    assert load_bag(str(again)).stamps == load_bag(str(bag)).stamps      # a fixed seed: the same bag
    with pytest.raises(DatasetError, match='jitter'):
        export_bag(image_set, str(tmp_path / 'bad'), jitter=-0.001)
