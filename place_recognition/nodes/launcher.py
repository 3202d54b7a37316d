"""The installed `place_node` and `sift_node` executables: import the node, then run its `main()`.

The node modules import rclpy, NumPy, SciPy and OpenCV, which takes a second or two; a Ctrl-C in that time would
end in a KeyboardInterrupt traceback from inside an import. Here it ends the start quietly, as a Ctrl-C of a
running node does (exit 0)."""
from __future__ import annotations


def place_node() -> int:
    """`ros2 run place_recognition place_node`."""
    try:
        from place_recognition.nodes.place_node import main
        return main()
    except KeyboardInterrupt:       # before rclpy.init took SIGINT over
        return 0


def sift_node() -> int:
    """`ros2 run place_recognition sift_node`."""
    try:
        from place_recognition.nodes.sift_node import main
        return main()
    except KeyboardInterrupt:       # before rclpy.init took SIGINT over
        return 0
