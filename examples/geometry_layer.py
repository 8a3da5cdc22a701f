"""The geometry layer alone: cameras, poses, back-projection, depth warping, alignment.

Builds two views of an analytic textured plane, warps one into the other through depth and
relative pose, checks the geometric consistency mask, and recovers a similarity transform.
Runs offline in about a second:  python examples/geometry_layer.py
"""

import numpy as np
import torch

from neslam.geometry import (
    Intrinsics,
    depth_consistency,
    pixel_grid,
    pixel_rays,
    pose_inverse,
    se3_exp,
    umeyama,
    warp_frame_depth,
)


def render_plane(intr: Intrinsics, T_wc: torch.Tensor, z_plane: float = 2.5):
    """Depth (1, 1, H, W) and colour (1, 3, H, W) of the textured world plane z = z_plane."""
    uv = pixel_grid(intr.height, intr.width, dtype=torch.float64).reshape(1, -1, 2)
    o, d = pixel_rays(uv, intr.matrix_tensor(dtype=torch.float64), T_wc)
    t = (z_plane - o[..., 2]) / d[..., 2]
    p = o + d * t[..., None]
    x, y = p[..., 0], p[..., 1]
    rgb = torch.stack([torch.sin(5 * x), torch.cos(4 * y), torch.sin(3 * (x + y))], 1) * 0.5 + 0.5
    shape = (1, 1, intr.height, intr.width)
    return t.reshape(shape), rgb.reshape(1, 3, intr.height, intr.width)


def main() -> None:
    intr = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480).resize(160, 120)
    print("camera at 160x120:", intr)
    K = intr.matrix_tensor(dtype=torch.float64)
    T_a = torch.eye(4, dtype=torch.float64)[None]
    T_b = se3_exp(torch.tensor([[0.10, -0.04, 0.05, 0.02, -0.06, 0.01]], dtype=torch.float64))
    depth_a, img_a = render_plane(intr, T_a)
    depth_b, img_b = render_plane(intr, T_b)

    warped, valid = warp_frame_depth(img_a, depth_b, pose_inverse(T_a) @ T_b, K)
    m = valid.bool().expand_as(warped)
    print(f"warp a->b: {m[0, 0].float().mean():.1%} valid, "
          f"mean |warped - b| = {(warped - img_b)[m].abs().mean():.2e}")

    ok = depth_consistency(depth_a, depth_b, pose_inverse(T_b) @ T_a, K)
    print(f"depth-consistent pixels of a in b: {ok.float().mean():.1%}")

    rng = np.random.default_rng(0)
    src = rng.normal(size=(100, 3))
    s, R, t = 1.3, se3_exp(torch.tensor([[0, 0, 0, 0.2, 0.5, -0.1]]))[0, :3, :3].numpy(), 0.7
    s2, R2, _ = umeyama(src, s * src @ R.T + t, with_scale=True)
    print(f"umeyama: scale {s2:.6f} (true {s}), rotation error {np.abs(R2 - R).max():.1e}")


if __name__ == "__main__":
    main()
