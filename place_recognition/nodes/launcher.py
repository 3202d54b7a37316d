"""The installed `place_node` and `sift_node` executables: import the node, then run its `main()`.

The node modules import rclpy, NumPy, SciPy and OpenCV, which takes a second or two; a Ctrl-C in that time would
end in a KeyboardInterrupt traceback from inside an import. Here it ends the start quietly, as a Ctrl-C of a
running node does (exit 0)."""
from __future__ import annotations

import importlib


def _start(module: str) -> int:
    """Import `place_recognition.nodes.<module>` and run its `main()`; a Ctrl-C before rclpy.init took SIGINT
    over ends it with exit 0."""
    try:
        return importlib.import_module(f'place_recognition.nodes.{module}').main()
    except KeyboardInterrupt:
        return 0


def place_node() -> int:
    """`ros2 run place_recognition place_node`."""
    return _start('place_node')


def sift_node() -> int:
    """`ros2 run place_recognition sift_node`."""
    return _start('sift_node')
