"""What a path the user gave is, checked before opening it: only regular files are read.

Opening a FIFO blocks until a writer comes (forever, for a stray `mkfifo`) and a device such as
/dev/zero streams without end, so a model, list or image file that is not a regular file is a user
mistake to report in one line, never a hang.
"""
from __future__ import annotations

import os
import stat


def not_regular(path: str | os.PathLike) -> str | None:
    """None for a regular file (symbolic links followed); else what the path is, e.g. 'missing',
    'a FIFO (named pipe), not a regular file'. Only stats the path: nothing is opened."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return 'missing'
    except OSError as e:           # a symbolic link loop, no permission to look, ...
        return f'not accessible ({e.strerror})'
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return 'a folder, not a file'
    if stat.S_ISFIFO(mode):
        return 'a FIFO (named pipe), not a regular file'
    if stat.S_ISSOCK(mode):
        return 'a socket, not a regular file'
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return 'a device, not a regular file'
    return 'not a regular file'


def report_folder_problem(folder: str | os.PathLike, names: tuple[str, ...], titles: tuple[str, ...],
                          overwrite: bool) -> str | None:
    """Why a report's files `names` (report.md first) may not be written into `folder`, or None.

    A folder holding none of them takes the report. One holding a report of this package (its report.md opens
    with one of `titles`) is replaced with `overwrite` only. Any other file of those names, a confusion.png or a
    report.md of the user's own, is never written over."""
    from pathlib import Path
    folder = Path(folder)
    if not folder.exists():
        return None
    if not folder.is_dir():
        return f'{folder} exists and is not a folder; give a folder for report.md and the plots'
    present = [name for name in names if os.path.lexists(folder / name)]
    if not present:
        return None
    md = folder / names[0]
    head = ''
    if not_regular(md) is None:
        try:
            with open(md, encoding='utf-8', errors='replace') as f:
                head = f.readline().strip()
        except OSError:
            head = ''
    if head not in titles:
        return (f'{folder / present[0]} exists and {folder} holds no report of this package; '
                'choose another --report folder')
    if not overwrite:
        return f'{md} exists; choose another --report folder or pass --overwrite'
    return None
