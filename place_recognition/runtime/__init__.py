"""Deciding frames: G-DAS, the confidence cascade and the streaming cascade the place node runs."""
