"""Labelled image sets: folder per place, list files, subsampling and block selection."""
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from place_recognition.data.dataset import Dataset, DatasetError, every_nth
from place_recognition.data.load import load_dataset

PLACES = ('kitchen', 'corridor', 'office')  # deliberately not in sorted order
FRAMES_PER_PLACE = 4
MULTIFLOOR = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'multifloor' / 'places.lst'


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


def test_a_folder_holding_places_lst_is_read_through_it(list_file: Path) -> None:
    """A simulated run's folder (`images/` beside `places.lst`) is its labelled list, not one place `images`."""
    ds = load_dataset(str(list_file.parent))
    assert ds.labels == load_dataset(str(list_file)).labels == ['b', 'a', 'b', 'c', 'a']
    np.testing.assert_array_equal(ds.image(3), pattern(4))
    list_file.unlink()
    assert load_dataset(str(list_file.parent)).places == ['images']     # without the list: folders are places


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


# --------------------------------------------------------------------------- files that are not what they seem
def test_truncated_jpeg_is_refused_naming_file_and_line(tmp_path: Path) -> None:
    ok, buffer = cv2.imencode('.jpg', pattern(3))
    (tmp_path / 'good.jpg').write_bytes(buffer.tobytes())
    (tmp_path / 'cut.jpg').write_bytes(buffer.tobytes()[:300])      # as `head -c 300 good.jpg`
    path = write_list(tmp_path, ['good.jpg a', 'cut.jpg b'])
    ds = load_dataset(str(path))
    assert ds.image(0).shape == (24, 32, 3)
    with pytest.raises(DatasetError) as err:
        ds.image(1)
    assert str(err.value).startswith(f'{path}:2: {tmp_path / "cut.jpg"}: truncated JPEG')


def test_fifo_list_file_and_fifo_image_are_refused_without_blocking(tmp_path: Path, within) -> None:
    import os
    os.mkfifo(tmp_path / 'places.lst')
    with pytest.raises(DatasetError, match=re.escape('a FIFO (named pipe), not a regular file')):
        within(20, load_dataset, str(tmp_path / 'places.lst'))
    os.mkfifo(tmp_path / 'pipe.png')
    assert cv2.imwrite(str(tmp_path / 'ok.png'), pattern(0))
    path = write_list(tmp_path, ['ok.png a', 'pipe.png b'], name='list.lst')
    with pytest.raises(DatasetError, match=re.escape(f'{path}:2: image {tmp_path / "pipe.png"} is a FIFO')):
        within(20, load_dataset, str(path))


# --------------------------------------------------------------------------- links in folder data sets
def _loop(tmp_path: Path) -> Path:
    """mkdir -p loop/a loop/b; two images in each; ln -s .. loop/a/up (the tester's loop)."""
    root = tmp_path / 'loop'
    for p, place in enumerate('ab'):
        (root / place).mkdir(parents=True)
        for k in range(2):
            assert cv2.imwrite(str(root / place / f'{k}.png'), pattern(10 * p + k))
    (root / 'a' / 'up').symlink_to('..')
    return root


def test_a_link_back_up_is_not_followed(tmp_path: Path) -> None:
    from place_recognition.data.folders import image_files_below
    root = _loop(tmp_path)
    ds = load_dataset(str(root))
    assert ds.names == ['a/0.png', 'a/1.png', 'b/0.png', 'b/1.png'] and ds.skipped == {}
    assert image_files_below(str(root)) == ['a/0.png', 'a/1.png', 'b/0.png', 'b/1.png']     # classify FOLDER
    (root / 'b' / 'deep').mkdir()
    (root / 'b' / 'deep' / 'back').symlink_to('../..')             # to an ancestor two levels up
    assert len(load_dataset(str(root))) == 4


def test_a_linked_run_is_followed_and_a_file_reached_twice_counted_once(tmp_path: Path) -> None:
    root = _loop(tmp_path)
    (root / 'a' / 'up').unlink()
    elsewhere = tmp_path / 'runs' / 'run9'
    elsewhere.mkdir(parents=True)
    assert cv2.imwrite(str(elsewhere / 'x.png'), pattern(99))
    (root / 'a' / 'run9').symlink_to(elsewhere)                    # a run kept elsewhere, linked in
    (root / 'a' / 'again').symlink_to(elsewhere)                   # ... twice
    (root / 'a' / 'copy.png').symlink_to(root / 'a' / '0.png')     # a file linked next to itself
    ds = load_dataset(str(root))
    assert [n for n in ds.names if n.startswith('a/')] == ['a/0.png', 'a/1.png', 'a/again/x.png']
    assert ds.skipped == {'same file reached twice': 1}


@pytest.mark.parametrize('link, target', [('a/sneak', '../b'), ('a/b0.png', '../b/0.png'), ('c', 'a')])
def test_a_file_or_folder_in_two_places_is_refused(tmp_path: Path, link: str, target: str) -> None:
    root = _loop(tmp_path)
    (root / 'a' / 'up').unlink()
    (root / link).symlink_to(target)
    with pytest.raises(DatasetError) as err:
        load_dataset(str(root))
    message = str(err.value)
    assert '\n' not in message and str(root / link) in message


# --------------------------------------------------------------------------- contradictory labels
def test_one_file_with_two_labels_is_refused_naming_both_lines(tmp_path: Path) -> None:
    for k in range(3):
        assert cv2.imwrite(str(tmp_path / f'{k}.png'), pattern(k))
    path = write_list(tmp_path, ['0.png floor1', '1.png floor1', '2.png floor2', './0.png floor2'])
    with pytest.raises(DatasetError) as err:
        load_dataset(str(path))
    assert str(err.value) == f'{path}:4: image ./0.png is labelled floor2 here but floor1 on line 1'
    same = write_list(tmp_path, ['0.png floor1', '0.png floor1', '2.png floor2'], name='same.lst')
    assert load_dataset(str(same)).labels == ['floor1', 'floor1', 'floor2']     # twice, one label: as asked
