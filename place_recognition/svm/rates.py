"""The paper's measure (the place-averaged rate) and its standard error."""
from __future__ import annotations

import numpy as np


def avg_class_rate(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> float:
    """Per-place classification rate averaged with equal weights over the places present (the paper's measure)."""
    rates = [np.mean(y_pred[y_true == j] == j) for j in range(n_classes) if np.any(y_true == j)]
    return float(np.mean(rates)) if rates else float('nan')


def place_rate_se(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> float:
    """Standard error of the place-averaged rate: sqrt(sum_j r_j (1 - r_j) / n_j) / (places present)."""
    terms = [np.mean(y_pred[y_true == j] == j) for j in range(n_classes) if np.any(y_true == j)]
    counts = [int(np.sum(y_true == j)) for j in range(n_classes) if np.any(y_true == j)]
    return float(np.sqrt(sum(r * (1 - r) / n for r, n in zip(terms, counts))) / len(terms)) if terms else 0.0
