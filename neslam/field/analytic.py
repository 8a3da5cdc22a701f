"""Analytic signed distance functions of procedural rooms (pretraining data, tests, examples).

All functions take world points ``(N, 3)`` in metres and return ``(N,)``; positive in free
space. Rooms are the inside of a box (walls, floor and ceiling are solid beyond it) with boxes,
spheres and vertical cylinders standing in it, combined by union (min).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


def sdf_box(p: torch.Tensor, center, half) -> torch.Tensor:
    """Exact SDF of an axis-aligned box."""
    q = (p - p.new_tensor(center)).abs() - p.new_tensor(half)
    outside = q.clamp_min(0).norm(dim=-1)
    inside = q.max(dim=-1).values.clamp_max(0)
    return outside + inside


def sdf_sphere(p: torch.Tensor, center, radius: float) -> torch.Tensor:
    return (p - p.new_tensor(center)).norm(dim=-1) - radius


def sdf_cylinder_z(p: torch.Tensor, center, radius: float, half_height: float) -> torch.Tensor:
    """Exact SDF of a vertical (z-axis) capped cylinder."""
    d = p - p.new_tensor(center)
    q = torch.stack([d[:, :2].norm(dim=-1) - radius, d[:, 2].abs() - half_height], dim=-1)
    return q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)


def sdf_plane(p: torch.Tensor, normal, offset: float) -> torch.Tensor:
    """Half-space ``n . p <= offset`` is solid (n normalised)."""
    n = p.new_tensor(normal)
    n = n / n.norm()
    return p @ n - offset


@dataclass
class Room:
    """A room: interior box plus primitives ``(kind, params)``."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    objects: list[tuple[str, dict]] = field(default_factory=list)

    def sdf(self, p: torch.Tensor) -> torch.Tensor:
        s = -sdf_box(p, self.center, self.half)
        for kind, prm in self.objects:
            s = torch.minimum(s, PRIMITIVES[kind](p, **prm))
        return s

    def bounds(self, margin: float = 0.2) -> torch.Tensor:
        c, h = np.asarray(self.center), np.asarray(self.half) + margin
        return torch.tensor(np.stack([c - h, c + h]), dtype=torch.float32)


PRIMITIVES = {"box": sdf_box, "sphere": sdf_sphere, "cylinder": sdf_cylinder_z}


def random_room(rng: np.random.Generator, max_objects: int = 6) -> Room:
    """A random room 2.4-6 m wide, 2.2-3 m high, at a random offset, with objects in it."""
    half = (rng.uniform(1.2, 3.0), rng.uniform(1.2, 3.0), rng.uniform(1.1, 1.5))
    center = tuple(rng.uniform(-3, 3, size=3))
    objects = []
    for _ in range(int(rng.integers(1, max_objects + 1))):
        kind = ("box", "sphere", "cylinder")[int(rng.integers(3))]
        size = rng.uniform(0.1, 0.6)
        xy = [center[i] + rng.uniform(-half[i] + 0.3, half[i] - 0.3) for i in range(2)]
        floor = center[2] - half[2]
        if kind == "box":
            h = (size, rng.uniform(0.1, 0.6), rng.uniform(0.1, 0.6))
            z = floor + h[2] if rng.random() < 0.7 else center[2] + rng.uniform(-0.5, 0.5)
            objects.append(("box", {"center": (*xy, z), "half": h}))
        elif kind == "sphere":
            z = floor + size if rng.random() < 0.5 else center[2] + rng.uniform(-0.5, 0.5)
            objects.append(("sphere", {"center": (*xy, z), "radius": size}))
        else:
            hh = rng.uniform(0.2, 0.8)
            objects.append(("cylinder", {"center": (*xy, floor + hh), "radius": size * 0.6,
                                         "half_height": hh}))
    return Room(center, half, objects)


def surface_points(sdf_fn, bounds: torch.Tensor, n: int, generator=None, iters: int = 3):
    """``(n, 3)`` points near the zero level set: uniform points pulled along the gradient."""
    lo, hi = bounds[0], bounds[1]
    x = lo + (hi - lo) * torch.rand(n, 3, generator=generator)
    for _ in range(iters):
        x = x.detach().requires_grad_(True)
        s = sdf_fn(x)
        (g,) = torch.autograd.grad(s.sum(), x)
        x = x - s[:, None] * g / g.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return x.detach()


def training_samples(
    sdf_fn, bounds: torch.Tensor, n: int, truncation: float, generator=None,
    near_std: tuple[float, ...] = (0.01, 0.05, 0.15),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Points ``(n, 3)`` (1/4 uniform, 3/4 near surface) and truncated SDF targets ``(n,)``."""
    n_uni = n // 4
    lo, hi = bounds[0], bounds[1]
    uni = lo + (hi - lo) * torch.rand(n_uni, 3, generator=generator)
    surf = surface_points(sdf_fn, bounds, n - n_uni, generator)
    std = torch.tensor(near_std)[torch.randint(len(near_std), (n - n_uni,), generator=generator)]
    surf = surf + torch.randn(surf.shape, generator=generator) * std[:, None]
    x = torch.cat([uni, surf]).clamp(lo, hi)
    with torch.no_grad():
        s = sdf_fn(x).clamp(-truncation, truncation)
    return x, s
