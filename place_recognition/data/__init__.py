"""Frames and labelled sets: image decoding, frame quality and size, folders, list files and bags."""
