"""Keypoints + NeRF-style self-supervised refinement, outside SLAM, offline in seconds.

The "map" here is an analytic textured plane (``textured_plane_renderer``); in NeSLAM it is
the neural field's ``render_image``. Any ``render_fn(T_wc, intrinsics) -> (color, depth)``
works. Steps: detect keypoints on a keyframe, refine the detector on virtual views of a few
keyframes, match two frames by descriptor and evaluate the ICP keypoint loss.
"""

import numpy as np
import torch

from neslam.geometry import Intrinsics, relative_pose
from neslam.nets.keypoint_matching import keypoint_icp_loss, mutual_nn_match
from neslam.nets.keypoint_net import KeypointNet
from neslam.nets.keypoint_refiner import KeypointRefiner, textured_plane_renderer
from neslam.nets.synthetic_shapes import sample_shape

torch.set_num_threads(1)
rng = np.random.default_rng(0)
texture = np.concatenate([sample_shape(rng, 120, 160, p, noise=False)[0]
                          for p in ("checkerboard", "cube", "polygon")], axis=1)
render = textured_plane_renderer(texture, plane_z=2.0, half_extent=(3.0, 0.8))
intr = Intrinsics(120.0, 120.0, 79.5, 59.5, 160, 120)

net = KeypointNet.from_pretrained()
refiner = KeypointRefiner(net, render, n_views=3, steps=3, seed=0)


def pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


for x in (-1.0, 0.0, 1.0):  # three keyframes along the wall
    color, depth = render(pose(x), intr)
    out = refiner.refine(color, depth, pose(x), intr)
    print(f"keyframe x={x:+.1f}: L_p {out['loss_before']:.3f} -> {out['loss_after']:.3f}, "
          f"{out['n_keypoints']} pseudo-label keypoints")

# two frames 20 cm apart: descriptor matches, and the ICP loss (paper: project the previous
# keypoints with the pose estimate, pair each with the closest current keypoint)
(c0, d0), (c1, _) = render(pose(0.0), intr), render(pose(0.2), intr)
k0, k1 = net.detect(c0, k=200, threshold=0.003), net.detect(c1, k=200, threshold=0.003)
m = mutual_nn_match(k0["desc"], k1["desc"])
K = torch.from_numpy(intr.matrix())
D0 = torch.from_numpy(d0)
T_true = relative_pose(torch.from_numpy(pose(0.2)), torch.from_numpy(pose(0.0)))
for name, T in (("true pose", T_true), ("identity", torch.eye(4, dtype=torch.float64))):
    icp = keypoint_icp_loss(k0["uv"], D0, k1["uv"], T, K)
    print(f"ICP loss at {name}: {icp.item():.2f} px")
print(f"{len(k0['uv'])} / {len(k1['uv'])} keypoints, {len(m)} mutual descriptor matches")
