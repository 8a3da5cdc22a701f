"""KeypointRefiner: labels from virtual views carried back through depth, and L_p steps."""

import numpy as np
import pytest
import torch

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, warp_homography
from neslam.nets.keypoint_net import KeypointNet, KeypointNetConfig, to_gray
from neslam.nets.keypoint_refiner import KeypointRefiner, textured_plane_renderer
from neslam.nets.synthetic_shapes import sample_shape

INTR = Intrinsics(80.0, 80.0, 39.5, 31.5, 80, 64)
Z = 2.0


def _setup(seed=0):
    torch.manual_seed(seed)
    net = KeypointNet(KeypointNetConfig((4, 8, 8, 16), 16, 8)).eval()
    tex, _ = sample_shape(np.random.default_rng(seed), 120, 160, "checkerboard", noise=False)
    render = textured_plane_renderer(tex, plane_z=Z, half_extent=(1.6, 1.2))
    color, depth = render(np.eye(4), INTR)
    return net, render, color, depth


def test_plane_renderer_depth_is_plane_distance():
    _, render, color, depth = _setup()
    np.testing.assert_allclose(depth, Z, rtol=1e-6)
    T = np.eye(4)
    T[2, 3] = 0.5
    _, d2 = render(T, INTR)
    np.testing.assert_allclose(d2, Z - 0.5, rtol=1e-6)


class _IntensityNet(torch.nn.Module):
    """Stub detector whose heatmap is the grey image: strong, known structure to track."""

    def __init__(self):
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def forward(self, x):
        return {"heatmap": x + 0 * self.dummy}


def test_labels_are_virtual_detections_carried_back():
    # a camera translation parallel to a fronto-parallel plane shifts the image by
    # fx * tx / Z pixels: the refiner's depth + pose unwarp must undo exactly that shift
    _, render, color, depth = _setup(1)
    ref = KeypointRefiner(_IntensityNet(), render, n_views=1, threshold=2.0)
    T_pert = np.eye(4)
    T_pert[0, 3] = 0.2  # 8 px
    ref.sample_perturbation = lambda: torch.from_numpy(T_pert)
    lab = ref.make_labels(color, depth, np.eye(4), INTR)
    c_v, _ = render(T_pert, INTR)
    h_kf, h_v = to_gray(color), to_gray(c_v)
    # keyframe pixel u sees what the virtual view shows at u - 8
    shift = torch.tensor([[1.0, 0, INTR.fx * 0.2 / Z], [0, 1, 0], [0, 0, 1]])
    h_v_kf, _ = warp_homography(h_v, shift)
    inner = (slice(None), slice(None), slice(4, -4), slice(12, -4))
    torch.testing.assert_close(lab["heatmap"][inner], ((h_kf + h_v_kf) / 2)[inner],
                               atol=2e-3, rtol=0)
    wrong, _ = warp_homography(h_v, torch.linalg.inv(shift))
    assert (lab["heatmap"][inner] - ((h_kf + wrong) / 2)[inner]).abs().max() > 0.1
    # the 8 leftmost columns have no virtual-view support: only the keyframe counts there
    torch.testing.assert_close(lab["heatmap"][..., 4:-4, :6], h_kf[..., 4:-4, :6])
    assert lab["valid"].float().mean() > 0.6


def test_inconsistent_render_depth_is_dropped():
    net, render, color, depth = _setup(2)

    def wrong_depth(T, intr):
        c, d = render(T, intr)
        return c, d * 1.3  # the "map" disagrees with the keyframe geometry

    ref = KeypointRefiner(net, wrong_depth, n_views=2)
    lab = ref.make_labels(color, depth, np.eye(4), INTR)
    assert int(lab["valid"].sum()) == 0
    ok = KeypointRefiner(net, render, n_views=2).make_labels(color, depth, np.eye(4), INTR)
    assert int(ok["valid"].sum()) > 0


def test_refine_steps_lower_the_keypoint_loss():
    net, render, color, depth = _setup(3)
    ref = KeypointRefiner(net, render, n_views=2, steps=4, lr=3e-3, seed=0)
    out = ref.refine(color, depth, np.eye(4), INTR)
    assert out["loss_after"] < out["loss_before"]
    assert out["valid_cells"] > 0


def test_refine_is_deterministic():
    outs = []
    for _ in range(2):
        net, render, color, depth = _setup(4)
        ref = KeypointRefiner(net, render, n_views=1, steps=1, seed=5)
        outs.append(ref.refine(color, depth, np.eye(4), INTR))
    assert outs[0] == outs[1]


def test_refine_bad_input():
    net, render, color, depth = _setup(5)
    ref = KeypointRefiner(net, render)
    with pytest.raises(ShapeError):
        ref.refine(color[:10], depth, np.eye(4), INTR)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ShapeError, match="finite"):
        ref.refine(color, depth, bad, INTR)
    with pytest.raises(ValueError, match="render_fn"):
        KeypointRefiner(net).refine(color, depth, np.eye(4), INTR)


def test_detector_only_refinement_keeps_the_descriptors():
    for train, desc_moves in (("detector", False), ("all", True)):
        net, render, color, depth = _setup(3)
        before = {k: v.clone() for k, v in net.state_dict().items()}
        out = KeypointRefiner(net, render, n_views=2, steps=4, lr=3e-3, seed=0,
                              train=train).refine(color, depth, np.eye(4), INTR)
        assert out["loss_after"] < out["loss_before"]
        after = net.state_dict()
        det = any(not torch.equal(before[k], after[k]) for k in before if k.startswith("det."))
        rest = any(not torch.equal(before[k], after[k]) for k in before
                   if k.startswith(("enc", "desc.")) and after[k].is_floating_point()
                   and "running" not in k)
        assert det and rest == desc_moves, train
    with pytest.raises(ValueError, match="train"):
        KeypointRefiner(net, render, train="descriptor")


def test_field_render_with_a_warped_keyframe_prior_needs_one_pass():
    from neslam.geometry import make_pose
    from neslam.nets.keypoint_refiner import field_render_fn
    from tests.render.test_image import INTR, TiltedPlaneField, analytic_depth

    class Counting(TiltedPlaneField):
        points = 0

        def query(self, x, stage="fine", coarse=True):
            Counting.points += x.reshape(-1, 3).shape[0]
            return super().query(x, stage)

    field = Counting()
    kf_depth = analytic_depth(field, INTR)  # the keyframe sits at the origin
    T_v = make_pose(torch.eye(3), torch.tensor([0.03, -0.02, 0.0])).numpy()
    used = {}
    for name, prior in (("rendered", None), ("warped", (kf_depth, torch.eye(4), INTR))):
        Counting.points = 0
        _, depth = field_render_fn(field, 0.1, 6.0, prior_from=prior, prior_passes=2)(T_v, INTR)
        used[name] = Counting.points
        # the plane seen from the virtual camera: shift the rays' origin
        from neslam.geometry import pixel_grid, pixel_rays

        o, d = pixel_rays(pixel_grid(INTR.height, INTR.width).reshape(1, -1, 2),
                          INTR.matrix_tensor(), torch.as_tensor(T_v).float()[None])
        truth = ((field.c - o[0] @ field.n) / (d[0] @ field.n)).reshape(INTR.height, INTR.width)
        assert (depth - truth).abs()[2:-2, 2:-2].max() < 0.02, name
    # the prior covers all but the new border: close to half the points of two passes
    assert used["warped"] < 0.65 * used["rendered"]
