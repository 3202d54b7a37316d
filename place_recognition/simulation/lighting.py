"""Light in the simulated office: three conditions that differ physically, not by a gain.

* cloudy: a bright, uniform overcast sky through the windows (soft light falling off into the room),
  some room lamps on;
* sunny: a clear, dimmer sky plus direct sun through the windows: sharp, very bright patches on floors,
  desks and walls (they over-expose), and the light they bounce brightens the sunlit rooms;
* night: black windows (the yard's lamps and a few lit windows outside), every ceiling lamp on.

Lamps (ceiling panels, downward Lambertian emitters) and sky (each window a few area patches) are baked
once per run into per-face light maps with shadows; the sun is evaluated per pixel, with its shadows, so
its patches keep sharp edges. Inter-reflection is a per-room ambient term from the light the room
receives. Irradiance is in arbitrary units: an office lamp gives about 1 on a desk below it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from place_recognition.simulation.building import CEILING, Room, Window
from place_recognition.simulation.geometry import FACE_AXIS, FACE_SIGN, Scene, segment_blocked

LIGHTINGS = ('cloudy', 'sunny', 'night')
LIGHTMAP_CELL = 0.12            # metres per light-map cell
MAX_CELLS = 96


@dataclass(frozen=True)
class Lighting:
    """A lighting condition and what it implies for lamps, screens, sky and sun."""

    name: str
    sky: tuple[float, float, float]          # radiance of the sky seen through a window (RGB)
    outside: float                            # emission scale of the outdoor backdrop
    sun: float                                # irradiance of direct sun (0: none)
    sun_colour: tuple[float, float, float] = (1.0, 0.93, 0.82)
    lamp: float = 3.2                         # intensity of one ceiling panel
    lamp_colour: tuple[float, float, float] = (1.0, 0.95, 0.86)
    p_lamps: float = 1.0                      # probability that the lamps of a labelled (or entered) room are on
    p_screens: float = 0.6

    def lamps_on(self, room: Room, rng: np.random.Generator) -> bool:
        if room.name in ('corridor', 'printer_area'):
            return True                       # no daylight reaches the corridor: always lit
        lit_like_a_place = room.labelled or room.entered
        return bool(rng.random() < (self.p_lamps if lit_like_a_place else 0.5 * self.p_lamps))

    def screens_on(self, rng: np.random.Generator) -> bool:
        return bool(rng.random() < self.p_screens)


CONDITIONS = {
    'cloudy': Lighting('cloudy', sky=(3.6, 3.8, 4.2), outside=5.0, sun=0.0, p_lamps=0.85),
    'sunny': Lighting('sunny', sky=(1.8, 2.1, 2.9), outside=8.0, sun=40.0, p_lamps=0.15, p_screens=0.5),
    'night': Lighting('night', sky=(0.0, 0.0, 0.0), outside=0.8, sun=0.0, lamp=2.6, p_lamps=1.0, p_screens=0.7),
}


def condition(name: str) -> Lighting:
    if name not in CONDITIONS:
        raise ValueError(f"unknown lighting {name!r} (expected one of {', '.join(LIGHTINGS)})")
    return CONDITIONS[name]


def sun_direction(rng: np.random.Generator) -> np.ndarray:
    """Unit vector towards the sun: in through the north and east windows, 30-40 degrees up."""
    az = np.radians(rng.uniform(48, 68))
    el = np.radians(rng.uniform(30, 40))
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


# ---------------------------------------------------------------------- light sources of a room
@dataclass
class RoomLights:
    lamp_pos: np.ndarray          # (k, 3)
    lamp_rgb: np.ndarray          # (k, 3) intensity x colour
    sky_pos: np.ndarray           # (j, 3) window patch centres
    sky_normal: np.ndarray        # (j, 3) into the room
    sky_rgb: np.ndarray           # (j, 3) radiance x patch area
    windows: list[Window]
    occluders: tuple[np.ndarray, np.ndarray, np.ndarray]   # box, cylinder, sphere indices near the room


def room_lights(room: Room, lighting: Lighting, scene: Scene) -> RoomLights:
    lamps = np.array([(x, y, CEILING - 0.04) for x, y in room.lamps], np.float64).reshape(-1, 3)
    on = 1.0 if room.lamps_on else 0.0
    lamp_rgb = np.tile(np.asarray(lighting.lamp_colour) * lighting.lamp * on, (len(lamps), 1))
    pos, nrm, rgb = [], [], []
    for w in room.windows:
        p, area = w.patches()
        pos.append(p)
        nrm.append(np.tile(w.inward, (len(p), 1)))
        rgb.append(np.tile(np.asarray(lighting.sky) * area, (len(p), 1)))
    cat = (lambda a: np.concatenate(a) if a else np.zeros((0, 3)))
    return RoomLights(lamps, lamp_rgb, cat(pos), cat(nrm), cat(rgb), list(room.windows), _occluders_near(room, scene))


def _occluders_near(room: Room, scene: Scene, margin: float = 0.15):
    x0, x1, y0, y1 = room.x0 - margin, room.x1 + margin, room.y0 - margin, room.y1 + margin
    reach = np.hypot(scene.box_h[:, 0], scene.box_h[:, 1])
    bx = scene.box_c[:, 0]
    by = scene.box_c[:, 1]
    # boxes bigger than the room (whole walls of the floor) count when they overlap it
    boxes = np.flatnonzero(scene.box_occ & (bx + reach > x0) & (bx - reach < x1) & (by + reach > y0) & (by - reach < y1)
                           & (scene.box_c[:, 2] - scene.box_h[:, 2] < CEILING - 0.01))
    cx, cy, r = scene.cyl[:, 0], scene.cyl[:, 1], scene.cyl[:, 2]
    cyls = np.flatnonzero(scene.cyl_occ & (cx + r > x0) & (cx - r < x1) & (cy + r > y0) & (cy - r < y1))
    sx, sy, sr = scene.sph[:, 0], scene.sph[:, 1], scene.sph[:, 3]
    sphs = np.flatnonzero(scene.sph_occ & (sx + sr > x0) & (sx - sr < x1) & (sy + sr > y0) & (sy - sr < y1))
    return boxes, cyls, sphs


# ---------------------------------------------------------------------- shadow cube maps
SHADOW_MAP = 96                 # pixels per cube face (90 degrees)
_CUBE = [np.array(rows, np.float64) for rows in (
    [(0, -1, 0), (0, 0, 1), (1, 0, 0)], [(0, 1, 0), (0, 0, 1), (-1, 0, 0)],      # +x, -x (right, up, forward)
    [(1, 0, 0), (0, 0, 1), (0, 1, 0)], [(-1, 0, 0), (0, 0, 1), (0, -1, 0)],      # +y, -y
    [(-1, 0, 0), (0, 1, 0), (0, 0, 1)], [(1, 0, 0), (0, 1, 0), (0, 0, -1)])]     # +z, -z


@dataclass
class ShadowCube:
    """Distance to the nearest occluder along each direction from a light (cube map faces facing its
    hemisphere; the face behind the emitter is not needed)."""

    origin: np.ndarray
    depth: list[np.ndarray | None]

    @classmethod
    def render(cls, occluders: Scene, origin: np.ndarray, axis: np.ndarray, size: int = SHADOW_MAP) -> ShadowCube:
        from place_recognition.simulation.geometry import cast_camera
        j, i = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
        f = size / 2
        cam = np.stack([(j - f) / f, -(i - f) / f, np.ones_like(j)])
        cam /= np.linalg.norm(cam, axis=0, keepdims=True)
        depth: list[np.ndarray | None] = []
        for basis in _CUBE:
            if basis[2] @ axis < -0.5:
                depth.append(None)
                continue
            dirs = np.tensordot(basis.T, cam, axes=1)
            depth.append(cast_camera(occluders, origin, dirs, basis, (f, f), (f, f), far=40.0).t)
        return cls(np.asarray(origin, np.float64), depth)

    def visibility(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Fraction (0..1) of a 3 x 3 neighbourhood of shadow-map pixels that see each point (soft edges)."""
        v = points - self.origin
        dist = np.linalg.norm(v, axis=1)
        size = next(d.shape[0] for d in self.depth if d is not None)
        f = size / 2
        comps = np.stack([v @ b[2] for b in _CUBE], axis=1)
        face = np.argmax(comps, axis=1)
        out = np.zeros(len(points))
        cos = np.abs(np.einsum('ij,ij->i', normals, -v / np.maximum(dist, 1e-9)[:, None]))
        bias = 0.02 + 2.5 * dist / size / np.maximum(cos, 0.2)
        for k, basis in enumerate(_CUBE):
            sel = np.flatnonzero(face == k)
            if len(sel) == 0 or self.depth[k] is None:
                continue
            fz = comps[sel, k]
            col = f + f * (v[sel] @ basis[0]) / fz - 0.5
            row = f - f * (v[sel] @ basis[1]) / fz - 0.5
            lit = np.zeros(len(sel))
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    r = np.clip(np.round(row + dr).astype(np.int64), 0, size - 1)
                    c = np.clip(np.round(col + dc).astype(np.int64), 0, size - 1)
                    lit += dist[sel] <= self.depth[k][r, c] + bias[sel]
            out[sel] = lit / 9.0
        return out


def direct_light(points: np.ndarray, normals: np.ndarray, lights: RoomLights,
                 occluders: Scene | None = None) -> np.ndarray:
    """(n, 3) irradiance from a room's lamps and sky at surface points; shadowed (soft shadow maps from each
    lamp and each window centre) when the occluder scene is given."""
    out = np.zeros((len(points), 3))
    if len(points) == 0:
        return out
    window_vis: dict[int, np.ndarray] = {}
    patch_window = np.repeat(np.arange(len(lights.windows)), [len(w.patches()[0]) for w in lights.windows]) \
        if lights.windows else np.zeros(0, np.int64)
    for kind, positions, axes, rgbs, soft in (
            ('lamp', lights.lamp_pos, np.tile([0.0, 0.0, -1.0], (len(lights.lamp_pos), 1)), lights.lamp_rgb, 0.05),
            ('sky', lights.sky_pos, lights.sky_normal, lights.sky_rgb, 0.25)):
        for k in range(len(positions)):
            pos, axis, rgb = positions[k], axes[k], rgbs[k]
            if rgb.max() <= 0:
                continue
            v = pos[None, :] - points
            d2 = np.einsum('ij,ij->i', v, v)
            to_light = v / np.sqrt(d2)[:, None]
            w = np.clip(np.einsum('ij,ij->i', normals, to_light), 0, None) * np.clip(-(to_light @ axis), 0, None) \
                / np.maximum(d2, soft)
            if occluders is not None:
                if kind == 'lamp':
                    cube = ShadowCube.render(occluders, pos - axis * 0.03, axis)
                    w = w * cube.visibility(points, normals)
                else:
                    win = int(patch_window[k])
                    if win not in window_vis:
                        wdw = lights.windows[win]
                        centre = wdw.patches(1, 1)[0][0] + np.asarray(wdw.inward) * 0.12
                        window_vis[win] = ShadowCube.render(occluders, centre, np.asarray(wdw.inward, float)) \
                            .visibility(points, normals)
                    w = w * window_vis[win]
            out += w[:, None] * rgb[None, :]
    return out


def sun_light(points: np.ndarray, normals: np.ndarray, sun: np.ndarray, strength: float, lights: RoomLights,
              scene: Scene) -> np.ndarray:
    """(n,) direct-sun irradiance factor (strength x cos) at points of one room: the ray to the sun must
    leave through one of the room's windows and meet no occluder on the way."""
    out = np.zeros(len(points))
    if strength <= 0 or not lights.windows or len(points) == 0:
        return out
    cos = normals @ sun
    cand = np.flatnonzero(cos > 0)
    if len(cand) == 0:
        return out
    p = points[cand]
    through = np.zeros(len(cand), bool)
    exit_point = np.zeros_like(p)
    for w in lights.windows:
        k = 1 if w.axis == 'x' else 0
        if sun[k] == 0 or np.sign(sun[k]) == np.sign(w.inward[k]):
            continue                       # the sun is on the room side of this window
        s = (w.pos - p[:, k]) / sun[k]
        q = p + s[:, None] * sun[None, :]
        along = q[:, 0] if w.axis == 'x' else q[:, 1]
        inside = (s > 0) & (along > w.a0) & (along < w.a1) & (q[:, 2] > w.z0) & (q[:, 2] < w.z1)
        through |= inside
        exit_point[inside] = q[inside]
    idx = np.flatnonzero(through)
    if len(idx):
        start = p[idx] + normals[cand[idx]] * 0.01
        blocked = segment_blocked(scene, start, exit_point[idx] + sun * 0.3, *lights.occluders)
        lit = idx[~blocked]
        out[cand[lit]] = strength * cos[cand[lit]]
    return out


# ---------------------------------------------------------------------- light maps
@dataclass
class LightMaps:
    """Baked irradiance of every box face: cells of about LIGHTMAP_CELL metres, bilinear lookups."""

    texels: np.ndarray            # (N, 3) float32
    offset: np.ndarray            # (n_boxes, 6)
    nu: np.ndarray                # (n_boxes, 6) cells along the face's first tangent axis
    nv: np.ndarray
    ambient: np.ndarray           # (n_rooms, 3)

    def lookup(self, box: np.ndarray, face: np.ndarray, fu: np.ndarray, fv: np.ndarray) -> np.ndarray:
        """Irradiance at face coordinates fu, fv in [0, 1] (along the face's tangent axes)."""
        nu, nv = self.nu[box, face], self.nv[box, face]
        base = self.offset[box, face]
        x = np.maximum(fu * nu - 0.5, 0.0)
        y = np.maximum(fv * nv - 0.5, 0.0)
        x0, y0 = x.astype(np.int64), y.astype(np.int64)           # floor: x, y >= 0
        ax, ay = (x - x0).astype(np.float32)[:, None], (y - y0).astype(np.float32)[:, None]
        x0, y0 = np.minimum(x0, nu - 1), np.minimum(y0, nv - 1)
        dx = (x0 + 1 < nu).astype(np.int64)
        row0 = base + y0 * nu + x0
        row1 = row0 + nu * (y0 + 1 < nv)
        t = self.texels
        a, b = t[row0], t[row0 + dx]
        top = a + (b - a) * ax
        a, b = t[row1], t[row1 + dx]
        bottom = a + (b - a) * ax
        return top + (bottom - top) * ay


TANGENTS = {0: (1, 2), 1: (0, 2), 2: (0, 1)}     # face axis -> (u axis, v axis) in the box frame


def face_frame(scene: Scene, i: int, face: int, fu: np.ndarray, fv: np.ndarray):
    """World points and normal of face `face` of box i at face coordinates fu, fv in [0, 1]."""
    a = FACE_AXIS[face]
    ua, va = TANGENTS[a]
    h = scene.box_h[i]
    local = np.zeros((len(fu), 3))
    local[:, a] = FACE_SIGN[face] * h[a]
    local[:, ua] = (fu * 2 - 1) * h[ua]
    local[:, va] = (fv * 2 - 1) * h[va]
    c, s = scene.box_rot[i]
    world = np.empty_like(local)
    world[:, 0] = c * local[:, 0] - s * local[:, 1] + scene.box_c[i, 0]
    world[:, 1] = s * local[:, 0] + c * local[:, 1] + scene.box_c[i, 1]
    world[:, 2] = local[:, 2] + scene.box_c[i, 2]
    n_local = np.zeros(3)
    n_local[a] = FACE_SIGN[face]
    normal = np.array([c * n_local[0] - s * n_local[1], s * n_local[0] + c * n_local[1], n_local[2]])
    return world, normal


def bake(scene: Scene, room_list: list[Room], lighting: Lighting, lit: np.ndarray,
         sun: np.ndarray | None = None) -> LightMaps:
    """Light maps of every lit box face: lamps and sky with shadows, plus the per-room ambient."""
    from place_recognition.simulation.building import room_at
    n = len(scene.box_c)
    nu = np.ones((n, 6), np.int64)
    nv = np.ones((n, 6), np.int64)
    for f in range(6):
        ua, va = TANGENTS[FACE_AXIS[f]]
        nu[:, f] = np.clip(np.ceil(2 * scene.box_h[:, ua] / LIGHTMAP_CELL), 1, MAX_CELLS)
        nv[:, f] = np.clip(np.ceil(2 * scene.box_h[:, va] / LIGHTMAP_CELL), 1, MAX_CELLS)
    nu[~lit] = 1
    nv[~lit] = 1
    sizes = (nu * nv).ravel()
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).reshape(n, 6)
    total = int(sizes.sum())
    points = np.zeros((total, 3))
    normals = np.zeros((total, 3))
    area = np.zeros(total)
    for i in np.flatnonzero(lit):
        for f in range(6):
            u_n, v_n = nu[i, f], nv[i, f]
            fu = (np.arange(u_n) + 0.5) / u_n
            fv = (np.arange(v_n) + 0.5) / v_n
            gu, gv = np.meshgrid(fu, fv)            # row = v, column = u: index v * nu + u
            world, normal = face_frame(scene, i, f, gu.ravel(), gv.ravel())
            sl = slice(offset[i, f], offset[i, f] + u_n * v_n)
            points[sl] = world
            normals[sl] = normal
            ua, va = TANGENTS[FACE_AXIS[f]]
            area[sl] = 4 * scene.box_h[i, ua] * scene.box_h[i, va] / (u_n * v_n)
    probe = points + normals * 0.02
    room_of = room_at(room_list, probe[:, 0], probe[:, 1])
    room_of[(probe[:, 2] < 0) | (probe[:, 2] > CEILING)] = -1
    valid = np.zeros(total, bool)
    for i in np.flatnonzero(lit):
        valid[offset[i, 0]:offset[i, 5] + nu[i, 5] * nv[i, 5]] = True
    room_of[~valid] = -1
    texels = np.zeros((total, 3))
    ambient = np.zeros((len(room_list), 3))
    occluders = scene.occluders()
    for r, room in enumerate(room_list):
        idx = np.flatnonzero(room_of == r)
        if len(idx) == 0:
            continue
        lights = room_lights(room, lighting, scene)
        texels[idx] = direct_light(points[idx], normals[idx], lights, occluders)
        weight = area[idx]
        bounce = (texels[idx] * weight[:, None]).sum(axis=0) / max(weight.sum(), 1e-9)
        if sun is not None and lighting.sun > 0:
            entering = sum((w.a1 - w.a0) * (w.z1 - w.z0) * max(0.0, -float(np.dot(sun, w.inward)))
                           for w in room.windows)
            bounce = bounce + lighting.sun * np.asarray(lighting.sun_colour) * entering / max(weight.sum(), 1e-9)
        ambient[r] = 0.45 * bounce + 0.02
    return LightMaps(texels.astype(np.float32), offset, nu, nv, ambient.astype(np.float32))
