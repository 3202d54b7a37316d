"""Plumbing with no domain knowledge: strict JSON, path checks, progress, memory, one-line errors."""
