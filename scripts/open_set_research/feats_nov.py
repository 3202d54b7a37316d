# ruff: noqa  (exploration code, kept as it was run: see README.md)
"""Harness: candidate novelty features of frames from kernel rows (and SIFT per-descriptor best dots)."""
import numpy as np

def _logk(K):
    with np.errstate(divide='ignore'):
        return np.log(np.clip(K, 1e-300, None))

def kernel_features(K, labels, m, prefix):
    """K (n, s) kernel rows against reference frames with place labels (s,). Returns dict of (n,) arrays
    (larger = more novel)."""
    L = _logk(K)
    out = {}
    best = L.max(axis=1)
    out[f'{prefix}_nn'] = -best
    srt = np.sort(L, axis=1)[:, ::-1]
    out[f'{prefix}_top5'] = -srt[:, :5].mean(axis=1)
    mean = L.mean(axis=1); std = L.std(axis=1) + 1e-12
    med = np.median(L, axis=1)
    out[f'{prefix}_rel_mean'] = -(best - mean)          # best does not stand out from the mean: novel
    out[f'{prefix}_rel_z'] = -(best - mean) / std
    out[f'{prefix}_rel_med'] = -(best - med)
    # per place nearest, the spread across places
    pp = np.stack([np.where(labels[None, :] == j, L, -np.inf).max(axis=1) for j in range(m)], axis=1)
    ps = np.sort(pp, axis=1)[:, ::-1]
    out[f'{prefix}_place_gap'] = -(ps[:, 0] - ps[:, 1])   # best place's nearest vs second place's
    out[f'{prefix}_place_rel'] = -(ps[:, 0] - ps[:, 1:].mean(axis=1))
    # density per place: mean kernel of the best place
    dens = np.stack([np.where(labels[None, :] == j, K, 0).sum(1) / max(1, (labels == j).sum()) for j in range(m)], 1)
    out[f'{prefix}_density'] = -np.log(np.clip(dens.max(axis=1), 1e-300, None))
    return out

def descriptor_features(desc_best, offsets, prefix='sift'):
    """desc_best (total, M) best dot of each query descriptor with each place's support descriptors."""
    n = len(offsets) - 1
    out = {f'{prefix}_frac{int(t*100)}': np.full(n, np.nan) for t in (0.8, 0.85, 0.9, 0.95)}
    out[f'{prefix}_ratio_frac'] = np.full(n, np.nan)
    out[f'{prefix}_mdist'] = np.full(n, np.nan)
    b = desc_best.max(axis=1)
    s = np.sort(desc_best, axis=1)
    d1 = np.sqrt(np.clip(2 - 2 * s[:, -1], 0, None)); d2 = np.sqrt(np.clip(2 - 2 * s[:, -2], 0, None))
    for i in range(n):
        a, c = offsets[i], offsets[i + 1]
        if c <= a: continue
        bi = b[a:c]
        for t in (0.8, 0.85, 0.9, 0.95):
            out[f'{prefix}_frac{int(t*100)}'][i] = -np.mean(bi >= t)
        out[f'{prefix}_ratio_frac'][i] = -np.mean(d1[a:c] < 0.8 * d2[a:c])
        out[f'{prefix}_mdist'][i] = np.mean(np.sqrt(np.clip(2 - 2 * bi, 0, None)))
    return out
