"""Scene radiance for one camera pose: cast rays, look up material and light, add the sun.

Per frame: one vectorised ray cast (`geometry.cast_camera`), then for every pixel at once the hit
point, its face and normal, the albedo from the material's mip level for the pixel's footprint
(bilinear), the baked irradiance (light map + room ambient) or, for cylinders and spheres, the room's
lamps and sky evaluated directly, the direct sun with its shadows, and emission (lamps, screens, the
outdoor view).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from place_recognition.simulation.building import CEILING, Room, room_at
from place_recognition.simulation.camera import Intrinsics, camera_basis
from place_recognition.simulation.geometry import BOX, CYLINDER, SPHERE, Scene, cast_camera
from place_recognition.simulation.lighting import (
    Lighting,
    LightMaps,
    RoomLights,
    bake,
    direct_light,
    room_lights,
    sun_light,
)
from place_recognition.simulation.textures import MaterialTable

# sign of the texture's u axis per box face so that fit textures (posters, doors) read left to right
_U_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, 1.0, 1.0])


@dataclass
class World:
    """A furnished, lit building ready to render."""

    scene: Scene
    rooms: list[Room]
    lighting: Lighting
    materials: MaterialTable
    sun: np.ndarray | None
    lightmaps: LightMaps
    lights: list[RoomLights]

    @classmethod
    def build(cls, scene: Scene, room_list: list[Room], lighting: Lighting, materials: MaterialTable,
              sun: np.ndarray | None, lit: np.ndarray) -> World:
        maps = bake(scene, room_list, lighting, lit, sun)
        lights = [room_lights(r, lighting, scene) for r in room_list]
        return cls(scene, room_list, lighting, materials, sun, maps, lights)


class Renderer:
    """Renders linear-RGB radiance images of a `World` from camera poses."""

    def __init__(self, world: World, intrinsics: Intrinsics | None = None):
        self.world = world
        self.intr = intrinsics or Intrinsics()
        self._rays = self.intr.camera_rays()
        self._pixel_angle = 1.0 / self.intr.focal
        sc = world.scene
        self._box_table = np.concatenate([sc.box_c, sc.box_h, sc.box_rot, sc.box_emit[:, None]], axis=1)
        self._rooms = RoomRaster(world.rooms)
        self._ambient = np.vstack([np.zeros((1, 3), np.float32), world.lightmaps.ambient])

    def _cast(self, x, y, z, yaw, pitch, roll):
        basis = camera_basis(yaw, pitch, roll)
        dirs = np.tensordot(basis.T, self._rays, axes=1)          # (3, H, W) world directions
        origin = np.array([x, y, z], np.float64)
        hits = cast_camera(self.world.scene, origin, dirs, basis, (self.intr.focal, self.intr.focal), self.intr.centre)
        return origin, dirs, hits

    def surfaces(self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0) -> dict[str, np.ndarray]:
        """What each pixel sees: `kind` (geometry.BOX, CYLINDER, SPHERE; 0 nothing), primitive `index`, box
        `face` (0..5 as in geometry; -1 for other kinds) and `material` index, each (H, W)."""
        origin, dirs, hits = self._cast(x, y, z, yaw, pitch, 0.0)
        H, W = self.intr.height, self.intr.width
        kind, index = hits.kind.ravel(), hits.index.ravel()
        face = np.full(H * W, -1, np.int64)
        material = np.full(H * W, -1, np.int64)
        sel = np.flatnonzero(kind == BOX)
        p = origin + hits.t.ravel()[sel, None] * dirs.reshape(3, -1).T[sel]
        face[sel] = self._box_faces(index[sel], p)[0]
        material[sel] = self.world.scene.box_mat[index[sel], face[sel]]
        for k, mats in ((CYLINDER, self.world.scene.cyl_mat[:, 0]), (SPHERE, self.world.scene.sph_mat)):
            sel = np.flatnonzero(kind == k)
            material[sel] = mats[index[sel]]
        return {'kind': hits.kind, 'index': hits.index, 'face': face.reshape(H, W), 'material': material.reshape(H, W)}

    def radiance(self, x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
        """(H, W, 3) float32 radiance seen from (x, y, z) looking along yaw."""
        H, W = self.intr.height, self.intr.width
        origin, dirs, hits = self._cast(x, y, z, yaw, pitch, roll)
        out = np.zeros((H * W, 3), np.float32)
        t = hits.t.ravel()
        kind = hits.kind.ravel()
        index = hits.index.ravel()
        d = dirs.reshape(3, -1).T
        for k, shade in ((BOX, self._shade_boxes), (CYLINDER, self._shade_cylinders), (SPHERE, self._shade_spheres)):
            sel = np.flatnonzero(kind == k)
            if len(sel):
                p = origin + t[sel, None] * d[sel]
                out[sel] = shade(index[sel], p, d[sel], t[sel])
        return out.reshape(H, W, 3)

    # ------------------------------------------------------------------ per primitive kind
    def _mip(self, t: np.ndarray, cos: np.ndarray, texels_per_m: np.ndarray) -> np.ndarray:
        footprint = t * self._pixel_angle / np.maximum(np.abs(cos), 0.25)
        return np.maximum(np.round(np.log2(np.maximum(footprint * texels_per_m, 1e-6))), 0).astype(np.int64)

    def _albedo(self, mat, u_m, v_m, fu, fv, face_w, face_h, t, cos):
        """Albedo from tile (metres u_m, v_m) or fit (face coordinates fu, fv in [0, 1]) mapping."""
        m = self.world.materials
        fit = m.fit[mat]
        tex_w = m.width[mat, 0].astype(np.float64)
        size_u = np.where(fit, face_w, m.size[mat, 0])
        u = np.where(fit, fu, u_m / m.size[mat, 0])
        v = np.where(fit, 1.0 - fv, -v_m / m.size[mat, 1])
        level = self._mip(t, cos, tex_w / np.maximum(size_u, 1e-3))
        return m.sample(mat, u, v, level)

    def _light(self, p: np.ndarray, n: np.ndarray, baked: np.ndarray | None) -> np.ndarray:
        """Irradiance: baked (or direct, unshadowed) lamps and sky, room ambient, and the sun."""
        w = self.world
        probe = p + n * 0.02
        room = self._rooms.lookup(probe[:, 0], probe[:, 1])
        room[(probe[:, 2] < -0.01) | (probe[:, 2] > CEILING + 0.01)] = -1
        e = np.zeros((len(p), 3), np.float32) if baked is None else baked.astype(np.float32)
        e += self._ambient[room + 1]                        # row 0: outside every room, no ambient
        sunny = w.sun is not None and w.lighting.sun > 0
        if baked is not None and not sunny:
            return e
        order = np.argsort(room, kind='stable')
        bounds = np.searchsorted(room[order], np.arange(-1, len(w.rooms) + 1))
        for r in range(len(w.rooms)):
            sel = order[bounds[r + 1]:bounds[r + 2]]
            if len(sel) == 0:
                continue
            if baked is None:
                e[sel] += direct_light(p[sel], n[sel], w.lights[r]).astype(np.float32)
            if sunny and w.rooms[r].windows:
                s = sun_light(p[sel], n[sel], w.sun, w.lighting.sun, w.lights[r], w.scene)
                if s.any():
                    e[sel] += (s[:, None] * np.asarray(w.lighting.sun_colour)[None, :]).astype(np.float32)
        return e

    def _box_faces(self, idx, p):
        """Face hit on box idx at world points p, and the box-frame quantities shading needs."""
        g = self._box_table[idx]                        # cx cy cz hx hy hz cos sin emit
        rel = p - g[:, 0:3]
        c, s = g[:, 6], g[:, 7]
        lx, ly, lz = c * rel[:, 0] + s * rel[:, 1], c * rel[:, 1] - s * rel[:, 0], rel[:, 2]
        hx, hy, hz = g[:, 3], g[:, 4], g[:, 5]
        ax, ay, az = np.abs(lx) / hx, np.abs(ly) / hy, np.abs(lz) / hz
        axis = np.where(ax >= ay, np.where(ax >= az, 0, 2), np.where(ay >= az, 1, 2))
        coord = np.where(axis == 0, lx, np.where(axis == 1, ly, lz))
        face = 2 * axis + (coord > 0)
        return face, g, (c, s), (lx, ly, lz), (hx, hy, hz), axis, coord

    def _shade_boxes(self, idx, p, d, t):
        w = self.world
        face, g, (c, s), (lx, ly, lz), (hx, hy, hz), axis, coord = self._box_faces(idx, p)
        on_x, on_y, on_z = axis == 0, axis == 1, axis == 2
        sign = np.where(coord > 0, 1.0, -1.0)
        nlx, nly = on_x * sign, on_y * sign
        n = np.stack([c * nlx - s * nly, s * nlx + c * nly, on_z * sign], axis=1)
        # face tangent axes (see lighting.TANGENTS): x-faces (y, z), y-faces (x, z), z-faces (x, y)
        lu = np.where(on_x, ly, lx)
        lv = np.where(on_z, ly, lz)
        hu = np.where(on_x, hy, hx)
        hv = np.where(on_z, hy, hz)
        fu_lm = np.clip((lu / hu + 1) * 0.5, 0.0, 1.0)
        fv_lm = np.clip((lv / hv + 1) * 0.5, 0.0, 1.0)
        baked = w.lightmaps.lookup(idx, face, fu_lm, fv_lm)
        e = self._light(p, n, baked)
        usign = _U_SIGN[face]
        fu = np.where(usign > 0, fu_lm, 1 - fu_lm)
        u_m = usign * (lu + np.where(on_x, g[:, 1], g[:, 0]))
        v_m = np.where(on_z, -(lv + g[:, 1]), lv + g[:, 2])
        cos = np.einsum('ij,ij->i', n, d)
        mat = w.scene.box_mat[idx, face]
        albedo = self._albedo(mat, u_m, v_m, fu, fv_lm, 2 * hu, 2 * hv, t, cos)
        rad = albedo * e
        emit = g[:, 8] * w.materials.emissive[mat]
        lit = np.flatnonzero(emit > 0)
        if len(lit):
            rad[lit] += albedo[lit] * emit[lit, None].astype(np.float32)
        return rad

    def _shade_cylinders(self, idx, p, d, t):
        w = self.world
        cyl = w.scene.cyl[idx]
        rel = p[:, :2] - cyl[:, :2]
        top = np.abs(p[:, 2] - cyl[:, 4]) < 1e-6 * np.maximum(t, 1.0) + 1e-7
        bottom = np.abs(p[:, 2] - cyl[:, 3]) < 1e-6 * np.maximum(t, 1.0) + 1e-7
        side = ~(top | bottom)
        n = np.zeros_like(p)
        n[side, :2] = rel[side] / cyl[side, 2:3]
        n[top, 2] = 1.0
        n[bottom, 2] = -1.0
        mat = np.where(side, w.scene.cyl_mat[idx, 0], w.scene.cyl_mat[idx, 1])
        u_m = np.where(side, np.arctan2(rel[:, 1], rel[:, 0]) * cyl[:, 2], p[:, 0])
        v_m = np.where(side, p[:, 2], -p[:, 1])
        cos = np.einsum('ij,ij->i', n, d)
        zeros = np.zeros(len(idx))
        albedo = self._albedo(mat, u_m, v_m, zeros, zeros, np.ones(len(idx)), np.ones(len(idx)), t, cos)
        return albedo * self._light(p, n, None)

    def _shade_spheres(self, idx, p, d, t):
        w = self.world
        sph = w.scene.sph[idx]
        n = (p - sph[:, :3]) / sph[:, 3:4]
        mat = w.scene.sph_mat[idx]
        u_m = np.arctan2(n[:, 1], n[:, 0]) * sph[:, 3]
        v_m = p[:, 2]
        cos = np.einsum('ij,ij->i', n, d)
        zeros = np.zeros(len(idx))
        albedo = self._albedo(mat, u_m, v_m, zeros, zeros, np.ones(len(idx)), np.ones(len(idx)), t, cos)
        return albedo * self._light(p, n, None)


class RoomRaster:
    """Room index on a 2 cm grid of the floor plan: a constant-time `room_at` for shading."""

    CELL = 0.02

    def __init__(self, room_list: list[Room]):
        self.x0 = min(r.x0 for r in room_list) - 0.5
        self.y0 = min(r.y0 for r in room_list) - 0.5
        x1 = max(r.x1 for r in room_list) + 0.5
        y1 = max(r.y1 for r in room_list) + 0.5
        xs = self.x0 + (np.arange(int(np.ceil((x1 - self.x0) / self.CELL))) + 0.5) * self.CELL
        ys = self.y0 + (np.arange(int(np.ceil((y1 - self.y0) / self.CELL))) + 0.5) * self.CELL
        gx, gy = np.meshgrid(xs, ys)
        self.grid = room_at(room_list, gx, gy).astype(np.int16)

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix = np.clip(((x - self.x0) / self.CELL).astype(np.int64), 0, self.grid.shape[1] - 1)
        iy = np.clip(((y - self.y0) / self.CELL).astype(np.int64), 0, self.grid.shape[0] - 1)
        return self.grid[iy, ix].astype(np.int64)


def lit_boxes(scene: Scene, n_outdoor: int) -> np.ndarray:
    """Which boxes get light maps: all but the last `n_outdoor` (the outdoor backdrop is emissive only)."""
    lit = np.ones(len(scene.box_c), bool)
    if n_outdoor:
        lit[-n_outdoor:] = False
    return lit
