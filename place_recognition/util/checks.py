"""Checks of values a user gives, shared by the library's option objects, the CLI, the nodes and the bag tools."""
from __future__ import annotations


class InvalidOption(ValueError):
    """An option of a library object with a value it cannot use: `name` is the option, `problem` the rest of
    the one-line message (`f'{name} {problem}'`), so a front end can name its own option instead (the CLI's
    `--every` for `every`)."""

    def __init__(self, name: str, problem: str):
        super().__init__(f'{name} {problem}')
        self.name, self.problem = name, problem


def is_whole(value) -> bool:
    """An integer (numpy's too), not a bool."""
    import numpy as np
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_number(value) -> bool:
    """A real number (numpy's too), not a bool."""
    import numpy as np
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)

# Frame rates a sequence without stamps may be given (`check_fps`). Times are kept to the nanosecond
# (ROS stamps; the transition matrices are cached per nanosecond of dt), so frames 1e-4 s apart are
# resolved to 1e-5 of their period; below 1e-3 fps (over 16 minutes between frames) the filter forgets
# everything between two frames anyway, and a rate such as 1e-20 only overflows the times.
FPS_MIN, FPS_MAX = 1e-3, 1e4


def check_fps(fps: float, what: str = 'the frame rate') -> float:
    """`fps` as a float when it is a number in [FPS_MIN, FPS_MAX], else a ValueError naming `what`."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f'{what} must be a positive number of frames per second, got {fps!r}') from None
    if not FPS_MIN <= value <= FPS_MAX:
        raise ValueError(f'{what} must be a positive number of frames per second from {FPS_MIN:g} to '
                         f'{FPS_MAX:g}, got {fps!r}')
    return value
