"""Trained models and their checked, versioned on-disk format; the bundled default model."""
