"""Colour-mapped images of scalar maps (depth, uncertainty) for PNG output."""

from __future__ import annotations

import cv2
import numpy as np


def colorize(x: np.ndarray, vmin: float, vmax: float, valid: np.ndarray | None = None,
             cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """``(H, W)`` scalar image -> ``(H, W, 3)`` uint8 BGR colour map; invalid pixels black."""
    x = np.nan_to_num(np.asarray(x, dtype=np.float64), nan=vmin)
    span = max(vmax - vmin, 1e-9)
    u8 = (np.clip((x - vmin) / span, 0, 1) * 255).astype(np.uint8)
    out = cv2.applyColorMap(u8, cmap)
    if valid is not None:
        out[~valid] = 0
    return out


def encode_png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def shade_mesh_view(mesh, hits: dict, light_dir=None) -> np.ndarray:
    """``(H, W, 3)`` uint8 BGR picture of a :func:`neslam.geometry.cast_mesh` result: the
    vertex colours at each hit (barycentric), times a headlight Lambert term so shape reads
    even where colour is flat; missed pixels white."""
    import trimesh

    face, pts, dirs = hits["face"], hits["points"], hits["dirs"]
    H, W = face.shape
    out = np.full((H, W, 3), 255, np.uint8)
    hit = face >= 0
    if not hit.any():
        return out
    f = face[hit]
    tri = mesh.triangles[f]
    bary = trimesh.triangles.points_to_barycentric(tri, pts[hit])
    vc = mesh.visual.vertex_colors[:, :3].astype(np.float64) / 255.0 \
        if hasattr(mesh.visual, "vertex_colors") else np.full((len(mesh.vertices), 3), 0.8)
    rgb = np.einsum("nk,nkc->nc", bary, vc[mesh.faces[f]])
    d = dirs[hit] / np.linalg.norm(dirs[hit], axis=1, keepdims=True)
    light = d if light_dir is None else np.broadcast_to(np.asarray(light_dir, float), d.shape)
    lam = np.abs((mesh.face_normals[f] * light).sum(1))
    img = np.clip(rgb * (0.35 + 0.65 * lam)[:, None], 0, 1)
    out[hit] = (img[:, ::-1] * 255 + 0.5).astype(np.uint8)
    return out
