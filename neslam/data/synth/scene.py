"""A seeded indoor room: walls, floor, ceiling, furniture and small objects as one mesh.

World frame: metres, z up, room centred on the origin in x/y with the floor at z = 0.
Furniture stands along the walls and is at most 0.7 m deep, so the middle of the room
(at least 2.4 m across) stays empty for the camera. Every face carries a planar texture mapping (see
:func:`face_texcoords`), so shading needs no UV unwrap.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from neslam.data.synth.textures import TEXTURE_SIZE, find_photos, make_texture

# For a dominant normal axis a, the two world axes that carry texture (u, v).
_UV_AXES = np.array([[1, 2], [0, 2], [0, 1]])


@dataclass
class Light:
    """Directional light + ambient + a soft point light under the ceiling."""

    direction: np.ndarray  # (3,) unit, pointing from the surface towards the light
    ambient: float = 0.4
    diffuse: float = 0.45
    point_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    point_power: float = 0.5
    point_falloff: float = 2.0  # metres at which the point light has dropped to half


@dataclass
class Scene:
    """Mesh plus everything the renderer needs to colour it.

    Attributes:
        mesh: world-frame mesh (metres); its faces index every per-face array below.
        textures: ``(M, S, S, 3)`` float32 albedo images.
        face_texture: ``(F,)`` texture index per face.
        face_axes: ``(F, 2)`` world axes mapped to texture (column, row).
        face_sign: ``(F, 2)`` +-1 so textures read left-to-right and upright to a viewer.
        face_origin: ``(F, 2)`` metres (in signed axis coordinates) of texel 0.
        face_scale: ``(F, 2)`` texels per metre.
        room_min, room_max: ``(3,)`` inner room box.
        obstacles: ``(K, 2, 3)`` furniture AABBs (min, max) the camera must avoid.
    """

    mesh: trimesh.Trimesh
    textures: np.ndarray
    face_texture: np.ndarray
    face_axes: np.ndarray
    face_sign: np.ndarray
    face_origin: np.ndarray
    face_scale: np.ndarray
    room_min: np.ndarray
    room_max: np.ndarray
    obstacles: np.ndarray
    light: Light
    texture_source: str = "procedural"
    info: dict = field(default_factory=dict)


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.
                                translation_matrix((lo + hi) / 2))


def cylinder(center_xy, z0, radius, height, sections=24) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation([center_xy[0], center_xy[1], z0 + height / 2])
    return m


def sphere(center, radius) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m.apply_translation(center)
    return m


class _Builder:
    """Collects textured parts; ``fit`` parts stretch one texture over their bounds (posters)."""

    def __init__(self, rng: np.random.Generator, photos: list[Path]):
        self.rng, self.photos = rng, photos
        self.textures: list[np.ndarray] = []
        self.density: list[float] = []
        self.offset: list[np.ndarray] = []
        self.parts: list[tuple[trimesh.Trimesh, int, bool]] = []
        self.photo_count = 0

    def material(self, kind: str, texels_per_m: float = TEXTURE_SIZE) -> int:
        if kind == "photo" and self.photos:
            self.photo_count += 1
        self.textures.append(make_texture(kind, self.rng, self.photos))
        self.density.append(texels_per_m)
        self.offset.append(self.rng.uniform(0, 4, 2))
        return len(self.textures) - 1

    def add(self, mesh: trimesh.Trimesh, tex: int, fit: bool = False) -> None:
        self.parts.append((mesh, tex, fit))


def face_texcoords(normals: np.ndarray, fit_bounds: np.ndarray | None):
    """Per-face planar mapping from face normals ``(F, 3)``.

    Returns axes, sign (both ``(F, 2)``) and, if ``fit_bounds`` ``(2, 3)`` is given, the
    origin and extent ``(F, 2)`` of those bounds in signed axis coordinates.
    """
    dom = np.abs(normals).argmax(1)
    axes = _UV_AXES[dom]
    # A viewer looks along -n; "right" is -n x up, so u runs along it and v runs down (-z).
    n_dom = normals[np.arange(len(normals)), dom]
    sign_u = np.where(((dom == 0) & (n_dom > 0)) | ((dom == 1) & (n_dom < 0)) | (dom == 2),
                      1.0, -1.0)
    sign_v = np.where(axes[:, 1] == 2, -1.0, 1.0)
    sign = np.stack([sign_u, sign_v], 1)
    if fit_bounds is None:
        return axes, sign, None, None
    lo = np.take_along_axis(np.broadcast_to(fit_bounds[0], normals.shape), axes, 1) * sign
    hi = np.take_along_axis(np.broadcast_to(fit_bounds[1], normals.shape), axes, 1) * sign
    return axes, sign, np.minimum(lo, hi), np.maximum(np.abs(hi - lo), 1e-3)


def _objects(b: _Builder, mats: list[int], x0, x1, y0, y1, z, max_h, n) -> None:
    """Up to ``n`` small boxes/cylinders/spheres standing on the rectangle at height z."""
    rng, placed = b.rng, []
    for _ in range(4 * n):
        if len(placed) >= n:
            break
        r = rng.uniform(0.04, 0.12)
        cx, cy = rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r)
        if x1 - x0 < 2 * r or y1 - y0 < 2 * r or any(
                np.hypot(cx - px, cy - py) < r + pr + 0.02 for px, py, pr in placed):
            continue
        h = min(rng.uniform(0.08, 0.3), max_h)
        kind, tex = rng.integers(3), mats[int(rng.integers(len(mats)))]
        if kind == 0:
            b.add(box([cx - r * 0.8, cy - r * 0.7, z], [cx + r * 0.8, cy + r * 0.7, z + h]), tex)
        elif kind == 1:
            b.add(cylinder((cx, cy), z, r * 0.7, h), tex)
        else:
            rs = min(r, max_h / 2)
            b.add(sphere([cx, cy, z + rs], rs), tex)
        placed.append((cx, cy, r))


def _table(b, mats, w, d):
    h = b.rng.uniform(0.72, 0.78)
    top = b.material("wood")
    b.add(box([0, 0, h - 0.04], [w, d, h]), top)
    leg = b.material("noise")
    for x in (0.06, w - 0.06):
        for y in (0.06, d - 0.06):
            b.add(cylinder((x, y), 0, 0.025, h - 0.04, sections=12), leg)
    _objects(b, mats, 0.05, w - 0.05, 0.05, d - 0.05, h, 0.35, int(b.rng.integers(2, 5)))
    return h


def _shelf(b, mats, w, d):
    h = b.rng.uniform(1.6, 2.0)
    wood, t = b.material("wood"), 0.025
    b.add(box([0, 0, 0], [t, d, h]), wood)
    b.add(box([w - t, 0, 0], [w, d, h]), wood)
    b.add(box([t, 0, 0], [w - t, t, h]), wood)  # back panel against the wall
    n_boards = int(b.rng.integers(3, 6))
    zs = np.linspace(0.05, h - t, n_boards + 1)
    books = [b.material("noise", 512) for _ in range(3)]
    for k, z in enumerate(zs):
        b.add(box([t, t, z], [w - t, d, z + t]), wood)
        if k == len(zs) - 1:
            break
        gap = zs[k + 1] - z - t
        if b.rng.random() < 0.5:  # a row of books
            x = t + b.rng.uniform(0, 0.1)
            while x < w - t - 0.06 and b.rng.random() < 0.93:
                bw, bh = b.rng.uniform(0.02, 0.06), gap * b.rng.uniform(0.5, 0.9)
                bd = d * b.rng.uniform(0.6, 0.9)
                tex = books[int(b.rng.integers(3))]
                b.add(box([x, t, z + t], [x + bw, t + bd, z + t + bh]), tex)
                x += bw + b.rng.uniform(0, 0.01)
        else:
            _objects(b, mats, t, w - t, t, d, z + t, gap * 0.8, int(b.rng.integers(1, 4)))
    return h


def _cabinet(b, mats, w, d):
    h = b.rng.uniform(0.8, 1.2)
    b.add(box([0, 0, 0], [w, d, h]), b.material(str(b.rng.choice(["noise", "wood"]))))
    door, handle = b.material("noise"), b.material("checker")
    for x0, x1 in ((0.02, w / 2 - 0.01), (w / 2 + 0.01, w - 0.02)):
        b.add(box([x0, d, 0.05], [x1, d + 0.015, h - 0.05]), door)
        hx = x1 - 0.06 if x0 < w / 2 else x0 + 0.04
        b.add(box([hx, d + 0.015, h * 0.55], [hx + 0.02, d + 0.04, h * 0.55 + 0.12]), handle)
    _objects(b, mats, 0.05, w - 0.05, 0.05, d - 0.05, h, 0.4, int(b.rng.integers(1, 3)))
    return h


_FURNITURE = {"table": (_table, (1.0, 1.4), (0.6, 0.7)),
              "shelf": (_shelf, (0.8, 1.2), (0.3, 0.4)),
              "cabinet": (_cabinet, (0.6, 1.0), (0.4, 0.55))}


def _wall_frame(k: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Wall k's local frame (x along the wall, y into the room, z up) as a 4x4 to world."""
    origins = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    T = trimesh.transformations.rotation_matrix(k * np.pi / 2, [0, 0, 1])
    T[:2, 3] = origins[k]
    return T


def _shell(b: _Builder, lo: np.ndarray, hi: np.ndarray) -> None:
    """Floor, ceiling and four walls, normals pointing into the room."""
    walls = [b.material("wallpaper") for _ in range(4)]
    floor = b.material(str(b.rng.choice(["wood", "tiles"])), 200)
    ceiling = b.material("noise", 128)
    room = box(lo, hi)
    room.invert()
    fn = room.face_normals
    # wall index of (dominant axis, inward sign), numbered as in _wall_frame
    wall_of = {(1, 1): 0, (0, -1): 1, (1, -1): 2, (0, 1): 3}
    for f in range(len(room.faces)):
        a = int(np.abs(fn[f]).argmax())
        if a == 2:
            tex = floor if fn[f, 2] > 0 else ceiling
        else:
            tex = walls[wall_of[(a, int(np.sign(fn[f, a])))]]
        b.add(trimesh.Trimesh(room.vertices[room.faces[f]], [[0, 1, 2]], process=False), tex)


def _furniture(b: _Builder, size, lo, hi):
    """Table, shelf, cabinet and two more along the walls.

    Returns the obstacle AABBs, the wall spans taken by shelves and what went where.
    """
    rng = b.rng
    obj_mats = [b.material(str(k)) for k in rng.choice(
        ["noise", "checker", "poster", "wood", "photo", "wallpaper"], 6)]
    kinds = ["table", "shelf", "cabinet"] + list(rng.choice(list(_FURNITURE), 2))
    rng.shuffle(kinds)
    order = rng.permutation(4)
    per_wall: dict[int, list[str]] = {int(k): [] for k in order}
    for i, kind in enumerate(kinds):
        per_wall[int(order[i % 4])].append(str(kind))

    obstacles, shelf_spans, placed = [], {k: [] for k in range(4)}, {}
    for k, items in per_wall.items():
        length = size[0] if k % 2 == 0 else size[1]
        T = _wall_frame(k, lo, hi)
        x = rng.uniform(0.15, 0.5)
        placed[k] = []
        for kind in items:
            make, wr, dr = _FURNITURE[kind]
            w, d = rng.uniform(*wr), rng.uniform(*dr)
            if x + w > length - 0.75:  # the next wall's first item owns the corner
                continue
            n_before = len(b.parts)
            h = make(b, obj_mats, w, d)
            to_world = T @ trimesh.transformations.translation_matrix([x, 0, 0])
            for j in range(n_before, len(b.parts)):
                m, tex, fit = b.parts[j]
                b.parts[j] = (m.copy().apply_transform(to_world), tex, fit)
            corners = (T @ np.array([[x, 0, 0, 1], [x + w, d + 0.05, h + 0.4, 1]]).T).T[:, :3]
            obstacles.append(np.stack([corners.min(0), corners.max(0)]))
            if kind == "shelf":
                shelf_spans[k].append((x, x + w))
            placed[k].append(kind)
            x += w + rng.uniform(0.2, 0.6)
    return np.array(obstacles).reshape(-1, 2, 3), shelf_spans, placed


def _posters(b: _Builder, size, lo, hi, taken: dict[int, list]) -> None:
    """One or two posters per wall, never behind a shelf nor overlapping each other."""
    rng = b.rng
    for k in range(4):
        length = size[0] if k % 2 == 0 else size[1]
        T = _wall_frame(k, lo, hi)
        for _ in range(int(rng.integers(1, 3))):
            pw, ph = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.7)
            px, pz = rng.uniform(0.2, length - pw - 0.2), rng.uniform(1.2, size[2] - ph - 0.2)
            if any(px < s1 and px + pw > s0 for s0, s1 in taken[k]):
                continue
            taken[k].append((px, px + pw))
            m = box([px, 0, pz], [px + pw, 0.01, pz + ph])
            b.add(m.apply_transform(T), b.material("photo"), fit=True)


def build_room(seed: int = 0, photo_dir: str | Path | None = None) -> Scene:
    """The room of ``seed``; textures come from ``photo_dir`` crops where it exists."""
    rng = np.random.default_rng(seed)
    b = _Builder(rng, find_photos(photo_dir))
    size = np.array([rng.uniform(3.8, 4.4), rng.uniform(3.8, 4.4), rng.uniform(2.5, 2.7)])
    lo = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    hi = np.array([size[0] / 2, size[1] / 2, size[2]])
    _shell(b, lo, hi)
    obstacles, taken, placed = _furniture(b, size, lo, hi)
    _posters(b, size, lo, hi, taken)
    rw, rd = rng.uniform(1.4, 2.0), rng.uniform(1.0, 1.6)
    rug = box([-rw / 2, -rd / 2, 0], [rw / 2, rd / 2, 0.01])
    rug.apply_translation([*rng.uniform(-0.2, 0.2, 2), 0])
    b.add(rug, b.material(str(rng.choice(["checker", "poster", "photo"]))), fit=True)

    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(40), np.radians(70))
    light = Light(direction=np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el),
                                      np.sin(el)]),
                  point_position=np.array([*rng.uniform(-0.5, 0.5, 2), size[2] - 0.3]))
    return _assemble(b, lo, hi, obstacles, light, "photos" if b.photo_count else "procedural",
                     {"size": size.tolist(), "furniture": placed, "photos": b.photo_count})


def _assemble(b: _Builder, lo, hi, obstacles, light, source, info) -> Scene:
    meshes = [p[0] for p in b.parts]
    mesh = trimesh.util.concatenate(meshes)
    counts = [len(m.faces) for m in meshes]
    normals = mesh.face_normals
    tex = np.repeat([p[1] for p in b.parts], counts)
    axes, sign, _, _ = face_texcoords(normals, None)
    origin = np.asarray(b.offset)[tex]
    scale = np.repeat(np.asarray(b.density)[tex][:, None], 2, 1)
    start = np.cumsum([0] + counts)
    for i, (m, _, fit) in enumerate(b.parts):
        if fit:
            sl = slice(start[i], start[i + 1])
            _, _, o, ext = face_texcoords(normals[sl], m.bounds)
            origin[sl], scale[sl] = o, TEXTURE_SIZE / ext
    return Scene(mesh=mesh, textures=np.stack(b.textures), face_texture=tex, face_axes=axes,
                 face_sign=sign, face_origin=origin, face_scale=scale, room_min=lo, room_max=hi,
                 obstacles=obstacles, light=light, texture_source=source, info=info)
