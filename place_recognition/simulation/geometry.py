"""Scene primitives and vectorised ray casting: boxes (with a yaw), vertical cylinders, spheres.

Everything in the simulated office is one of three primitives, so the renderer needs only three
ray-intersection routines, each a handful of NumPy operations on whole blocks of rays:

* rays from one origin (camera frames, and the shadow cube maps of the light bake): `cast_camera`
  projects each primitive's bounding corners to the screen and intersects only the rays inside that
  rectangle, front to back, and skips a primitive whose nearest point is farther than everything
  already drawn in its rectangle (walls hide the rooms behind them), so a frame costs about one pass
  over the pixels per visible surface;
* rays with one origin each (the per-pixel sun test): `segment_blocked` tests segments against a list
  of occluders.

Coordinates: metres, x east, y north, z up; the floor is z = 0. Box faces are numbered
0: -x, 1: +x, 2: -y, 3: +y, 4: -z (bottom), 5: +z (top) in the box's own (yawed) frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BOX, CYLINDER, SPHERE = 1, 2, 3
FACE_AXIS = np.array([0, 0, 1, 1, 2, 2])
FACE_SIGN = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)


@dataclass
class Box:
    """An oriented box: centre, half extents in its own frame, yaw about z (radians).

    `materials` is one material name or six (faces -x, +x, -y, +y, -z, +z); `emit` scales the
    emission of emissive materials (a lamp switched off has emit 0); `occluder` says whether it
    casts shadows in the light bake (the outdoor backdrop does not).
    """

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    materials: str | tuple[str, ...]
    yaw: float = 0.0
    emit: float = 0.0
    occluder: bool = True

    def face_materials(self) -> tuple[str, ...]:
        m = self.materials
        return (m,) * 6 if isinstance(m, str) else tuple(m)

    def footprint(self) -> np.ndarray:
        """(4, 2) corners of the box seen from above."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        hx, hy = self.half[0], self.half[1]
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center[:2])


@dataclass
class Cylinder:
    """A vertical cylinder from z0 to z1 (legs, bins, pots, people)."""

    x: float
    y: float
    radius: float
    z0: float
    z1: float
    material: str
    top: str | None = None
    occluder: bool = True


@dataclass
class Sphere:
    center: tuple[float, float, float]
    radius: float
    material: str
    occluder: bool = True


def box_from_bounds(lo, hi, materials, **kw) -> Box:
    """An axis-aligned box from its lower and upper corners."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Box(tuple((lo + hi) / 2), tuple(np.abs(hi - lo) / 2), materials, **kw)


@dataclass
class Scene:
    """Primitives packed into arrays (materials as indices into a material table)."""

    box_c: np.ndarray
    box_h: np.ndarray
    box_yaw: np.ndarray
    box_mat: np.ndarray            # (n, 6) material index per face
    box_emit: np.ndarray
    box_occ: np.ndarray
    cyl: np.ndarray                # (n, 5): x, y, r, z0, z1
    cyl_mat: np.ndarray            # (n, 2): side, top
    cyl_occ: np.ndarray
    sph: np.ndarray                # (n, 4): cx, cy, cz, r
    sph_mat: np.ndarray
    sph_occ: np.ndarray
    box_rot: np.ndarray = field(init=False)   # (n, 2): cos, sin of yaw

    def __post_init__(self) -> None:
        self.box_rot = np.stack([np.cos(self.box_yaw), np.sin(self.box_yaw)], axis=1)

    @classmethod
    def pack(cls, boxes: list[Box], cylinders: list[Cylinder], spheres: list[Sphere], material_index: dict) -> Scene:
        def mat(name: str) -> int:
            if name not in material_index:
                raise KeyError(f'unknown material {name!r}')
            return material_index[name]

        bc = np.array([b.center for b in boxes], np.float64).reshape(-1, 3)
        bh = np.array([b.half for b in boxes], np.float64).reshape(-1, 3)
        if np.any(bh <= 0):
            raise ValueError('boxes need positive half extents')
        return cls(
            box_c=bc, box_h=bh, box_yaw=np.array([b.yaw for b in boxes], np.float64),
            box_mat=np.array([[mat(m) for m in b.face_materials()] for b in boxes], np.int32).reshape(-1, 6),
            box_emit=np.array([b.emit for b in boxes], np.float32),
            box_occ=np.array([b.occluder for b in boxes], bool),
            cyl=np.array([[c.x, c.y, c.radius, c.z0, c.z1] for c in cylinders], np.float64).reshape(-1, 5),
            cyl_mat=np.array([[mat(c.material), mat(c.top or c.material)] for c in cylinders], np.int32).reshape(-1, 2),
            cyl_occ=np.array([c.occluder for c in cylinders], bool),
            sph=np.array([[*s.center, s.radius] for s in spheres], np.float64).reshape(-1, 4),
            sph_mat=np.array([mat(s.material) for s in spheres], np.int32),
            sph_occ=np.array([s.occluder for s in spheres], bool))

    def occluders(self) -> Scene:
        """The shadow casters only (for shadow maps)."""
        b, c, k = self.box_occ, self.cyl_occ, self.sph_occ
        return Scene(self.box_c[b], self.box_h[b], self.box_yaw[b], self.box_mat[b], self.box_emit[b], self.box_occ[b],
                     self.cyl[c], self.cyl_mat[c], self.cyl_occ[c], self.sph[k], self.sph_mat[k], self.sph_occ[k])

    # ------------------------------------------------------------------ helpers
    def to_local(self, i: int, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) in box i's frame."""
        c, s = self.box_rot[i]
        p = points - self.box_c[i]
        out = np.empty_like(p)
        out[..., 0] = c * p[..., 0] + s * p[..., 1]
        out[..., 1] = -s * p[..., 0] + c * p[..., 1]
        out[..., 2] = p[..., 2]
        return out

    def dirs_to_local(self, i: int, d: np.ndarray) -> np.ndarray:
        c, s = self.box_rot[i]
        out = np.empty_like(d)
        out[..., 0] = c * d[..., 0] + s * d[..., 1]
        out[..., 1] = -s * d[..., 0] + c * d[..., 1]
        out[..., 2] = d[..., 2]
        return out

    def box_corners(self) -> np.ndarray:
        """(n, 8, 3) world corners of every box."""
        local = _CORNERS[None, :, :] * self.box_h[:, None, :]
        c, s = self.box_rot[:, 0:1], self.box_rot[:, 1:2]
        world = np.empty_like(local)
        world[..., 0] = c * local[..., 0] - s * local[..., 1]
        world[..., 1] = s * local[..., 0] + c * local[..., 1]
        world[..., 2] = local[..., 2]
        return world + self.box_c[:, None, :]

    def cylinder_corners(self) -> np.ndarray:
        x, y, r, z0, z1 = (self.cyl[:, k:k + 1] for k in range(5))
        sx, sy, sz = _CORNERS[:, 0][None], _CORNERS[:, 1][None], _CORNERS[:, 2][None]
        return np.stack([x + sx * r, y + sy * r, np.where(sz < 0, z0, z1)], axis=-1)

    def sphere_corners(self) -> np.ndarray:
        return self.sph[:, None, :3] + _CORNERS[None] * self.sph[:, None, 3:4]


# ---------------------------------------------------------------------- ray / primitive tests
def _safe_inverse(d: np.ndarray) -> np.ndarray:
    with np.errstate(divide='ignore'):
        return 1.0 / np.where(d == 0.0, 1e-30, d)


def ray_box(o_local: np.ndarray, inv_d: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Entry distance of rays (origin o_local (3,) or (3, ...), inverse directions (3, ...)) into a box at
    the origin with half extents `half`; inf where missed or where the origin is inside."""
    shape = (3,) + (1,) * (inv_d.ndim - 1)
    o = o_local.reshape(shape) if o_local.ndim == 1 else o_local
    h = half.reshape(shape)
    t1 = (-h - o) * inv_d
    t2 = (h - o) * inv_d
    t_near = np.minimum(t1, t2).max(axis=0)
    t_far = np.maximum(t1, t2).min(axis=0)
    return np.where((t_near <= t_far) & (t_near > 1e-6), t_near, np.inf)


def ray_cylinder(o: np.ndarray, d: np.ndarray, cyl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, part) for rays o (3,) or (3, ...), d (3, ...) against a vertical cylinder; part 0 side, 1 top, 2 bottom."""
    x, y, r, z0, z1 = cyl
    shape = (3,) + (1,) * (d.ndim - 1)
    o = o.reshape(shape) if o.ndim == 1 else o
    ox, oy, oz = o[0] - x, o[1] - y, o[2]
    dx, dy, dz = d[0], d[1], d[2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    with np.errstate(invalid='ignore', divide='ignore'):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.where(a > 0, a, 1.0)
        z = oz + t_side * dz
        side_ok = (disc >= 0) & (a > 0) & (t_side > 1e-6) & (z >= z0) & (z <= z1)
        t_side = np.where(side_ok, t_side, np.inf)
        caps = []
        for zc in (z1, z0):
            tc = (zc - oz) / np.where(dz != 0, dz, 1e-30)
            px, py = ox + tc * dx, oy + tc * dy
            ok = (dz != 0) & (tc > 1e-6) & (px * px + py * py <= r * r)
            caps.append(np.where(ok, tc, np.inf))
    t = np.minimum(t_side, np.minimum(caps[0], caps[1]))
    part = np.where(t == t_side, 0, np.where(t == caps[0], 1, 2))
    return t, part


def ray_sphere(o: np.ndarray, d: np.ndarray, sph: np.ndarray) -> np.ndarray:
    shape = (3,) + (1,) * (d.ndim - 1)
    o = o.reshape(shape) if o.ndim == 1 else o
    oc = o - sph[:3].reshape(shape)
    a = (d * d).sum(axis=0)
    b = (oc * d).sum(axis=0)
    c = (oc * oc).sum(axis=0) - sph[3] ** 2
    disc = b * b - a * c
    with np.errstate(invalid='ignore'):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (t > 1e-6), t, np.inf)


# ---------------------------------------------------------------------- camera casting
@dataclass
class Hits:
    """Nearest hit per pixel: t (inf: nothing), kind (BOX, CYLINDER, SPHERE; 0 none), primitive index."""

    t: np.ndarray
    kind: np.ndarray
    index: np.ndarray


def cast_camera(scene: Scene, origin: np.ndarray, dirs: np.ndarray, basis: np.ndarray,
                focal: tuple[float, float], centre: tuple[float, float], far: float = 200.0) -> Hits:
    """Nearest primitive along every camera ray.

    dirs: (3, H, W) unit ray directions; basis: rows right, up, forward of the camera; focal, centre:
    pinhole intrinsics in pixels. Primitives are visited front to back and each is tested only on
    the rays inside its projected bounding rectangle.
    """
    _, H, W = dirs.shape
    zbuf = np.full((H, W), np.inf)
    kind = np.zeros((H, W), np.int8)
    index = np.full((H, W), -1, np.int32)
    inv = _safe_inverse(dirs)
    items = []   # (nearest distance, kind, index, rect)
    for k, corners in ((BOX, scene.box_corners()), (CYLINDER, scene.cylinder_corners()),
                       (SPHERE, scene.sphere_corners())):
        if len(corners) == 0:
            continue
        rects = _screen_rects(corners, origin, basis, focal, centre, H, W)
        lo, hi = corners.min(axis=1), corners.max(axis=1)
        dist = np.linalg.norm(np.maximum(np.maximum(lo - origin, origin - hi), 0.0), axis=1)
        for i in np.flatnonzero(rects[:, 0] >= 0):
            items.append((dist[i], k, int(i), rects[i]))
    items.sort(key=lambda item: item[0])
    for dist, k, i, (r0, r1, c0, c1) in items:
        zb = zbuf[r0:r1, c0:c1]
        if dist > far or dist >= zb.max():
            continue          # everything in its rectangle is nearer already
        if k == BOX:
            if scene.box_yaw[i] == 0.0:
                t = ray_box(origin - scene.box_c[i], inv[:, r0:r1, c0:c1], scene.box_h[i])
            else:
                o_local = scene.to_local(i, origin)
                d_local = scene.dirs_to_local(i, np.moveaxis(dirs[:, r0:r1, c0:c1], 0, -1))
                t = ray_box(o_local, _safe_inverse(np.moveaxis(d_local, -1, 0)), scene.box_h[i])
        elif k == CYLINDER:
            t, _ = ray_cylinder(origin, dirs[:, r0:r1, c0:c1], scene.cyl[i])
        else:
            t = ray_sphere(origin, dirs[:, r0:r1, c0:c1], scene.sph[i])
        closer = t < zb
        if closer.any():
            zb[closer] = t[closer]
            kind[r0:r1, c0:c1][closer] = k
            index[r0:r1, c0:c1][closer] = i
    return Hits(zbuf, kind, index)


_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                   if bin(a ^ b).count('1') == 1], np.int64)      # the 12 edges of a box's corner list


def _screen_rects(corners: np.ndarray, origin: np.ndarray, basis: np.ndarray, focal, centre, H: int, W: int,
                  near: float = 0.02) -> np.ndarray:
    """(n, 4) pixel rectangles [r0, r1, c0, c1) covering each primitive's projection (r0 = -1: not visible).

    A primitive crossing the camera plane is clipped there: its visible part's hull is spanned by the
    corners in front and the points where its edges cross the near plane, so the rectangle stays tight
    (the floor under the camera covers the lower half of the image, not all of it)."""
    cam = (corners - origin) @ basis.T                      # (n, 8, 3): right, up, forward
    z = cam[..., 2]
    front = z > near
    pa, pb = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]     # (n, 12, 3)
    za, zb = pa[..., 2], pb[..., 2]
    crosses = (za > near) != (zb > near)
    with np.errstate(divide='ignore', invalid='ignore'):
        s = np.where(crosses, (near - za) / (zb - za), 0.0)
    cut = pa + s[..., None] * (pb - pa)                     # on the near plane where the edge crosses it
    pts = np.concatenate([cam, cut], axis=1)                # (n, 20, 3)
    ok = np.concatenate([front, crosses], axis=1)
    zs = np.where(ok, np.maximum(pts[..., 2], near), 1.0)
    u = centre[0] + focal[0] * pts[..., 0] / zs
    v = centre[1] - focal[1] * pts[..., 1] / zs
    big = 1e9
    c0 = np.floor(np.where(ok, u, big).min(axis=1))
    c1 = np.ceil(np.where(ok, u, -big).max(axis=1)) + 1
    r0 = np.floor(np.where(ok, v, big).min(axis=1))
    r1 = np.ceil(np.where(ok, v, -big).max(axis=1)) + 1
    c0, c1 = np.clip(c0, 0, W), np.clip(c1, 0, W)
    r0, r1 = np.clip(r0, 0, H), np.clip(r1, 0, H)
    vis = front.any(axis=1) & (c1 > c0) & (r1 > r0)
    rects = np.full((len(corners), 4), -1, np.int64)
    rects[vis] = np.stack([r0[vis], r1[vis], c0[vis], c1[vis]], axis=1).astype(np.int64)
    return rects


# ---------------------------------------------------------------------- segments (shadows)
def segment_blocked(scene: Scene, p: np.ndarray, q: np.ndarray, boxes=None, cylinders=None,
                    spheres=None) -> np.ndarray:
    """(n,) True where the open segment p -> q (both (n, 3)) meets an occluder of the given index lists
    (default: every occluder)."""
    d = q - p
    blocked = np.zeros(len(p), bool)
    if len(p) == 0:
        return blocked
    if boxes is None:
        boxes = np.flatnonzero(scene.box_occ)
    if cylinders is None:
        cylinders = np.flatnonzero(scene.cyl_occ)
    if spheres is None:
        spheres = np.flatnonzero(scene.sph_occ)
    seg_lo, seg_hi = np.minimum(p, q).min(axis=0), np.maximum(p, q).max(axis=0)
    for i in boxes:
        corners_lo = scene.box_c[i] - np.hypot(scene.box_h[i, 0], scene.box_h[i, 1]) * np.array([1, 1, 0]) \
            - np.array([0, 0, scene.box_h[i, 2]])
        corners_hi = scene.box_c[i] + np.hypot(scene.box_h[i, 0], scene.box_h[i, 1]) * np.array([1, 1, 0]) \
            + np.array([0, 0, scene.box_h[i, 2]])
        if np.any(corners_lo > seg_hi) or np.any(corners_hi < seg_lo):
            continue
        todo = ~blocked
        o = scene.to_local(i, p[todo]).T
        dl = scene.dirs_to_local(i, d[todo]).T
        t = ray_box(o, _safe_inverse(dl), scene.box_h[i])
        hit = t < 1.0 - 1e-6
        blocked[np.flatnonzero(todo)[hit]] = True
    for i in cylinders:
        todo = ~blocked
        t, _ = ray_cylinder(p[todo].T, d[todo].T, scene.cyl[i])
        blocked[np.flatnonzero(todo)[t < 1.0 - 1e-6]] = True
    for i in spheres:
        todo = ~blocked
        t = ray_sphere(p[todo].T, d[todo].T, scene.sph[i])
        blocked[np.flatnonzero(todo)[t < 1.0 - 1e-6]] = True
    return blocked
