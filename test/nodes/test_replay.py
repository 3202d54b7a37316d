"""What `replay` checks before it plays a bag (nodes/replay.py, cli/replay.py): stamps it can match decisions by,
frames the place node decodes, a bag folder that is one."""
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from place_recognition.cli import main
from place_recognition.data.bags import typestore

IMAGE = 'sensor_msgs/msg/Image'


def write_images(path: Path, encoding: str, stamps_ns: list[int], bytes_per_pixel: int = 3) -> Path:
    """A bag of 32x24 Image messages of `encoding`, header-stamped `stamps_ns`, received 0.2 s apart."""
    store = typestore()
    types = store.types
    rng = np.random.default_rng(0)
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        connection = writer.add_connection('/camera/image_raw', IMAGE, typestore=store)
        for i, stamp in enumerate(stamps_ns):
            header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](
                sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id='camera')
            data = rng.integers(0, 256, 24 * 32 * bytes_per_pixel).astype(np.uint8)
            msg = types[IMAGE](header=header, height=24, width=32, encoding=encoding, is_bigendian=0,
                               step=32 * bytes_per_pixel, data=data)
            writer.write(connection, 10**9 + i * 200_000_000, store.serialize_cdr(msg, IMAGE))
    return path


@pytest.mark.parametrize('stamps, says', [([0] * 4, '4 of its 4 frames on /camera/image_raw carry header stamp 0'),
                                          ([10**9, 2 * 10**9, 2 * 10**9, 3 * 10**9], '1 of its 4 frames on '
                                           '/camera/image_raw share a header stamp')])
def test_a_bag_whose_stamps_cannot_match_decisions_is_refused_with_the_way_out(tmp_path, capsys, stamps, says):
    bag = write_images(tmp_path / 'bag', 'bgr8', stamps)
    assert main(['replay', str(bag), '--wait', '0']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and says in err and f'place-recognition export-bag {bag} NEW_BAG' in err, err


def test_a_bag_of_frames_the_node_does_not_decode_is_refused_naming_them(tmp_path, capsys):
    for encoding, size, kind in (('mono16', 2, '16-bit image x3'), ('yuv422', 2, 'unsupported encoding: yuv422 x3')):
        bag = write_images(tmp_path / encoding, encoding, [10**9, 2 * 10**9, 3 * 10**9], size)
        assert main(['replay', str(bag), '--wait', '0']) == 2
        err = capsys.readouterr().err
        assert err.count('\n') == 1 and f'the place node decodes none of its 3 frames on /camera/image_raw ({kind})' \
            in err, err


def test_a_folder_without_metadata_names_its_storage_file(tmp_path, capsys):
    bag = write_images(tmp_path / 'bag', 'bgr8', [10**9, 2 * 10**9])
    (bag / 'metadata.yaml').unlink()
    assert main(['replay', str(bag), '--wait', '0']) == 2
    err = capsys.readouterr().err
    storage = next(bag.glob('*.db3'))
    assert f'{bag}: a folder without metadata.yaml is no rosbag2 bag (give the storage file itself, e.g. {storage})' \
        in err, err


def test_nothing_decided_is_nothing_to_compare():
    from place_recognition.evaluation.live_rating import comparison_line
    assert comparison_line({'decided': 0, 'offline_mismatches': 0, 'live_equals_offline': None}) == \
        'live decisions equal the offline cascade: nothing to compare (no frame decided)'
    assert comparison_line({'decided': 2, 'offline_mismatches': 0, 'live_equals_offline': True}).endswith(': yes')
    assert comparison_line({'decided': 2}) is None                      # --no-offline
