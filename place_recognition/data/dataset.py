"""Labelled image sets in memory: the `Dataset`, its checks, and the frame digest."""
from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from place_recognition.data.images import ImageFileError, read_image_file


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
