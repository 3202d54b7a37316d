"""One entry to every labelled set: a folder per place, a list file or a rosbag2 bag."""
from __future__ import annotations

import os

from place_recognition.data.dataset import Dataset, DatasetError
from place_recognition.data.folders import BAG_SUFFIXES, is_image_file, load_list_file, load_place_folders


def is_bag(path: str) -> bool:
    """True for a rosbag2 bag: a folder with metadata.yaml, or a .mcap / .db3 storage file."""
    if os.path.isdir(path):
        return os.path.isfile(os.path.join(path, 'metadata.yaml'))
    return path.lower().endswith(BAG_SUFFIXES)


FOLDER_LIST = 'places.lst'


def load_dataset(spec: str, *, image_topic: str | None = None, label_topic: str | None = None,
                 labels_csv: str | None = None, labels_relative: bool = False) -> Dataset:
    """Load a data set from a folder per place, a `path label` list file, or a rosbag2 bag.

    A folder that holds a `places.lst` (what `simulate` writes beside its `images/`) is read through that list:
    its sub-folders are then no places (`images` would be one). The bag options only apply to bags; giving them
    for another kind of data set is an error (it would otherwise be silently ignored).
    """
    spec = os.fspath(spec)
    if not os.path.exists(spec):
        raise DatasetError(f'{spec}: no such file or folder')
    if is_bag(spec):
        from place_recognition.data.bags import load_bag
        return load_bag(spec, image_topic=image_topic, label_topic=label_topic, labels_csv=labels_csv,
                        labels_relative=labels_relative)
    given = [flag for flag, value in (('image topic', image_topic), ('label topic', label_topic),
                                      ('labels CSV', labels_csv), ('--labels-relative', labels_relative or None))
             if value is not None]
    if given:
        raise DatasetError(f'{spec}: {", ".join(given)} only apply to rosbag2 bags')
    if os.path.isdir(spec):
        listed = os.path.join(spec, FOLDER_LIST)
        return load_list_file(listed) if os.path.isfile(listed) else load_place_folders(spec)
    return load_list_file(spec)


def load_unlabelled(spec: str, *, image_topic: str | None = None, label_topic: str | None = None,
                    labels_csv: str | None = None, label: str = 'unknown', labels_relative: bool = False) -> Dataset:
    """Frames whose labels do not matter (e.g. places a model must not know): any data set `load_dataset`
    reads, or a plain folder of images (name order), every frame labelled `label`."""
    if os.path.isdir(spec) and not is_bag(spec):
        files = sorted(entry.name for entry in os.scandir(spec) if entry.is_file() and is_image_file(entry.name))
        if files:
            return Dataset(names=files, labels=[label] * len(files), root=spec,
                           _paths=[os.path.join(spec, f) for f in files])
    data = load_dataset(spec, image_topic=image_topic, label_topic=label_topic, labels_csv=labels_csv,
                        labels_relative=labels_relative)
    return Dataset(names=data.names, labels=[label] * len(data), root=data.root, stamps=data.stamps,
                   skipped=dict(data.skipped), _paths=data._paths, _frames=data._frames)
