"""CRFH's fast path: one compiled pass over the image, from pixels to the histogram's bin keys (numba), beside the
NumPy / OpenCV path in `crfh.py`."""
from __future__ import annotations

import numpy as np

from place_recognition.cues.compiled import AVAILABLE, _compiled

if AVAILABLE:
    @_compiled
    def crfh_keys(image, lut, r0, c0, rows, cols, taps, radii, kinds, scale_of, m1, s1, m2, dv, bins,
                  canvas, vertical, smooth, keys):  # pragma: no cover - compiled
        """CRFH bin keys of the counted pixels (rows x cols from image pixel (r0, c0)) into `keys`.

        One pass over the image with the reference's float64 operations in the reference's order, so the
        keys equal `CRFH(exact=True)`'s bit for bit: L of HLS from the 8-bit table; per scale a vertical
        then a horizontal Gaussian pass, each sum taken tap by tap from the first; the 3-tap derivatives;
        the bin coordinate ((v * m1 - s1) * m2) / dv (multiplying or dividing by 1 is exact, so one form
        serves the folded and unfolded binnings); truncation; the key by Horner from the last filter.
        Samples outside the image are zero, in the Gaussian's input and in the smoothed image.
        image: HxWxC uint8 (C = 3: BGR, C = 1: grey); taps: (scales, max taps) float64, radius radii[s];
        kinds: per filter 0 L, 1 Lx, 2 Ly, 3 Lxx, 4 Lxy, 5 Lyy; scale_of: its row of `taps`.
        canvas: (rows + 2 + 2R, cols + 2 + 2R), vertical: (cols + 2 + 2R,) (one row) and smooth:
        (scales, rows + 2, cols + 2) float64 scratch, R = max(radii).
        """
        height, width, channels = image.shape
        big = canvas.shape[0] - rows - 2
        radius_max = big // 2
        top, left = r0 - 1 - radius_max, c0 - 1 - radius_max     # image coordinates of canvas[0, 0]
        ja, jb = min(max(-left, 0), canvas.shape[1]), max(min(width - left, canvas.shape[1]), 0)
        jb = max(ja, jb)                                # canvas columns inside the image: [ja, jb)
        for i in range(canvas.shape[0]):
            line = canvas[i]
            y = top + i
            if y < 0 or y >= height or ja == jb:
                line[:] = 0.0
                continue
            line[:ja] = 0.0
            line[jb:] = 0.0
            inside = line[ja:jb]
            pixels = image[y, left + ja:left + jb]
            if channels == 3:
                for j in range(jb - ja):
                    b, g, r = pixels[j, 0], pixels[j, 1], pixels[j, 2]
                    inside[j] = lut[np.int64(max(b, max(g, r))) * 256 + np.int64(min(b, min(g, r)))]
            else:
                for j in range(jb - ja):
                    inside[j] = np.float64(pixels[j, 0])
        n_rows, n_cols = rows + 2, cols + 2          # smoothed pixels: the counted ones and a 1-pixel ring
        for s in range(radii.size):
            radius = radii[s]
            offset = radius_max - radius
            out = smooth[s]
            if radius == 0:
                for i in range(n_rows):
                    for j in range(n_cols):
                        out[i, j] = canvas[radius_max + i, radius_max + j]
                continue
            # Every index below is a loop variable into a slice: numba then emits no negative-index
            # wraparound and LLVM vectorises the loops (shifted indices such as src[offset + j] kept the
            # passes scalar, 1.7 times slower). Four taps per sweep, added one after the other as in the
            # reference, load and store the partial sums a quarter as often (30 % faster).
            span = n_cols + 2 * radius
            n_taps = 2 * radius + 1
            for i in range(n_rows):
                row = vertical[:span]
                src = canvas[offset + i, offset:offset + span]
                k = taps[s, 0]
                for j in range(span):
                    row[j] = src[j] * k
                d = 1
                while d + 4 <= n_taps:
                    a0 = canvas[offset + i + d, offset:offset + span]
                    a1 = canvas[offset + i + d + 1, offset:offset + span]
                    a2 = canvas[offset + i + d + 2, offset:offset + span]
                    a3 = canvas[offset + i + d + 3, offset:offset + span]
                    k0, k1, k2, k3 = taps[s, d], taps[s, d + 1], taps[s, d + 2], taps[s, d + 3]
                    for j in range(span):
                        row[j] = (((row[j] + a0[j] * k0) + a1[j] * k1) + a2[j] * k2) + a3[j] * k3
                    d += 4
                while d < n_taps:
                    src = canvas[offset + i + d, offset:offset + span]
                    k = taps[s, d]
                    for j in range(span):
                        row[j] = row[j] + src[j] * k
                    d += 1
                dst = out[i, :n_cols]
                k = taps[s, 0]
                for j in range(n_cols):
                    dst[j] = row[j] * k
                d = 1
                while d + 4 <= n_taps:
                    a0, a1 = row[d:d + n_cols], row[d + 1:d + 1 + n_cols]
                    a2, a3 = row[d + 2:d + 2 + n_cols], row[d + 3:d + 3 + n_cols]
                    k0, k1, k2, k3 = taps[s, d], taps[s, d + 1], taps[s, d + 2], taps[s, d + 3]
                    for j in range(n_cols):
                        dst[j] = (((dst[j] + a0[j] * k0) + a1[j] * k1) + a2[j] * k2) + a3[j] * k3
                    d += 4
                while d < n_taps:
                    shifted = row[d:d + n_cols]
                    k = taps[s, d]
                    for j in range(n_cols):
                        dst[j] = dst[j] + shifted[j] * k
                    d += 1
            # The smoothed image is zero outside the image (the derivatives' zero padding); nothing to do
            # unless the counted pixels come within one pixel of the image edge.
            ia, ib = max(1 - r0, 0), min(max(height - r0 + 1, 0), n_rows)
            xa, xb = max(1 - c0, 0), min(max(width - c0 + 1, 0), n_cols)
            for i in range(n_rows):
                if i < ia or i >= ib:
                    out[i, :] = 0.0
                else:
                    out[i, :xa] = 0.0
                    out[i, xb:] = 0.0
        values = vertical[:cols]                  # the vertical pass is done: its row is free
        n_filters = kinds.size
        for i in range(rows):
            key = keys[i]
            for f in range(n_filters - 1, -1, -1):
                sm = smooth[scale_of[f]]
                # Row above, this row and row below, each from 0, 1 or 2 columns to the left.
                up0, up1, up2 = sm[i, :cols], sm[i, 1:cols + 1], sm[i, 2:cols + 2]
                mid0, mid1, mid2 = sm[i + 1, :cols], sm[i + 1, 1:cols + 1], sm[i + 1, 2:cols + 2]
                down0, down1, down2 = sm[i + 2, :cols], sm[i + 2, 1:cols + 1], sm[i + 2, 2:cols + 2]
                kind = kinds[f]
                if kind == 0:
                    for j in range(cols):
                        values[j] = mid1[j]
                elif kind == 1:
                    for j in range(cols):
                        values[j] = (mid2[j] - mid0[j]) * 0.5
                elif kind == 2:
                    for j in range(cols):
                        values[j] = (down1[j] - up1[j]) * 0.5
                elif kind == 3:
                    for j in range(cols):
                        values[j] = (mid0[j] - mid1[j] * 2.0) + mid2[j]
                elif kind == 4:
                    for j in range(cols):
                        values[j] = ((down2[j] - down0[j]) * 0.5 - (up2[j] - up0[j]) * 0.5) * 0.5
                else:
                    for j in range(cols):
                        values[j] = (up1[j] - mid1[j] * 2.0) + down1[j]
                a, b, c, e = m1[f], s1[f], m2[f], dv[f]
                for j in range(cols):
                    values[j] = ((values[j] * a) - b) * c
                if e != 1.0:            # x / 1 == x exactly: skip the slow division where it is folded
                    for j in range(cols):
                        values[j] = values[j] / e
                if f == n_filters - 1:
                    for j in range(cols):
                        key[j] = np.int64(values[j])
                else:
                    n_bins = bins[f]
                    for j in range(cols):
                        key[j] = key[j] * n_bins + np.int64(values[j])
