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
