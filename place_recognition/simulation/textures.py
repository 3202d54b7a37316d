"""Procedural textures of the simulated office, and the material table the renderer samples.

Every surface has a material: an albedo texture (linear RGB in [0, 1]) with a mip pyramid, mapped
either by `tile` (repeats every `size` metres, in world coordinates, so a wall split into segments
has no seams) or `fit` (stretched over the face once: posters, doors, book shelves, screens), and an
optional emission (lamps, screens, the outdoor view). Textures are generated once per process from a
fixed seed: they belong to the building, not to a run, so every run sees the same posters and paint.

Shared elements (one paint, one door, one floor, one desk and chair model across rooms) make rooms
confusable the way offices are; room-specific posters, shelves, kitchen units and the printer tell
them apart.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

TEXTURE_SEED = 20070410          # the building's identity: same for every run
MIP_LEVELS = 6


@dataclass
class Material:
    name: str
    texture: np.ndarray          # (H, W, 3) float32 linear albedo
    mode: str = 'tile'           # 'tile' or 'fit'
    size: tuple[float, float] = (1.0, 1.0)   # metres covered by the texture (tile mode)
    emissive: bool = False
    specular: float = 0.0        # share of light reflected like a glossy floor (unused by fit materials)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _rgb(hex_or_tuple) -> np.ndarray:
    if isinstance(hex_or_tuple, str):
        h = hex_or_tuple.lstrip('#')
        return np.array([int(h[i:i + 2], 16) for i in (0, 2, 4)], np.float32) / 255.0
    return np.asarray(hex_or_tuple, np.float32)


def noise(shape: tuple[int, int], cells: int, rng: np.random.Generator, octaves: int = 3) -> np.ndarray:
    """Tileable value noise in about [-1, 1]: random grids upsampled (cubic) with wrap-around, summed over octaves."""
    h, w = shape
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        gh, gw = max(2, cells * 2 ** o * h // max(h, w)), max(2, cells * 2 ** o * w // max(h, w))
        grid = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
        pad = np.pad(grid, 2, mode='wrap')
        big = cv2.resize(pad, (w * (gw + 4) // gw, h * (gh + 4) // gh), interpolation=cv2.INTER_CUBIC)
        oy, ox = 2 * h // gh, 2 * w // gw
        out += amp * big[oy:oy + h, ox:ox + w]
        total += amp
        amp *= 0.5
    return out / total


def _canvas(h: int, w: int, colour) -> np.ndarray:
    return np.ones((h, w, 3), np.float32) * _rgb(colour)[None, None, :]


def _tint(img: np.ndarray, n: np.ndarray, amount: float) -> np.ndarray:
    return np.clip(img * (1.0 + amount * n[:, :, None]), 0, 1)


def _cv(colour) -> tuple[float, float, float]:
    """A colour as the tuple OpenCV drawing functions write into our RGB float images."""
    c = _rgb(colour)
    return float(c[0]), float(c[1]), float(c[2])


def _put_text(img: np.ndarray, strings, colour, scale: float, thickness: int = 1) -> None:
    """Anti-aliased text on a float RGB image: OpenCV draws text only on 8-bit images, so draw a mask
    and blend the colour through it. `strings` is a list of (text, (x, y)) pairs."""
    mask = np.zeros(img.shape[:2], np.uint8)
    for text, org in strings:
        cv2.putText(mask, text, (int(org[0]), int(org[1])), cv2.FONT_HERSHEY_SIMPLEX, scale, 255, thickness,
                    cv2.LINE_AA)
    a = (mask.astype(np.float32) / 255.0)[:, :, None]
    img *= 1 - a
    img += a * _rgb(colour)[None, None, :]


def _text_lines(img: np.ndarray, rng, box, colour='#202020', scale=0.35, lines=None, thickness=1) -> None:
    """Lines of random word-like strings (SIFT finds corners in text, as on real notices)."""
    x0, y0, x1, y1 = box
    letters = list('ABCDEFGHIKLMNOPRSTUVWabcdeghiklmnoprstuvwxyz0123456789')
    step = int(22 * scale / 0.5) + 2
    n = lines or max(1, (y1 - y0) // step)
    strings = []
    for k in range(n):
        y = y0 + (k + 1) * step
        if y > y1:
            break
        words = [''.join(rng.choice(letters, rng.integers(2, 8))) for _ in range(rng.integers(2, 6))]
        strings.append((' '.join(words), (x0, y)))
    _put_text(img, strings, colour, scale, thickness)


# ---------------------------------------------------------------------- generators (sRGB values, RGB order)
def paint(colour, rng, size=256) -> np.ndarray:
    img = _canvas(size, size, colour)
    img = _tint(img, noise((size, size), 4, rng, 3), 0.035)
    return _tint(img, rng.normal(0, 1, (size, size)).astype(np.float32), 0.012)


def ceiling_tiles(rng, size=256) -> np.ndarray:
    """Two by two 60 cm mineral tiles with fissures and the T-bar grid (texture covers 1.2 m)."""
    img = _tint(_canvas(size, size, '#e4e2dc'), noise((size, size), 16, rng, 2), 0.05)
    dots = rng.random((size, size)) < 0.03
    img[dots] *= 0.82
    bar = max(2, size // 48)
    for k in (0, size // 2):
        img[k:k + bar, :] = _rgb('#c8c8c4')
        img[:, k:k + bar] = _rgb('#c8c8c4')
    return img


def linoleum(colour, rng, size=512) -> np.ndarray:
    img = _tint(_canvas(size, size, colour), noise((size, size), 6, rng, 4), 0.10)
    flecks = rng.random((size, size)) < 0.02
    img[flecks] = img[flecks] * 0.7 + 0.3 * _rgb('#f0f0f0')
    # seams of the 2 m sheets and a few scuff marks
    img[:, :2] *= 0.8
    for _ in range(12):
        x, y = rng.integers(0, size, 2)
        cv2.ellipse(img, (int(x), int(y)), (int(rng.integers(8, 30)), int(rng.integers(1, 4))),
                    float(rng.uniform(0, 180)), 0, 360, tuple(float(v) for v in img[y, x] * 0.8), -1, cv2.LINE_AA)
    return img


def tiles(colours, grout, rng, n=4, size=256, jitter=0.05) -> np.ndarray:
    """n x n square tiles (colours alternate as a checker if two are given) with grout lines."""
    img = _canvas(size, size, grout)
    cell = size // n
    g = max(1, cell // 20)
    for i in range(n):
        for j in range(n):
            c = _rgb(colours[(i + j) % len(colours)]) * (1 + rng.uniform(-jitter, jitter))
            img[i * cell + g:(i + 1) * cell - g, j * cell + g:(j + 1) * cell - g] = c
    return _tint(img, noise((size, size), 8, rng, 2), 0.04)


def wood(colour, rng, size=256, rings=18.0) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    n = noise((size, size), 3, rng, 3)
    grain = np.sin(2 * np.pi * (xx * rings + 2.5 * n)) * 0.5 + 0.5
    img = _canvas(size, size, colour) * (0.82 + 0.18 * grain[:, :, None])
    return _tint(img, noise((size, size), 32, rng, 1), 0.04)


def fabric(colour, rng, size=128) -> np.ndarray:
    img = _tint(_canvas(size, size, colour), rng.normal(0, 1, (size, size)).astype(np.float32), 0.12)
    return _tint(img, noise((size, size), 8, rng, 2), 0.08)


def brushed(colour, rng, size=128) -> np.ndarray:
    n = cv2.resize(rng.normal(0, 1, (size, 8)).astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR)
    return _tint(_canvas(size, size, colour), n, 0.05)


def door(rng, size=(512, 256)) -> np.ndarray:
    """Birch-veneer door leaf, fit to the leaf (0.9 x 2.05 m), with a kick plate and a small window strip."""
    h, w = size
    img = wood('#c9a97c', rng, max(h, w), rings=9.0)[:h, :w].copy()
    img[int(h * 0.88):, :] = _rgb('#9a9a98')              # steel kick plate
    cv2.rectangle(img, (int(w * 0.30), int(h * 0.10)), (int(w * 0.40), int(h * 0.45)), _cv('#30383c'), -1)
    return img


def door_sign(number: str, rng, size=(64, 128)) -> np.ndarray:
    img = _canvas(size[0], size[1], '#f4f4f0')
    cv2.rectangle(img, (2, 2), (size[1] - 3, size[0] - 3), _cv('#3050a0'), 3)
    _put_text(img, [(number, (10, 42))], '#202020', 1.1, 2)
    return img


def poster(rng, palette, size=(384, 288), text=True) -> np.ndarray:
    """A poster: a coloured ground, a few big shapes, a headline and text lines."""
    h, w = size
    img = _canvas(h, w, palette[0])
    for _ in range(rng.integers(3, 7)):
        colour = _cv(palette[rng.integers(1, len(palette))])
        kind = rng.integers(0, 3)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, int(h * 0.7)))
        if kind == 0:
            cv2.circle(img, (x, y), int(rng.integers(15, w // 3)), colour, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(20, w // 2)), y + int(rng.integers(20, h // 3))), colour,
                          -1)
        else:
            pts = rng.integers(0, [w, int(h * 0.7)], (3, 2)).astype(np.int32)
            cv2.fillPoly(img, [pts], colour, cv2.LINE_AA)
    if text:
        cv2.rectangle(img, (0, int(h * 0.72)), (w, h), _cv('#f8f8f4'), -1)
        _text_lines(img, rng, (10, int(h * 0.70), w - 10, int(h * 0.80)), '#101010', 0.9, lines=1, thickness=2)
        _text_lines(img, rng, (10, int(h * 0.80), w - 10, h - 8), '#303030', 0.4)
    return img


def whiteboard(rng, size=(256, 384)) -> np.ndarray:
    h, w = size
    img = _canvas(h, w, '#f6f7f7')
    img = _tint(img, noise((h, w), 6, rng, 2), 0.02)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _cv('#a0a4a8'), 6)
    for _ in range(rng.integers(4, 9)):
        colour = _cv(['#1b3fa0', '#b02020', '#202020', '#207030'][rng.integers(0, 4)])
        pts = np.cumsum(rng.normal(0, 14, (rng.integers(4, 12), 2)), axis=0) + rng.integers(30, [w - 30, h - 30])
        cv2.polylines(img, [pts.astype(np.int32)], False, colour, 2, cv2.LINE_AA)
    _text_lines(img, rng, (20, 20, w - 40, h // 2), '#1b3fa0', 0.5, thickness=1)
    cv2.rectangle(img, (0, h - 10), (w - 1, h - 1), _cv('#8a8e92'), -1)
    return img


def notice_board(rng, size=(256, 384)) -> np.ndarray:
    h, w = size
    img = _tint(_canvas(h, w, '#b98a52'), rng.normal(0, 1, (h, w)).astype(np.float32), 0.15)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _cv('#6b4a2a'), 8)
    for _ in range(rng.integers(5, 10)):
        sw, sh = int(rng.integers(40, 90)), int(rng.integers(50, 110))
        x, y = int(rng.integers(10, w - sw - 10)), int(rng.integers(10, h - sh - 10))
        paper = ['#f8f8f4', '#f4f0a0', '#c8e0f8', '#f8d0d8'][rng.integers(0, 4)]
        cv2.rectangle(img, (x, y), (x + sw, y + sh), _cv(paper), -1)
        _text_lines(img, rng, (x + 4, y + 2, x + sw - 4, y + sh - 4), '#303030', 0.25)
        cv2.circle(img, (x + sw // 2, y + 5), 3, _cv(['#d02020', '#2040d0', '#20a040'][rng.integers(0, 3)]), -1)
    return img


def bookshelf(rng, size=(512, 256), shelves=5, fill=0.85) -> np.ndarray:
    """Front of a shelf unit: wooden carcass, `shelves` boards, rows of book spines and binders."""
    h, w = size
    img = wood('#b08a60', rng, max(h, w), 10)[:h, :w].copy()
    board = h // shelves
    spine_colours = ['#7a1f1f', '#1f3a7a', '#2f6a2f', '#d8c8a0', '#303030', '#a06020', '#60307a', '#e0e0d8',
                     '#c03030', '#2080a0']
    for s in range(shelves):
        top, bottom = s * board + 8, (s + 1) * board - 6
        img[top - 8:top] *= 0.55                      # shadow under the board above
        x = 8
        while x < w - 12:
            bw = int(rng.integers(6, 22))
            if rng.random() > fill:
                x += bw * 2
                continue
            bh = int((bottom - top) * rng.uniform(0.6, 0.98))
            colour = _rgb(spine_colours[rng.integers(0, len(spine_colours))]) * rng.uniform(0.8, 1.1)
            img[bottom - bh:bottom, x:min(x + bw, w - 8)] = np.clip(colour, 0, 1)
            if bw > 14 and rng.random() < 0.5:        # binder label
                cv2.rectangle(img, (x + 3, bottom - bh // 2 - 10), (x + bw - 4, bottom - bh // 2 + 10),
                              _cv('#f0f0e8'), -1)
            x += bw + 1
        img[bottom:bottom + 6] = _rgb('#8a6a48')
    img[:, :8] = _rgb('#8a6a48')
    img[:, -8:] = _rgb('#8a6a48')
    return img


def drawers(colour, rng, rows=3, cols=1, size=(256, 256), handle='#404040') -> np.ndarray:
    h, w = size
    img = brushed(colour, rng, max(h, w))[:h, :w].copy()
    for r in range(rows):
        for c in range(cols):
            y0, y1 = r * h // rows, (r + 1) * h // rows
            x0, x1 = c * w // cols, (c + 1) * w // cols
            cv2.rectangle(img, (x0 + 2, y0 + 2), (x1 - 3, y1 - 3), _cv('#505050'), 2)
            cy = y0 + (y1 - y0) // 5 if rows > 1 else (y0 + y1) // 2
            cv2.rectangle(img, ((x0 + x1) // 2 - w // (6 * cols), cy - 3), ((x0 + x1) // 2 + w // (6 * cols), cy + 3),
                          _cv(handle), -1)
    return img


def fridge(rng, size=(512, 192)) -> np.ndarray:
    h, w = size
    img = _tint(_canvas(h, w, '#ecece8'), noise((h, w), 4, rng, 2), 0.02)
    cv2.line(img, (0, int(h * 0.33)), (w, int(h * 0.33)), _cv('#9a9a96'), 3)
    cv2.rectangle(img, (w - 24, int(h * 0.18)), (w - 16, int(h * 0.30)), _cv('#707070'), -1)
    cv2.rectangle(img, (w - 24, int(h * 0.38)), (w - 16, int(h * 0.60)), _cv('#707070'), -1)
    for _ in range(6):                                   # notes and magnets
        x, y = int(rng.integers(10, w - 70)), int(rng.integers(int(h * 0.36), int(h * 0.8)))
        cv2.rectangle(img, (x, y), (x + 44, y + 56), _cv(['#f8f8f4', '#f4f0a0', '#c8e0f8'][rng.integers(0, 3)]), -1)
        _text_lines(img, rng, (x + 3, y, x + 40, y + 50), '#303030', 0.22)
    return img


def appliance(rng, body, panel, size=(128, 192), window=True) -> np.ndarray:
    h, w = size
    img = brushed(body, rng, max(h, w))[:h, :w].copy()
    if window:
        cv2.rectangle(img, (8, 10), (int(w * 0.68), h - 12), _cv('#151515'), -1)
    cv2.rectangle(img, (int(w * 0.74), 10), (w - 8, h - 12), _cv(panel), -1)
    for k in range(4):
        cv2.circle(img, (int(w * 0.86), 26 + k * (h - 40) // 4), 5, _cv('#d0d0d0'), -1)
    return img


def printer_front(rng, size=(256, 256), colour='#d8d8d2') -> np.ndarray:
    h, w = size
    img = brushed(colour, rng, max(h, w))[:h, :w].copy()
    for k, y in enumerate((0.45, 0.62, 0.79)):               # paper trays
        cv2.rectangle(img, (10, int(h * y)), (w - 10, int(h * (y + 0.15))), _cv('#9c9c98'), 2)
        cv2.rectangle(img, (w // 2 - 25, int(h * (y + 0.04))), (w // 2 + 25, int(h * (y + 0.08))), _cv('#505050'), -1)
    cv2.rectangle(img, (16, int(h * 0.08)), (int(w * 0.45), int(h * 0.3)), _cv('#2a3a4a'), -1)   # display
    _text_lines(img, rng, (20, int(h * 0.08), int(w * 0.44), int(h * 0.29)), '#80e0a0', 0.3)
    _put_text(img, [('MFP 4520', (int(w * 0.55), int(h * 0.2)))], '#404040', 0.6, 2)
    return img


def screen(rng, size=(128, 192)) -> np.ndarray:
    """A desktop: wallpaper, a few windows with text, a task bar."""
    h, w = size
    img = _canvas(h, w, ['#2a5a8a', '#3a6a4a', '#5a4a7a'][rng.integers(0, 3)])
    img = _tint(img, noise((h, w), 3, rng, 2), 0.2)
    for _ in range(rng.integers(1, 4)):
        x, y = int(rng.integers(0, w // 2)), int(rng.integers(0, h // 2))
        ww, hh = int(rng.integers(w // 3, w * 2 // 3)), int(rng.integers(h // 3, h * 2 // 3))
        cv2.rectangle(img, (x, y), (x + ww, y + hh), _cv('#f2f2f2'), -1)
        cv2.rectangle(img, (x, y), (x + ww, y + 10), _cv('#3060c0'), -1)
        _text_lines(img, rng, (x + 4, y + 10, x + ww - 4, y + hh - 2), '#202020', 0.25)
    img[h - 10:] = _rgb('#202428')
    return img


def keyboard(rng, size=(64, 256)) -> np.ndarray:
    h, w = size
    img = _canvas(h, w, '#2a2a2c')
    for r in range(5):
        for c in range(18):
            x0, y0 = 4 + c * (w - 8) // 18, 4 + r * (h - 8) // 5
            cv2.rectangle(img, (x0 + 1, y0 + 1), (x0 + (w - 8) // 18 - 2, y0 + (h - 8) // 5 - 2), _cv('#46464a'), -1)
    return img


def radiator(rng, size=(128, 256)) -> np.ndarray:
    h, w = size
    img = _canvas(h, w, '#eeeeea')
    for x in range(0, w, 8):
        img[:, x:x + 3] *= 0.72
    img[:6] *= 0.8
    return img


OUTSIDE_SPAN = (96.0, 26.0)       # metres covered by the outdoor backdrop (width, height from z = -1 m)
HORIZON_Z = 1.2                   # the yard's lawn meets the far buildings here (metres above the floor)


def window_view(rng, night: bool, size=(512, 1024)) -> np.ndarray:
    """The yard the windows look out on, painted on a backdrop 30 m away: sky, buildings with windows,
    trees, lawn (day albedo; at night the dark yard with lit windows and street lamps)."""
    h, w = size
    px_x, px_y = w / OUTSIDE_SPAN[0], h / OUTSIDE_SPAN[1]      # pixels per metre
    horizon = int(h - (HORIZON_Z + 1.0) * px_y)
    yy = np.linspace(0, 1, h, dtype=np.float32)[:, None]
    if night:
        img = np.zeros((h, w, 3), np.float32) + _rgb('#0a0c14') * (1.2 - yy)[:, :, None]
    else:
        sky = _rgb('#8ab0dc') * (1 - yy[:, :, None]) + _rgb('#dfe8f2') * yy[:, :, None]
        img = np.broadcast_to(sky, (h, w, 3)).copy()
        clouds = noise((h, w), 6, rng, 4)
        img = np.clip(img + 0.3 * np.maximum(clouds, 0)[:, :, None], 0, 1)
    x = 0
    while x < w:                                          # buildings across the yard, 8-16 m tall
        bw = int(rng.uniform(10, 26) * px_x)
        top = horizon - int(rng.uniform(8, 16) * px_y)
        colour = _rgb(['#b0a898', '#a8a8a8', '#c0b090', '#908880'][rng.integers(0, 4)])
        img[top:horizon, x:x + bw] = (colour * 0.05) if night else colour
        for wy in range(top + int(0.8 * px_y), horizon - int(1.6 * px_y), int(3.2 * px_y)):
            for wx in range(x + int(0.8 * px_x), x + bw - int(1.6 * px_x), int(2.6 * px_x)):
                lit = rng.random() < 0.3
                c = _rgb('#f0d890') * (1.0 if lit else 0.02) if night else _rgb('#40505c') * rng.uniform(0.7, 1.2)
                img[wy:wy + int(1.6 * px_y), wx:wx + int(1.4 * px_x)] = c
        x += bw + int(rng.uniform(2, 8) * px_x)
    lawn = _rgb('#4a7a3a') if not night else _rgb('#020402')
    img[horizon:] = lawn * (0.85 + 0.3 * noise((h - horizon, w), 20, rng, 2)[:, :, None])
    foliage = noise((h, w), 60, rng, 3)
    for _ in range(14):                                   # trees in front of the buildings
        cx, r = int(rng.integers(0, w)), rng.uniform(2.0, 4.0)
        cy = horizon - int(rng.uniform(2.5, 5.0) * px_y)
        mask = np.zeros((h, w), np.float32)
        cv2.ellipse(mask, (cx, cy), (int(r * px_x), int(r * px_y)), 0, 0, 360, 1.0, -1, cv2.LINE_AA)
        leaves = (0.55 + 0.45 * foliage)[:, :, None] * (_rgb('#2f5a26') if not night else _rgb('#010201'))
        img = img * (1 - mask[:, :, None]) + leaves * mask[:, :, None]
        trunk = _cv('#4a3a2a') if not night else (0.01, 0.01, 0.01)
        cv2.rectangle(img, (cx - int(0.2 * px_x), cy + int(r * px_y * 0.8)), (cx + int(0.2 * px_x), horizon), trunk, -1)
    if night:                                             # street lamps
        for _ in range(6):
            cx, cy = int(rng.integers(0, w)), horizon - int(rng.uniform(3, 4) * px_y)
            cv2.circle(img, (cx, cy), 5, _cv('#fff0c0'), -1, cv2.LINE_AA)
    return np.clip(img, 0, 1)


def lamp_panel(rng, size=(64, 192)) -> np.ndarray:
    h, w = size
    img = _canvas(h, w, '#f4f4f0')
    for x in range(0, w, 16):
        img[:, x:x + 2] = _rgb('#b0b0b0')
    img[:4], img[-4:], img[:, :4], img[:, -4:] = (_rgb('#c0c0c0'),) * 4
    return img


def shirt(colour, rng, stripes: bool, size=128) -> np.ndarray:
    img = fabric(colour, rng, size)
    if stripes:
        img[::12] *= 0.5
        img[1::12] *= 0.5
    return img


def clock(rng, size=128) -> np.ndarray:
    img = _canvas(size, size, '#f4f4f0')
    c = size // 2
    cv2.circle(img, (c, c), c - 3, _cv('#202020'), 5, cv2.LINE_AA)
    for k in range(12):
        a = 2 * np.pi * k / 12
        p0 = (int(c + (c - 14) * np.sin(a)), int(c - (c - 14) * np.cos(a)))
        p1 = (int(c + (c - 6) * np.sin(a)), int(c - (c - 6) * np.cos(a)))
        cv2.line(img, p0, p1, _cv('#202020'), 3, cv2.LINE_AA)
    for length, angle, width in ((0.5, rng.uniform(0, 2 * np.pi), 5), (0.8, rng.uniform(0, 2 * np.pi), 3)):
        cv2.line(img, (c, c), (int(c + length * c * np.sin(angle)), int(c - length * c * np.cos(angle))),
                 _cv('#101010'), width, cv2.LINE_AA)
    return img


def calendar(rng, size=(192, 128)) -> np.ndarray:
    h, w = size
    img = _canvas(h, w, '#f8f8f4')
    img[:h // 2] = poster(rng, ['#e0e8f0', '#3a6a9a', '#a04030', '#e0c040'], (h // 2, w), text=False)
    for r in range(5):
        for c in range(7):
            x0, y0 = 6 + c * (w - 12) // 7, h // 2 + 18 + r * (h // 2 - 24) // 5
            cv2.rectangle(img, (x0, y0), (x0 + (w - 12) // 7 - 3, y0 + (h // 2 - 24) // 5 - 3), _cv('#b0b0b0'), 1)
    _text_lines(img, rng, (6, h // 2, w - 6, h // 2 + 16), '#a02020', 0.35, lines=1)
    return img


def picture(rng, size=(192, 256)) -> np.ndarray:
    """A framed photograph-like picture: a landscape of colour fields and blobs."""
    h, w = size
    img = np.zeros((h, w, 3), np.float32)
    horizon = int(h * rng.uniform(0.35, 0.65))
    img[:horizon] = _rgb(['#8ab0dc', '#f0b070', '#c0d0e0'][rng.integers(0, 3)])
    img[horizon:] = _rgb(['#4a7a3a', '#2a5a8a', '#b09060'][rng.integers(0, 3)])
    img = _tint(img, noise((h, w), 8, rng, 4), 0.25)
    for _ in range(rng.integers(2, 6)):
        cv2.ellipse(img, (int(rng.integers(0, w)), int(rng.integers(horizon - 40, horizon + 20))),
                    (int(rng.integers(10, 60)), int(rng.integers(8, 40))), 0, 0, 360,
                    _cv(['#2f5a26', '#605040', '#d0d0c8', '#803020'][rng.integers(0, 4)]), -1, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _cv('#2a2018'), 10)
    return img


def grille(rng, size=64) -> np.ndarray:
    img = _canvas(size, size, '#d8d8d4')
    for k in range(4, size - 4, 6):
        img[k:k + 3, 4:-4] = _rgb('#707070')
    return img


def storage_rack(rng, size=(512, 384), shelves=4) -> np.ndarray:
    """Front of a steel storage rack: grey uprights and boards, cardboard and plastic boxes, paper reams."""
    h, w = size
    img = _tint(_canvas(h, w, '#3a3c40'), noise((h, w), 6, rng, 2), 0.1)
    board = h // shelves
    for s_ in range(shelves):
        top, bottom = s_ * board + 10, (s_ + 1) * board - 8
        x = 14
        while x < w - 20:
            bw = int(rng.integers(40, 110))
            if rng.random() < 0.12:
                x += bw
                continue
            bh = int((bottom - top) * rng.uniform(0.45, 0.95))
            colour = ['#b09060', '#a08050', '#c0a070', '#2050b0', '#d0d0c8', '#c04030', '#f0f0ea'][rng.integers(0, 7)]
            x1 = min(x + bw, w - 14)
            img[bottom - bh:bottom, x:x1] = _tint(_canvas(bh, x1 - x, colour), noise((bh, x1 - x), 3, rng, 2), 0.12)
            if rng.random() < 0.6:                    # a label on the box
                cv2.rectangle(img, (x + 8, bottom - bh + 8), (min(x + 48, x1 - 4), bottom - bh + 30), _cv('#f4f4ec'),
                              -1)
                _text_lines(img, rng, (x + 10, bottom - bh + 10, min(x + 46, x1 - 6), bottom - bh + 28), '#202020',
                            0.25)
            x = x1 + int(rng.integers(2, 10))
        img[bottom:bottom + 8] = _rgb('#9a9ca0')
        cv2.line(img, (0, bottom + 8), (w, bottom + 8), _cv('#202020'), 1)
    img[:, :12] = _rgb('#2a5aa0')                     # blue uprights with holes
    img[:, -12:] = _rgb('#2a5aa0')
    for y in range(6, h, 18):
        img[y:y + 6, 3:9] = _rgb('#101010')
        img[y:y + 6, -9:-3] = _rgb('#101010')
    return img


def projection(rng, size=(288, 384)) -> np.ndarray:
    """A projection screen showing a slide: title bar, a bar chart and bullet lines."""
    h, w = size
    img = _tint(_canvas(h, w, '#f4f4f2'), noise((h, w), 4, rng, 2), 0.02)
    cv2.rectangle(img, (20, 18), (w - 20, 58), _cv('#1f3a7a'), -1)
    _text_lines(img, rng, (30, 26, w - 40, 52), '#f0f0f0', 0.6, lines=1, thickness=2)
    base = int(h * 0.85)
    for k in range(6):
        bh = int(rng.integers(30, int(h * 0.5)))
        x = 30 + k * 34
        cv2.rectangle(img, (x, base - bh), (x + 24, base), _cv(['#c04020', '#2080a0', '#e0a020'][k % 3]), -1)
    cv2.line(img, (24, base), (240, base), _cv('#303030'), 2)
    _text_lines(img, rng, (250, 80, w - 20, h - 30), '#303030', 0.35)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _cv('#202020'), 4)
    return img


def city_map(rng, size=(256, 384)) -> np.ndarray:
    """A framed map: pale land, blue water, a grid of roads."""
    h, w = size
    img = _tint(_canvas(h, w, '#ece4cc'), noise((h, w), 5, rng, 3), 0.08)
    cv2.ellipse(img, (int(w * 0.7), int(h * 0.3)), (int(w * 0.3), int(h * 0.2)), 20, 0, 360, _cv('#8ab8e0'), -1)
    for _ in range(14):
        a = rng.integers(0, [w, h], 2)
        b = rng.integers(0, [w, h], 2)
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])),
                 _cv(['#e08a20', '#f8f8f0', '#c03030'][rng.integers(0, 3)]),
                 int(rng.integers(1, 5)), cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _cv('#303030'), 8)
    return img


# ---------------------------------------------------------------------- the material table
PERSON_COLOURS = ('#203a70', '#8a2020', '#2a2a2a', '#d8d0c0', '#3a6a3a', '#e08a20', '#6a6a70')
SKIN = ('#e0b090', '#b07850', '#6a4430')


def _materials() -> list[Material]:
    rng = np.random.default_rng(TEXTURE_SEED)
    m: list[Material] = []

    def add(name, srgb, mode='tile', size=(1.0, 1.0), emissive=False, specular=0.0):
        m.append(Material(name, srgb_to_linear(np.clip(srgb, 0, 1)), mode, size, emissive, specular))

    # shared building elements
    add('paint', paint('#e8e6de', rng), size=(1.5, 1.5))
    add('paint_kitchen', paint('#efe2b8', rng), size=(1.5, 1.5))
    add('paint_corridor', paint('#e2e2dc', rng), size=(1.5, 1.5))
    add('ceiling', ceiling_tiles(rng), size=(1.2, 1.2))
    add('floor', linoleum('#8e9290', rng), size=(2.0, 2.0), specular=0.06)
    add('floor_corridor', linoleum('#9a968a', rng), size=(2.0, 2.0), specular=0.08)
    add('floor_kitchen', tiles(['#c8b8a0', '#a89070'], '#8a8078', rng, n=4), size=(1.2, 1.2), specular=0.05)
    add('skirting', fabric('#3a3a3a', rng, 64), size=(0.5, 0.5))
    add('door', door(rng), mode='fit')
    add('door_frame', brushed('#8a8c8e', rng), size=(0.5, 0.5))
    add('handle', brushed('#c0c0c0', rng, 32), size=(0.1, 0.1))
    add('lamp', lamp_panel(rng), mode='fit', emissive=True)
    add('window_frame', brushed('#e8e8e6', rng, 64), size=(0.5, 0.5))
    add('sill', paint('#d0ccc4', rng, 128), size=(1.0, 1.0))
    add('radiator', radiator(rng), mode='fit')
    add('outside_day', window_view(rng, night=False), mode='fit', emissive=True)
    add('outside_night', window_view(rng, night=True), mode='fit', emissive=True)
    add('sky', _canvas(8, 8, '#8ab0dc'), size=(10.0, 10.0), emissive=True)
    add('ground', tiles(['#6a6a64', '#74746c'], '#5a5a54', rng, n=2), size=(2.0, 2.0), emissive=True)
    add('desk', paint('#d4d2cc', rng, 256), size=(1.0, 1.0))
    add('desk_edge', fabric('#5a5a5c', rng, 64), size=(0.5, 0.5))
    add('steel', brushed('#9a9ca0', rng), size=(0.5, 0.5))
    add('black', fabric('#202022', rng, 64), size=(0.5, 0.5))
    add('chair', fabric('#2a3a5a', rng), size=(0.3, 0.3))
    add('monitor', fabric('#1a1a1c', rng, 64), size=(0.5, 0.5))
    add('keyboard', keyboard(rng), mode='fit')
    add('cabinet', drawers('#b8bab8', rng), mode='fit')
    add('cabinet_side', brushed('#b8bab8', rng), size=(0.5, 0.5))
    add('bin', fabric('#3a4a5a', rng, 64), size=(0.5, 0.5))
    add('pot', fabric('#a0583a', rng, 64), size=(0.3, 0.3))
    add('leaves', tiles(['#2a5a22', '#3a6a2a', '#24481c', '#4a7a32'], '#1a3a14', rng, n=8, jitter=0.2),
        size=(0.25, 0.25))
    add('cardboard', fabric('#b09060', rng, 64), size=(0.5, 0.5))
    add('paper', paint('#f4f4f0', rng, 64), size=(0.3, 0.3))
    add('extinguisher', fabric('#b01818', rng, 32), size=(0.3, 0.3))
    add('exit_sign', door_sign('EXIT', rng), mode='fit', emissive=True)
    add('glass_dark', fabric('#101418', rng, 32), size=(0.5, 0.5))
    # room-specific elements
    add('bookshelf_a', bookshelf(rng), mode='fit')
    add('bookshelf_b', bookshelf(rng, fill=0.6), mode='fit')
    add('bookshelf_c', bookshelf(rng, shelves=4), mode='fit')
    add('binders', bookshelf(rng, shelves=3, fill=0.95), mode='fit')
    add('whiteboard', whiteboard(rng), mode='fit')
    add('whiteboard_b', whiteboard(rng), mode='fit')
    add('notice', notice_board(rng), mode='fit')
    add('notice_b', notice_board(rng), mode='fit')
    add('notice_c', notice_board(rng), mode='fit')
    palettes = [['#f0e8d8', '#c02020', '#202060', '#e0a020'], ['#203040', '#f0f0f0', '#40a0c0', '#f0c040'],
                ['#e8f0e0', '#208040', '#404040', '#a0c040'], ['#f8f0f0', '#a02060', '#2060a0', '#303030'],
                ['#101010', '#f0f0f0', '#f04020', '#20a0f0'], ['#f0f0e0', '#806040', '#405080', '#c0a060'],
                ['#e0e8f8', '#3050a0', '#f08020', '#202020'], ['#f8e8c8', '#c04020', '#208060', '#402010']]
    for k, pal in enumerate(palettes):
        add(f'poster_{k}', poster(rng, pal), mode='fit')
    for k, number in enumerate(('B3:14', 'B3:15', 'B3:16', 'B3:17', 'B3:18', 'B3:19', 'B3:20', 'B3:21', 'B3:22')):
        add(f'sign_{k}', door_sign(number, rng), mode='fit')
    add('kitchen_tiles', tiles(['#f2f2ee'], '#b8b8b0', rng, n=4), size=(0.6, 0.6), specular=0.1)
    add('kitchen_unit', drawers('#c84a2a', rng, rows=1, cols=2, handle='#d0d0d0'), mode='fit')
    add('kitchen_upper', drawers('#c84a2a', rng, rows=1, cols=2, handle='#d0d0d0'), mode='fit')
    add('countertop', fabric('#3a3634', rng, 128), size=(0.5, 0.5))
    add('fridge', fridge(rng), mode='fit')
    add('microwave', appliance(rng, '#e0e0dc', '#303030'), mode='fit')
    add('coffee', appliance(rng, '#202020', '#a0a0a0', window=False), mode='fit')
    add('table_top', paint('#f0efe8', rng, 128), size=(1.0, 1.0))
    add('kitchen_chair', fabric('#d06020', rng, 64), size=(0.3, 0.3))
    add('printer', printer_front(rng), mode='fit')
    add('printer_small', printer_front(rng, colour='#4a4c50'), mode='fit')
    add('printer_side', brushed('#d8d8d2', rng), size=(0.5, 0.5))
    add('recycle_blue', fabric('#2050b0', rng, 64), size=(0.3, 0.3))
    add('recycle_green', fabric('#208040', rng, 64), size=(0.3, 0.3))
    add('screen', screen(rng), mode='fit', emissive=True)
    add('screen_b', screen(rng), mode='fit', emissive=True)
    add('carpet_office', fabric('#6a6e74', rng, 256), size=(1.0, 1.0))
    add('clock', clock(rng), mode='fit')
    add('calendar', calendar(rng), mode='fit')
    add('calendar_b', calendar(rng), mode='fit')
    for k in range(5):
        add(f'picture_{k}', picture(rng), mode='fit')
    add('grille', grille(rng), mode='fit')
    add('switch', paint('#f0f0ec', rng, 16), size=(0.1, 0.1))
    for k, colour in enumerate(('#7a1f1f', '#1f3a7a', '#2f6a2f', '#d8c8a0', '#303030', '#a06020')):
        add(f'book_{k}', fabric(colour, rng, 32), size=(0.2, 0.2))
    add('mug', fabric('#e8e4dc', rng, 32), size=(0.1, 0.1))
    add('kettle', brushed('#b8b8bc', rng, 64), size=(0.2, 0.2))
    add('coat', fabric('#3a3a30', rng, 64), size=(0.3, 0.3))
    add('bag', fabric('#5a2a1a', rng, 64), size=(0.3, 0.3))
    # people
    for k, colour in enumerate(PERSON_COLOURS):
        add(f'shirt_{k}', shirt(colour, rng, stripes=k % 3 == 1), size=(0.4, 0.4))
        add(f'trousers_{k}', fabric(['#202840', '#303030', '#5a4a3a', '#40404a'][k % 4], rng, 64), size=(0.3, 0.3))
    for k, colour in enumerate(SKIN):
        add(f'skin_{k}', fabric(colour, rng, 32), size=(0.2, 0.2))
    add('hair', fabric('#2a1e14', rng, 32), size=(0.1, 0.1))
    # the rooms beyond the five places (furnished when a drive enters them): appended with their own
    # generator, so every material above keeps its texture and index
    rng = np.random.default_rng([TEXTURE_SEED, 2])
    add('chair_meeting', fabric('#8a2a2a', rng), size=(0.3, 0.3))
    add('chair_green', fabric('#2f5a3a', rng), size=(0.3, 0.3))
    add('table_meeting', wood('#a0724a', rng, 256, rings=14.0), size=(1.2, 1.2))
    add('projection', projection(rng), mode='fit')
    add('projector', brushed('#d0d0cc', rng, 64), size=(0.3, 0.3))
    add('whiteboard_c', whiteboard(rng), mode='fit')
    add('whiteboard_d', whiteboard(rng), mode='fit')
    for k, pal in enumerate((['#f8f0d0', '#205080', '#d04020', '#303030'], ['#202020', '#f0d020', '#f0f0f0', '#40a040'],
                             ['#e8e0f0', '#6040a0', '#40a0a0', '#f06080'])):
        add(f'poster_{8 + k}', poster(rng, pal), mode='fit')
    add('bookshelf_d', bookshelf(rng, shelves=6, fill=0.7), mode='fit')
    add('filing', drawers('#6a7a8a', rng, rows=4, cols=1), mode='fit')
    add('map', city_map(rng), mode='fit')
    add('sofa', fabric('#3a4a6a', rng, 128), size=(0.4, 0.4))
    add('rack', storage_rack(rng), mode='fit')
    add('rack_side', brushed('#2a5aa0', rng, 64), size=(0.5, 0.5))
    add('floor_concrete', tiles(['#8a8880', '#928f86'], '#6a6860', rng, n=2, jitter=0.03), size=(2.4, 2.4),
        specular=0.03)
    add('carpet_green', fabric('#4a5a48', rng, 256), size=(1.0, 1.0))
    add('bucket', fabric('#e0c020', rng, 32), size=(0.2, 0.2))
    return m


@dataclass
class MaterialTable:
    """All materials with their mip pyramids packed in one flat texel array for vectorised lookups."""

    materials: list[Material]
    texels: np.ndarray           # (N, 3) float32, every level of every material
    offset: np.ndarray           # (n_mat, MIP_LEVELS) int64 start of each level in `texels`
    width: np.ndarray            # (n_mat, MIP_LEVELS) int64
    height: np.ndarray
    fit: np.ndarray              # (n_mat,) bool
    size: np.ndarray             # (n_mat, 2) metres per texture (tile)
    emissive: np.ndarray         # (n_mat,) bool
    specular: np.ndarray         # (n_mat,) float32
    index: dict

    @classmethod
    def build(cls, materials: list[Material]) -> MaterialTable:
        chunks, offsets, widths, heights = [], [], [], []
        start = 0
        for mat in materials:
            level = mat.texture.astype(np.float32)
            o_row, w_row, h_row = [], [], []
            for _ in range(MIP_LEVELS):
                h, w = level.shape[:2]
                chunks.append(level.reshape(-1, 3))
                o_row.append(start)
                w_row.append(w)
                h_row.append(h)
                start += h * w
                if min(h, w) >= 2:
                    level = cv2.pyrDown(level, borderType=cv2.BORDER_WRAP if mat.mode == 'tile' else cv2.BORDER_REFLECT)
            offsets.append(o_row)
            widths.append(w_row)
            heights.append(h_row)
        return cls(materials, np.concatenate(chunks), np.array(offsets, np.int64), np.array(widths, np.int64),
                   np.array(heights, np.int64), np.array([m.mode == 'fit' for m in materials]),
                   np.array([m.size for m in materials], np.float64), np.array([m.emissive for m in materials]),
                   np.array([m.specular for m in materials], np.float32),
                   {m.name: i for i, m in enumerate(materials)})

    def sample(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray, level: np.ndarray) -> np.ndarray:
        """Bilinear albedo (n, 3) at texture coordinates u, v in [0, 1) (repeating for tile materials,
        clamped for fit ones; v = 0 is the top row) from mip level `level` (integers)."""
        lvl = np.clip(level, 0, MIP_LEVELS - 1)
        w, h = self.width[mat, lvl], self.height[mat, lvl]
        base = self.offset[mat, lvl]
        fit = self.fit[mat]
        # fit: clamp to the texture; tile: wrap (u, v taken modulo 1 first keeps the numbers small)
        u = np.where(fit, np.clip(u, 0.0, 1.0), u - np.floor(u))
        v = np.where(fit, np.clip(v, 0.0, 1.0), v - np.floor(v))
        x, y = u * w - 0.5, v * h - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0).astype(np.float32)[:, None], (y - y0).astype(np.float32)[:, None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        x1, y1 = x0 + 1, y0 + 1
        # x0 in -1..w-1 and x1 in 0..w: one wrap or clamp step each
        x0 = np.where(x0 < 0, np.where(fit, 0, w - 1), x0)
        y0 = np.where(y0 < 0, np.where(fit, 0, h - 1), y0)
        x1 = np.where(x1 >= w, np.where(fit, w - 1, 0), x1)
        y1 = np.where(y1 >= h, np.where(fit, h - 1, 0), y1)
        t = self.texels
        r0, r1 = base + y0 * w, base + y1 * w
        a, b = t[r0 + x0], t[r0 + x1]
        top = a + (b - a) * fx
        a, b = t[r1 + x0], t[r1 + x1]
        bottom = a + (b - a) * fx
        return top + (bottom - top) * fy


@lru_cache(maxsize=1)
def material_table() -> MaterialTable:
    """The building's materials (generated once per process)."""
    return MaterialTable.build(_materials())
