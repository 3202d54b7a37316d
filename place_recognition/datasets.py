"""Labelled image sets: a folder per place, a `path label` list file, or a rosbag2 bag.

Everything downstream (training, evaluation, the CLI) sees one `Dataset` type: per-frame
names and place labels plus lazy access to the BGR frames, so it never needs to know
where the images came from. Bags are read by `place_recognition.bags`.
"""
from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from .files import not_regular
from .images import ImageFileError, read_image_file

IMAGE_EXTENSIONS = frozenset({'.jpg', '.jpeg', '.png', '.ppm', '.pgm', '.bmp', '.tif', '.tiff'})
BAG_SUFFIXES = ('.mcap', '.db3')


class DatasetError(ValueError):
    """A user mistake in a data set: the message is one clear line naming the file and the problem."""


@dataclass
class Dataset:
    """A labelled image sequence.

    `names[i]` identifies frame i (path relative to the data set root, or `topic@stamp_ns`
    for bags), `labels[i]` is its place. Frames are read lazily from `_paths` (files) or
    served from `_frames` (decoded bag frames kept in memory); `_lines` are the list file's line
    numbers, so that an error about a frame names its line (`where`).
    """

    names: list[str]
    labels: list[str]
    root: str
    stamps: list[float] | None = None
    skipped: dict[str, int] = field(default_factory=dict)
    _paths: list[str] | None = field(default=None, repr=False, compare=False, kw_only=True)
    _frames: list[np.ndarray] | None = field(default=None, repr=False, compare=False, kw_only=True)
    _lines: list[int] | None = field(default=None, repr=False, compare=False, kw_only=True)

    def __post_init__(self) -> None:
        """Check that the per-frame lists line up, so a bad loader fails early."""
        self.names = list(self.names)
        self.labels = [str(label) for label in self.labels]
        count = len(self.names)
        for what, values in (('labels', self.labels), ('stamps', self.stamps),
                             ('_paths', self._paths), ('_frames', self._frames), ('_lines', self._lines)):
            if values is not None and len(values) != count:
                raise ValueError(f'Dataset: {len(values)} {what} for {count} names')

    @property
    def places(self) -> list[str]:
        """Unique labels in order of first appearance."""
        return list(dict.fromkeys(self.labels))

    def __len__(self) -> int:
        return len(self.names)

    def subset(self, indices: Iterable[int]) -> Dataset:
        """The frames at `indices` (or where a boolean mask is True), in the order given; repeats allowed."""
        chosen = np.asarray(indices if isinstance(indices, np.ndarray) else list(indices))
        if chosen.dtype == bool:  # a boolean mask selects where True
            if chosen.shape != (len(self),):
                raise IndexError(f'boolean mask of shape {chosen.shape} for {len(self)} frames')
            chosen = np.flatnonzero(chosen)
        picked = [int(i) for i in chosen.ravel()]
        for i in picked:
            if not -len(self) <= i < len(self):
                raise IndexError(f'frame index {i} out of range for {len(self)} frames')

        def take(values: list | None) -> list | None:
            return None if values is None else [values[i] for i in picked]

        return Dataset(names=take(self.names), labels=take(self.labels), root=self.root,
                       stamps=take(self.stamps), skipped=dict(self.skipped),
                       _paths=take(self._paths), _frames=take(self._frames), _lines=take(self._lines))

    def path(self, i: int) -> str:
        """Absolute path of frame i's image file (file-based sets only)."""
        if self._paths is not None:
            return self._paths[i]
        base = self.root if os.path.isdir(self.root) else os.path.dirname(self.root)
        return os.path.join(base, self.names[i])

    def where(self, i: int) -> str:
        """Frame i for an error message: `list:line: path` for a list file, the path for a folder,
        `bag: frame topic@stamp` for a bag."""
        if self._frames is not None:
            return f'{self.root}: frame {self.names[i]}'
        path = self.path(i)
        return path if self._lines is None else f'{self.root}:{self._lines[i]}: {path}'

    def image(self, i: int) -> np.ndarray:
        """Frame i as a BGR uint8 HxWx3 array (grey images are expanded to 3 channels).

        A file that is missing, not a regular file, undecodable or a truncated JPEG raises a
        DatasetError naming it (and its list line)."""
        if self._frames is not None:
            return self._frames[i].copy()
        try:
            image = read_image_file(self.path(i))
        except ImageFileError as e:
            raise DatasetError(str(e) if self._lines is None else f'{self.root}:{self._lines[i]}: {e}') from None
        return as_bgr8(image)

    def iter_images(self, indices: Iterable[int] | None = None) -> Iterator[np.ndarray]:
        """Frames in order (all, or those at `indices`), read one at a time."""
        for i in (range(len(self)) if indices is None else indices):
            yield self.image(int(i))

    def blocks(self, block_size: int = 25) -> np.ndarray:
        """Per frame, its block number within its place: the k-th frame of a place is in block k // block_size.

        Blocks split each place into runs of consecutive frames, so that training and test
        frames can be drawn from different parts of a sequence.
        """
        if int(block_size) != block_size or block_size < 1:
            raise DatasetError(f'block size must be a whole number >= 1, got {block_size}')
        return place_positions(self.labels) // int(block_size)

    def select_blocks(self, blocks: Iterable[int], block_size: int = 25) -> Dataset:
        """The frames whose block (see `blocks`) is in `blocks`, in data set order."""
        wanted = np.asarray(sorted({int(b) for b in blocks}), dtype=np.int64)
        keep = np.flatnonzero(np.isin(self.blocks(block_size), wanted))
        return self.subset(keep)


@contextmanager
def naming_frame(dataset, i: int) -> Iterator[None]:
    """Turn a ValueError raised while working on frame i (e.g. an image too small for the CRFH skip
    border) into a DatasetError that names the frame (`Dataset.where`); errors that already name it
    (DatasetError) pass unchanged."""
    try:
        yield
    except DatasetError:
        raise
    except ValueError as e:
        where = dataset.where(i) if hasattr(dataset, 'where') else f'frame {i}'
        text = str(e).strip()
        raise DatasetError(f'{where}: {text.splitlines()[0] if text else type(e).__name__}') from None


def check_consistent_labels(dataset, digests: list[str]) -> None:
    """DatasetError naming both frames when two frames with the same pixels (`image_digest`) carry
    different labels: one of them is mislabelled, and training on both teaches the SVMs nonsense."""
    first: dict[str, int] = {}
    for i, digest in enumerate(digests):
        j = first.setdefault(digest, i)
        if dataset.labels[j] != dataset.labels[i]:
            raise DatasetError(f'{dataset.where(i)}: the same image as {dataset.where(j)}, but labelled '
                               f'{dataset.labels[i]} here and {dataset.labels[j]} there')


def place_positions(labels: list[str]) -> np.ndarray:
    """Per frame, how many earlier frames share its label (0 for a place's first frame)."""
    seen: dict[str, int] = {}
    positions = np.empty(len(labels), dtype=np.int64)
    for i, label in enumerate(labels):
        positions[i] = seen.get(label, 0)
        seen[label] = positions[i] + 1
    return positions


def as_bgr8(image: np.ndarray) -> np.ndarray:
    """Any 2-D grey or 3/4-channel BGR(A) array of uint8/uint16 as contiguous BGR uint8 HxWx3."""
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise DatasetError(f'unsupported pixel type {image.dtype}')
    if image.ndim == 2:
        image = image[:, :, None]
    channels = image.shape[2]
    if channels == 1:
        image = np.repeat(image, 3, axis=2)
    elif channels == 4:
        image = image[:, :, :3]
    elif channels != 3:
        raise DatasetError(f'unsupported channel count {channels}')
    return np.ascontiguousarray(image)


def image_digest(image: np.ndarray) -> str:
    """16 hex digits identifying a decoded frame's pixels (BLAKE2b of shape and bytes).

    Models store the digests of their training frames, so an evaluation can tell which test frames
    are training frames, whatever file, list or bag they came from.
    """
    image = np.ascontiguousarray(image)
    h = hashlib.blake2b(digest_size=8)
    h.update(repr((image.shape, image.dtype.str)).encode())
    h.update(memoryview(image).cast('B'))
    return h.hexdigest()


def every_nth(dataset: Dataset, n: int) -> Dataset:
    """Within each place keep its frames 0, n, 2n, ... (in order); the paper trains on every 5th frame."""
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise DatasetError(f'every_nth: n must be a whole number >= 1, got {n!r}')
    keep = np.flatnonzero(place_positions(dataset.labels) % int(n) == 0)
    return dataset.subset(keep)


def is_bag(path: str) -> bool:
    """True for a rosbag2 bag: a folder with metadata.yaml, or a .mcap / .db3 storage file."""
    if os.path.isdir(path):
        return os.path.isfile(os.path.join(path, 'metadata.yaml'))
    return path.lower().endswith(BAG_SUFFIXES)


def load_dataset(spec: str, *, image_topic: str | None = None, label_topic: str | None = None,
                 labels_csv: str | None = None) -> Dataset:
    """Load a data set from a folder per place, a `path label` list file, or a rosbag2 bag.

    The bag options only apply to bags; giving them for another kind of data set is an error
    (it would otherwise be silently ignored).
    """
    spec = os.fspath(spec)
    if not os.path.exists(spec):
        raise DatasetError(f'{spec}: no such file or folder')
    if is_bag(spec):
        from place_recognition.bags import load_bag
        return load_bag(spec, image_topic=image_topic, label_topic=label_topic, labels_csv=labels_csv)
    given = [flag for flag, value in (('image topic', image_topic), ('label topic', label_topic),
                                      ('labels CSV', labels_csv)) if value is not None]
    if given:
        raise DatasetError(f'{spec}: {", ".join(given)} only apply to rosbag2 bags')
    if os.path.isdir(spec):
        return load_place_folders(spec)
    return load_list_file(spec)


def is_image_file(name: str) -> bool:
    """Whether a file name has one of the image extensions (case-insensitive)."""
    return os.path.splitext(name)[1].lower() in IMAGE_EXTENSIONS


class _FolderScan:
    """Image files below the folders of one data set, each real folder and each real file taken once.

    Directory symbolic links are followed (a run kept elsewhere can be linked into a place), but never
    into a folder already scanned, nor into an ancestor of the folder holding the link or of the data
    set root: `ln -s .. up` would loop. A link that leads into a folder of another place, or a file
    found under two places, is a DatasetError (its frames would carry two labels). Folders are scanned
    in name order, so which of two routes to a folder is taken does not depend on the file system.
    """

    def __init__(self, root: str):
        self.real_root = os.path.realpath(root)
        self.folders: dict[tuple[int, int], tuple[str | None, str]] = {}   # (device, inode) -> (place, path)
        self.files: dict[tuple[int, int], tuple[str | None, str]] = {}
        self.duplicates = 0
        self.register(root, None)

    def register(self, folder: str, place: str | None) -> tuple[str | None, str] | None:
        """Mark `folder` as scanned for `place`; None when it is new, else who had it (place, path)."""
        try:
            st = os.stat(folder)
        except OSError:
            return (None, folder)                   # a broken link: nothing to scan
        key = (st.st_dev, st.st_ino)
        if key in self.folders:
            return self.folders[key]
        self.folders[key] = (place, folder)
        return None

    def _enter(self, current: str, name: str, place: str | None) -> bool:
        path = os.path.join(current, name)
        if os.path.islink(path):
            real = os.path.realpath(path)
            for inside in (os.path.realpath(current), self.real_root):
                if inside == real or inside.startswith(real.rstrip(os.sep) + os.sep):
                    return False                    # an ancestor: a loop (or the whole disk)
        seen = self.register(path, place)
        if seen is not None and seen[0] is not None and place is not None and seen[0] != place:
            raise DatasetError(f'{path}: leads to {seen[1]}, a folder of place {seen[0]}: its frames would be in '
                               f'places {seen[0]} and {place}')
        return seen is None

    def images(self, top: str, place: str | None = None) -> list[str]:
        """Sorted relative paths of the image files below `top`; a file met again under the same place
        is left out (counted in `duplicates`), under another place it is a DatasetError."""
        found = []
        for current, dirs, files in os.walk(top, followlinks=True):
            dirs[:] = [d for d in sorted(dirs) if not d.startswith('.') and self._enter(current, d, place)]
            rel = os.path.relpath(current, top)
            for name in files:
                if not is_image_file(name) or name.startswith('.'):
                    continue
                try:
                    st = os.stat(os.path.join(current, name))
                except OSError:
                    continue                        # a broken link: not an image file
                if stat.S_ISREG(st.st_mode):
                    found.append((name if rel == '.' else os.path.join(rel, name), (st.st_dev, st.st_ino)))
        out = []
        for relative, key in sorted(found, key=lambda item: item[0].split(os.sep)):
            path = os.path.join(top, relative)
            seen = self.files.setdefault(key, (place, path))
            if seen[1] != path:
                if seen[0] != place:
                    raise DatasetError(f'{path}: the same file as {seen[1]}, but in place {place} here and '
                                       f'{seen[0]} there')
                self.duplicates += 1
                continue
            out.append(relative)
        return out


def image_files_below(place_dir: str) -> list[str]:
    """Image files below `place_dir` (any depth, hidden folders skipped), as sorted relative paths.

    Sorted by path components, so a place recorded in runs (`kitchen/run1/...`, `kitchen/run2/...`)
    keeps each run's frame order. Directory links are followed but each real folder and file is
    taken once (see `_FolderScan`).
    """
    return _FolderScan(place_dir).images(place_dir)


def load_place_folders(folder: str) -> Dataset:
    """A folder with one sub-folder per place: labels are sub-folder names, frames sorted by path.

    Images in sub-folders of a place folder belong to that place (see `image_files_below`). A file
    reached twice within a place (links) is taken once and counted in `skipped`; a file or folder
    reached from two places is a DatasetError naming both.
    """
    places = sorted(entry.name for entry in os.scandir(folder)
                    if entry.is_dir() and not entry.name.startswith('.'))
    if not places:
        if any(name.lower().endswith(BAG_SUFFIXES) for name in os.listdir(folder)):
            raise DatasetError(f'{folder}: looks like a rosbag2 bag but metadata.yaml is missing '
                               '(give the .mcap / .db3 file itself)')
        raise DatasetError(f'{folder}: empty data set: no place sub-folders (expected one folder per place)')
    scan = _FolderScan(folder)
    for place in places:                    # every place folder is its own place's, before any scanning
        place_dir = os.path.join(folder, place)
        seen = scan.register(place_dir, place)
        if seen is not None:
            raise DatasetError(f"{place_dir}: the same folder as {seen[1]}" +
                               (f", the folder of place {seen[0]}" if seen[0] else ' (the data set itself)'))
    names: list[str] = []
    labels: list[str] = []
    paths: list[str] = []
    for place in places:
        place_dir = os.path.join(folder, place)
        files = scan.images(place_dir, place)
        if not files:
            raise DatasetError(f"place '{place}' has no images in {place_dir} (its sub-folders searched too)")
        for file in files:
            names.append(f'{place}/{file}')
            labels.append(place)
            paths.append(os.path.join(place_dir, file))
    skipped = {'same file reached twice': scan.duplicates} if scan.duplicates else {}
    return Dataset(names=names, labels=labels, root=folder, skipped=skipped, _paths=paths)


def load_list_file(list_file: str) -> Dataset:
    """A COLD/IDOL2-style `places.lst`: `relative/path label` lines, paths relative to the file's folder.

    One file listed with two different labels is a DatasetError naming both lines (listed twice with
    the same label, it is taken twice, as asked).
    """
    problem = not_regular(list_file)
    if problem and problem != 'missing':
        raise DatasetError(f'{list_file}: {problem} (expected a list file of "relative/path label" lines)')
    try:
        with open(list_file, encoding='utf-8') as stream:
            lines = stream.read().splitlines()
    except UnicodeDecodeError:
        raise DatasetError(f'{list_file}: not a text list file (expected "relative/path label" lines)') from None
    except OSError as err:
        raise DatasetError(f'{list_file}: cannot read list file: {err.strerror}') from None
    base = os.path.dirname(os.path.abspath(list_file))
    names: list[str] = []
    labels: list[str] = []
    paths: list[str] = []
    line_numbers: list[int] = []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith('#'):
            continue
        fields = text.split()
        if len(fields) != 2:
            raise DatasetError(f"{list_file}:{number}: expected 'relative/path label', got {text!r}")
        name, label = fields
        names.append(name)
        labels.append(label)
        paths.append(os.path.join(base, name))
        line_numbers.append(number)
    if not names:
        raise DatasetError(f'{list_file}: empty data set: no "relative/path label" lines')
    identity: list[tuple[int, int] | None] = []
    for path in paths:
        try:
            st = os.stat(path)
            identity.append((st.st_dev, st.st_ino) if stat.S_ISREG(st.st_mode) else None)
        except OSError:
            identity.append(None)
    missing = [i for i, key in enumerate(identity) if key is None]
    if missing:
        first = missing[0]
        what = not_regular(paths[first]) or 'missing'
        raise DatasetError(f'{list_file}:{line_numbers[first]}: image {paths[first]} is {what} '
                           f'({len(missing)} of {len(paths)} listed images are missing or not files)')
    first_seen: dict[tuple[int, int], int] = {}
    for i, key in enumerate(identity):
        j = first_seen.setdefault(key, i)
        if labels[j] != labels[i]:
            raise DatasetError(f'{list_file}:{line_numbers[i]}: image {names[i]} is labelled {labels[i]} here but '
                               f'{labels[j]} on line {line_numbers[j]}')
    return Dataset(names=names, labels=labels, root=list_file, _paths=paths, _lines=line_numbers)


def load_unlabelled(spec: str, *, image_topic: str | None = None, label_topic: str | None = None,
                    labels_csv: str | None = None, label: str = 'unknown') -> Dataset:
    """Frames whose labels do not matter (e.g. places a model must not know): any data set `load_dataset`
    reads, or a plain folder of images (name order), every frame labelled `label`."""
    if os.path.isdir(spec) and not is_bag(spec):
        files = sorted(entry.name for entry in os.scandir(spec) if entry.is_file() and is_image_file(entry.name))
        if files:
            return Dataset(names=files, labels=[label] * len(files), root=spec,
                           _paths=[os.path.join(spec, f) for f in files])
    data = load_dataset(spec, image_topic=image_topic, label_topic=label_topic, labels_csv=labels_csv)
    return Dataset(names=data.names, labels=[label] * len(data), root=data.root, stamps=data.stamps,
                   skipped=dict(data.skipped), _paths=data._paths, _frames=data._frames)
