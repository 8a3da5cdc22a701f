"""Fit a neural field to an analytic room and render a novel view (offline, seconds).

    .venv/bin/python examples/render_field.py --out /tmp/render_field

(default output folder: ``$NESLAM_EXAMPLE_OUT/render_field`` or ``./render_field_out/render_field``)

The geometry grids are fitted to the room's exact SDF with the pretrained decoders frozen (as
in SLAM), the colour grid and decoder to an analytic albedo; the view is then volume-rendered
and its depth compared with sphere tracing of the exact SDF.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from neslam.field import FieldConfig, NeuralField
from neslam.field.analytic import Room, surface_points, training_samples
from neslam.geometry import Intrinsics, make_pose, pixel_grid, pixel_rays
from neslam.render import render_image

ROOM = Room((0.0, 0.0, 1.3), (2.0, 1.5, 1.3), [
    ("box", {"center": (1.2, 0.4, 0.4), "half": (0.3, 0.4, 0.4)}),
    ("sphere", {"center": (1.0, -0.6, 0.9), "radius": 0.35}),
    ("cylinder", {"center": (-0.5, 0.8, 0.5), "radius": 0.25, "half_height": 0.5}),
])


def albedo(x: torch.Tensor) -> torch.Tensor:
    """A colour per world point ``(N, 3)``: floor checker, tinted walls and objects."""
    checker = ((torch.floor(x[:, 0] / 0.5) + torch.floor(x[:, 1] / 0.5)) % 2)[:, None]
    base = 0.25 + 0.5 * torch.sigmoid(2 * x)
    floor = x[:, 2:3] < 0.05
    return torch.where(floor, 0.2 + 0.6 * checker.expand(-1, 3), base)


def sphere_trace(sdf, origins, dirs, far=10.0, iters=96):
    """Depth ``(N,)`` (t along z=1 directions) of the first zero of an exact SDF."""
    norm = dirs.norm(dim=-1)
    t = torch.zeros_like(norm)
    for _ in range(iters):
        s = sdf(origins + t[:, None] * dirs)
        t = torch.clamp(t + s / norm, max=far)
    return t


def fit(field, iters: int, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    x, s = training_samples(ROOM.sdf, ROOM.bounds(), 60_000, field.cfg.truncation, gen)
    xs = surface_points(ROOM.sdf, ROOM.bounds(), 30_000, gen)
    xs = xs + 0.02 * torch.randn(xs.shape, generator=gen)
    cs = albedo(xs)
    field.set_trainable("color", color_decoder=True)
    opt = torch.optim.Adam([
        {"params": field.grid_parameters("color"), "lr": 0.02},
        {"params": field.color_decoder_parameters(), "lr": 5e-3},
    ])
    for _ in range(iters):
        i = torch.randint(x.shape[0], (4096,), generator=gen)
        j = torch.randint(xs.shape[0], (2048,), generator=gen)
        q = field.query(x[i], "fine")
        loss = (q["sdf"] - s[i]).abs().mean() + (q["sdf_mid"] - s[i]).abs().mean()
        loss = loss + (field.color(xs[j]) - cs[j]).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


def write_png(path: Path, img: np.ndarray) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".png")
    os.close(fd)
    if not cv2.imwrite(tmp, img):
        os.unlink(tmp)
        raise OSError(f"could not write {path}")
    os.replace(tmp, path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(os.environ.get(
        "NESLAM_EXAMPLE_OUT", "render_field_out")) / "render_field")
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--height", type=int, default=72)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", type=Path, default=None, help="decoder file (default: shipped)")
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    field = NeuralField(FieldConfig(seed=args.seed), ROOM.bounds(0.3))
    field.load_pretrained_decoders(args.weights)
    t0 = time.time()
    fit(field, args.iters, args.seed)
    t_fit = time.time() - t0

    intr = Intrinsics(0.8 * args.width, 0.8 * args.width, (args.width - 1) / 2,
                      (args.height - 1) / 2, args.width, args.height)
    # OpenCV camera (x right, y down, z forward) looking along world +x from the room's back.
    R = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T_wc = make_pose(R, torch.tensor([-1.5, 0.1, 1.2]))
    t1 = time.time()
    out = render_image(field, T_wc, intr, near=0.1, far=6.0)
    t_render = time.time() - t1

    uv = pixel_grid(intr.height, intr.width).reshape(-1, 2)
    o, d = (v[0] for v in pixel_rays(uv, intr.matrix_tensor(), T_wc))
    ref = sphere_trace(ROOM.sdf, o, d).reshape(intr.height, intr.width)
    ref_color = albedo(o + ref.reshape(-1, 1) * d).reshape(intr.height, intr.width, 3)
    err = (out["depth"] - ref).abs()
    # Silhouette pixels: expected depth mixes fore- and background there, a hard trace cannot.
    r4 = ref[None, None]
    jump = (torch.nn.functional.max_pool2d(r4, 3, 1, 1)
            + torch.nn.functional.max_pool2d(-r4, 3, 1, 1))[0, 0]
    smooth = jump < 0.1
    l1, l1_med = float(err.mean()) * 100, float(err.median()) * 100
    l1_smooth = float(err[smooth].mean()) * 100
    mse = float(((out["color"] - ref_color) ** 2).mean())
    psnr = -10 * np.log10(max(mse, 1e-12))

    args.out.mkdir(parents=True, exist_ok=True)
    bgr = (out["color"].numpy()[..., ::-1] * 255).clip(0, 255).astype(np.uint8)
    write_png(args.out / "color.png", bgr)
    depth_vis = (out["depth"].numpy() / 6.0 * 255).clip(0, 255).astype(np.uint8)
    write_png(args.out / "depth.png", cv2.applyColorMap(depth_vis, cv2.COLORMAP_TURBO))
    std_vis = (out["std"].numpy() / 0.1 * 255).clip(0, 255).astype(np.uint8)
    write_png(args.out / "std.png", std_vis)
    print(f"fit {args.iters} iters: {t_fit:.1f} s; render {intr.width}x{intr.height}: "
          f"{t_render:.1f} s")
    print(f"depth L1 vs sphere-traced SDF: mean {l1:.2f} cm, median {l1_med:.2f} cm, "
          f"{l1_smooth:.2f} cm away from silhouettes ({100 * float(smooth.float().mean()):.0f} % "
          f"of pixels); colour PSNR vs albedo: {psnr:.1f} dB")
    print(f"wrote {args.out}/color.png, depth.png, std.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
