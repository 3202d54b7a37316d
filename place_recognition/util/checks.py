"""Checks of numbers a user gives, shared by the CLI, the nodes and the bag tools."""
from __future__ import annotations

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
