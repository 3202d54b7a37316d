"""Labelled image sets on disk: a folder per place, or a `path label` list file."""
from __future__ import annotations

import os
import stat

from place_recognition.data.dataset import Dataset, DatasetError
from place_recognition.util.files import not_regular

BAG_SUFFIXES = ('.mcap', '.db3')
IMAGE_EXTENSIONS = frozenset({'.jpg', '.jpeg', '.png', '.ppm', '.pgm', '.bmp', '.tif', '.tiff'})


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


def storage_files(folder: str) -> list[str]:
    """The rosbag2 storage files (.mcap / .db3) directly in `folder`, by name: a bag whose metadata.yaml is gone."""
    return sorted(name for name in os.listdir(folder) if name.lower().endswith(BAG_SUFFIXES))


REACHED_TWICE = 'same file reached twice'       # a skip of a file that is in the data set once all the same


def load_place_folders(folder: str) -> Dataset:
    """A folder with one sub-folder per place: labels are sub-folder names, frames sorted by path.

    Images in sub-folders of a place folder belong to that place (see `image_files_below`). A file
    reached twice within a place (links) is taken once and counted in `skipped`; a file or folder
    reached from two places is a DatasetError naming both.
    """
    places = sorted(entry.name for entry in os.scandir(folder)
                    if entry.is_dir() and not entry.name.startswith('.'))
    if not places:
        if storage_files(folder):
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
    skipped = {REACHED_TWICE: scan.duplicates} if scan.duplicates else {}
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
