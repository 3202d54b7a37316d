"""What crosses a ROS topic, as versioned JSON documents (ROS-free schemas)."""
