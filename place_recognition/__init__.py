"""Confidence-based cue integration for visual place recognition (ROS-free core library)."""

__version__ = '0.1.0'
