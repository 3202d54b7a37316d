"""The ROS 2 nodes (`place_node`, `sift_node`) and the bag replay: thin shells over the core library.

Importing this package does not import rclpy; the node modules do.
"""
