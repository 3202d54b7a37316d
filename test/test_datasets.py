"""Labelled image sets: folder per place, list files, subsampling and block selection."""
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.datasets import Dataset, DatasetError, every_nth, load_dataset

PLACES = ('kitchen', 'corridor', 'office')  # deliberately not in sorted order
FRAMES_PER_PLACE = 4
MULTIFLOOR = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / 'multifloor' / 'places.lst'


def pattern(seed: int) -> np.ndarray:
    """A small random BGR image (32 wide, 24 high)."""
    return np.random.default_rng(seed).integers(0, 256, (24, 32, 3), dtype=np.uint8)


@pytest.fixture
def place_folders(tmp_path: Path) -> Path:
    """3 places x 4 png frames, plus files that are not images and must be ignored."""
    root = tmp_path / 'set'
    for p, place in enumerate(PLACES):
        folder = root / place
        folder.mkdir(parents=True)
        for k in reversed(range(FRAMES_PER_PLACE)):  # creation order must not matter
            assert cv2.imwrite(str(folder / f'f{k:02d}.png'), pattern(10 * p + k))
        (folder / 'notes.txt').write_text('not an image')
    (root / 'README').write_text('ignored')
    return root


def write_list(tmp_path: Path, lines: list[str], name: str = 'places.lst') -> Path:
    path = tmp_path / name
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.fixture
def list_file(tmp_path: Path) -> Path:
    """A list file in non-sorted frame order, with a comment and a blank line."""
    images = tmp_path / 'images'
    images.mkdir()
    lines = ['# COLD-style list', '']
    for i, (place, seed) in enumerate([('b', 1), ('a', 2), ('b', 3), ('c', 4), ('a', 5)]):
        name = f'z{9 - i}.png'
        assert cv2.imwrite(str(images / name), pattern(seed))
        lines.append(f'images/{name} {place}')
    return write_list(tmp_path, lines)


def test_place_folders_order_names_and_pixels(place_folders: Path) -> None:
    ds = load_dataset(str(place_folders))
    assert len(ds) == 12
    assert ds.places == sorted(PLACES)
    assert ds.names[:4] == [f'corridor/f{k:02d}.png' for k in range(4)]
    assert ds.labels == [p for p in sorted(PLACES) for _ in range(4)]
    assert ds.root == str(place_folders) and ds.stamps is None and ds.skipped == {}
    first_office = ds.names.index('office/f00.png')
    np.testing.assert_array_equal(ds.image(first_office), pattern(20))
    images = list(ds.iter_images([first_office, 0]))
    np.testing.assert_array_equal(images[0], pattern(20))
    np.testing.assert_array_equal(images[1], pattern(10))
    assert all(im.dtype == np.uint8 and im.shape == (24, 32, 3) for im in ds.iter_images())


def test_extensions_case_insensitive_and_grey_to_bgr(tmp_path: Path) -> None:
    folder = tmp_path / 'set' / 'lab'
    folder.mkdir(parents=True)
    grey = pattern(1)[:, :, 0]
    assert cv2.imwrite(str(folder / 'a.PGM'), grey)
    assert cv2.imwrite(str(folder / 'b.JPEG'), pattern(2))
    assert cv2.imwrite(str(folder / 'c.Tif'), pattern(3))
    (folder / 'd.gif').write_bytes(b'GIF89a')  # not in the extension list
    ds = load_dataset(str(tmp_path / 'set'))
    assert ds.names == ['lab/a.PGM', 'lab/b.JPEG', 'lab/c.Tif']
    image = ds.image(0)
    assert image.shape == (24, 32, 3) and image.dtype == np.uint8
    for c in range(3):
        np.testing.assert_array_equal(image[:, :, c], grey)


def test_list_file_keeps_file_order(list_file: Path) -> None:
    ds = load_dataset(str(list_file))
    assert ds.labels == ['b', 'a', 'b', 'c', 'a']
    assert ds.places == ['b', 'a', 'c']
    assert ds.names[0] == 'images/z9.png'
    np.testing.assert_array_equal(ds.image(3), pattern(4))


def test_subset_keeps_given_order(list_file: Path) -> None:
    ds = load_dataset(str(list_file))
    sub = ds.subset([4, 0, 2])
    assert sub.labels == ['a', 'b', 'b'] and sub.names == [ds.names[i] for i in (4, 0, 2)]
    np.testing.assert_array_equal(sub.image(0), ds.image(4))
    assert ds.subset(np.array([True, False, False, True, False])).labels == ['b', 'c']
    assert len(ds.subset([])) == 0


def test_blocks_and_select_blocks() -> None:
    labels = ['a'] * 5 + ['b'] * 3 + ['a'] * 2
    ds = Dataset(names=[f'f{i}' for i in range(10)], labels=labels, root='/nowhere')
    # a's frames are 0..4 then 8, 9 (its 5th and 6th); b's are 5..7
    np.testing.assert_array_equal(ds.blocks(2), [0, 0, 1, 1, 2, 0, 0, 1, 2, 3])
    np.testing.assert_array_equal(ds.blocks(), np.zeros(10))
    assert ds.select_blocks([1, 3], block_size=2).names == ['f2', 'f3', 'f7', 'f9']
    assert len(ds.select_blocks([7], block_size=2)) == 0
    with pytest.raises(DatasetError):
        ds.blocks(0)


def test_every_nth_is_per_place() -> None:
    labels = ['a'] * 5 + ['b'] * 3 + ['a'] * 2
    ds = Dataset(names=[f'f{i}' for i in range(10)], labels=labels, root='/nowhere')
    assert every_nth(ds, 2).names == ['f0', 'f2', 'f4', 'f5', 'f7', 'f9']
    assert every_nth(ds, 1).names == ds.names
    assert every_nth(ds, 100).names == ['f0', 'f5']
    for bad in (0, -1):
        with pytest.raises(DatasetError, match='n must be'):
            every_nth(ds, bad)


def test_missing_path() -> None:
    with pytest.raises(DatasetError, match='no such file or folder'):
        load_dataset('/definitely/not/here')


def test_list_file_missing_images_named_and_counted(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / 'ok.png'), pattern(0))
    path = write_list(tmp_path, ['ok.png a', 'gone1.png a', 'ok.png b', 'gone2.png b'])
    with pytest.raises(DatasetError) as err:
        load_dataset(str(path))
    message = str(err.value)
    assert 'gone1.png' in message and '2 of 4' in message and f'{path}:2' in message
    assert '\n' not in message


@pytest.mark.parametrize('line', ['only_a_path.png', 'a.png kitchen extra'])
def test_list_file_malformed_line(tmp_path: Path, line: str) -> None:
    assert cv2.imwrite(str(tmp_path / 'ok.png'), pattern(0))
    path = write_list(tmp_path, ['# header', 'ok.png a', line])
    with pytest.raises(DatasetError, match=re.escape(f'{path}:3')):
        load_dataset(str(path))


def test_empty_list_file(tmp_path: Path) -> None:
    path = write_list(tmp_path, ['# nothing here', ''])
    with pytest.raises(DatasetError, match='empty data set'):
        load_dataset(str(path))


def test_binary_list_file(tmp_path: Path) -> None:
    path = tmp_path / 'images.bin'
    path.write_bytes(bytes(range(128, 256)))
    with pytest.raises(DatasetError, match='not a text list file'):
        load_dataset(str(path))


def test_place_folder_without_images(place_folders: Path) -> None:
    (place_folders / 'attic').mkdir()
    (place_folders / 'attic' / 'readme.txt').write_text('no pictures')
    with pytest.raises(DatasetError, match=re.escape(f"place 'attic' has no images in {place_folders / 'attic'}")):
        load_dataset(str(place_folders))


def test_empty_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match='empty data set'):
        load_dataset(str(tmp_path))


def test_unreadable_image_fails_when_read(place_folders: Path) -> None:
    broken = place_folders / 'office' / 'f01.png'
    broken.write_bytes(b'this is not a png')
    ds = load_dataset(str(place_folders))  # loading only lists files
    index = ds.names.index('office/f01.png')
    ds.image(index - 1)
    with pytest.raises(DatasetError, match='f01.png'):
        ds.image(index)
    with pytest.raises(DatasetError, match='f01.png'):
        list(ds.iter_images())


def test_image_deleted_after_load(list_file: Path) -> None:
    ds = load_dataset(str(list_file))
    (list_file.parent / 'images' / 'z9.png').unlink()
    with pytest.raises(DatasetError, match='z9.png'):
        ds.image(0)


def test_bag_options_rejected_for_image_sets(list_file: Path) -> None:
    with pytest.raises(DatasetError, match='only apply to rosbag2 bags'):
        load_dataset(str(list_file), image_topic='/camera/image_raw')


def test_multifloor_list_file() -> None:
    if not MULTIFLOOR.is_file():
        pytest.skip(f'shared multifloor data set not found at {MULTIFLOOR}')
    ds = load_dataset(str(MULTIFLOOR))
    assert len(ds) == 1000
    assert ds.places == ['floor1', 'floor2', 'floor3', 'floor4']
    assert all(ds.labels.count(place) == 250 for place in ds.places)
    blocks = ds.blocks(25)
    assert sorted(set(blocks.tolist())) == list(range(10))
    train = ds.select_blocks([0, 2, 4, 6, 8])
    assert len(train) == 500
    assert len(every_nth(train, 5)) == 100
    image = ds.image(0)
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3


def test_images_in_sub_folders_of_a_place(place_folders: Path) -> None:
    """A place recorded in runs (place/run1/..., place/run2/...) is one place, runs in order (issue 10, item 10)."""
    for run in ('run2', 'run1'):
        (place_folders / 'attic' / run).mkdir(parents=True)
        for k in range(2):
            assert cv2.imwrite(str(place_folders / 'attic' / run / f'f{k}.png'), pattern(100 + k))
    (place_folders / 'attic' / '.thumbnails').mkdir()
    assert cv2.imwrite(str(place_folders / 'attic' / '.thumbnails' / 'x.png'), pattern(1))
    data = load_dataset(str(place_folders))
    attic = [n for n, label in zip(data.names, data.labels) if label == 'attic']
    assert attic == ['attic/run1/f0.png', 'attic/run1/f1.png', 'attic/run2/f0.png', 'attic/run2/f1.png']
    assert data.image(data.names.index('attic/run2/f1.png')).shape == (24, 32, 3)


def test_place_folder_without_images_says_sub_folders_were_searched(place_folders: Path) -> None:
    (place_folders / 'attic' / 'empty').mkdir(parents=True)
    with pytest.raises(DatasetError, match=re.escape('(its sub-folders searched too)')):
        load_dataset(str(place_folders))
