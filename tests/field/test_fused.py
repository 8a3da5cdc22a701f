"""The fused C kernels (neslam.field.fused) against the PyTorch ops they replace."""

import copy

import pytest
import torch

from neslam.field import FieldConfig, NeuralField, fused
from neslam.field.decoders import SkipMLP
from neslam.field.grids import trilinear_table, twice_differentiable

pytestmark = pytest.mark.skipif(fused.library() is None, reason="no C compiler here")


def _grads(out, inputs, seed=0):
    g = torch.Generator().manual_seed(seed)
    loss = sum((o * torch.randn(o.shape, generator=g)).sum() for o in out)
    return torch.autograd.grad(loss, inputs)


@pytest.mark.parametrize("in_dim, out_dim, layers, skip", [
    (64, 1, 5, 2), (160, 3, 5, 2), (40, 2, 3, -1), (40, 1, 1, 0), (33, 3, 4, 3)])
def test_skip_mlp_matches_torch_values_and_gradients(in_dim, out_dim, layers, skip):
    torch.manual_seed(0)
    ref = SkipMLP(in_dim, 32, layers, skip, out_dim, kernel="torch")
    fast = copy.deepcopy(ref)
    fast.kernel = "auto"
    x = torch.randn(1003, in_dim, requires_grad=True)  # not a multiple of the C block size
    out_r, out_f = ref(x), fast(x)
    for a, b in zip(out_f, out_r):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    g_r = _grads(out_r, [x, *ref.parameters()])
    g_f = _grads(out_f, [x, *fast.parameters()])
    for a, b in zip(g_f, g_r):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    with torch.no_grad():
        for a, b in zip(fast(x), ref(x)):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_skip_mlp_gradient_of_one_output_alone():
    """Only the hidden output (or only the head) used: the other's gradient is None."""
    torch.manual_seed(1)
    ref = SkipMLP(48, 32, 5, 2, 1, kernel="torch")
    fast = copy.deepcopy(ref)
    fast.kernel = "auto"
    x = torch.randn(77, 48, requires_grad=True)
    for pick in (0, 1):
        (g_f,) = torch.autograd.grad(fast(x)[pick].square().sum(), [x])
        (g_r,) = torch.autograd.grad(ref(x)[pick].square().sum(), [x])
        torch.testing.assert_close(g_f, g_r, rtol=1e-4, atol=1e-6)


def test_skip_mlp_stays_on_torch_where_it_must():
    """float64 (gradcheck), and second derivatives (the Eikonal term), take PyTorch ops."""
    torch.manual_seed(2)
    mlp = SkipMLP(8, 32, 3, 1, 1).double()
    x = torch.randn(5, 8, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: mlp(v)[0], (x,))
    m32 = SkipMLP(8, 32, 3, 1, 1)
    x32 = torch.randn(5, 8, requires_grad=True)
    assert "FusedChain" in type(m32(x32)[0].grad_fn).__name__
    with twice_differentiable():
        assert "FusedChain" not in type(m32(x32)[0].grad_fn).__name__
        grid = torch.randn(8, 3, requires_grad=True)
        out = trilinear_table(grid, (2, 2, 2), x32[:, :3].sigmoid())
        assert "FusedTrilinear" not in type(out.grad_fn).__name__


def test_trilinear_matches_torch_values_and_gradients():
    torch.manual_seed(0)
    dims = (7, 5, 6)
    table = torch.randn(7 * 5 * 6, 32, requires_grad=True)
    hi = torch.tensor([6.0, 4.0, 5.0])
    u = torch.rand(3000, 3) * (hi + 2) - 1  # some points beyond the border
    # on vertices, on the last vertex of an axis, on both borders exactly
    u[:5] = torch.tensor([[0.0, 0.0, 0.0], [6.0, 4.0, 5.0], [3.0, 2.0, 1.0], [6.0, 0.0, 2.5],
                          [-1.0, 10.0, 2.0]])
    u.requires_grad_(True)
    outs = {k: trilinear_table(table, dims, u, k) for k in ("torch", "auto")}
    torch.testing.assert_close(outs["auto"], outs["torch"], rtol=1e-5, atol=1e-6)
    g_r = _grads([outs["torch"]], [table, u])
    g_f = _grads([outs["auto"]], [table, u])
    for a, b in zip(g_f, g_r):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_trilinear_of_non_finite_points_stays_inside_the_table():
    table = torch.arange(8.0 * 3).view(8, 3)
    u = torch.tensor([[float("nan"), 0.5, 0.5], [float("inf"), -float("inf"), 0.0]])
    out = trilinear_table(table, (2, 2, 2), u)
    assert torch.isfinite(out).all()
    assert (out >= table.min()).all() and (out <= table.max()).all()


def test_field_query_matches_torch_and_repeats_bit_for_bit():
    torch.manual_seed(0)
    pts = torch.rand(500, 3) * 3
    fast = NeuralField.from_points(pts, FieldConfig())
    ref = NeuralField.from_points(pts, FieldConfig(kernel="torch"))
    ref.load_state_dict(fast.state_dict())
    x = torch.rand(4000, 3) * 3
    a, b = fast.query(x, "color"), ref.query(x, "color")
    for k in b:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-5)
    again = fast.query(x, "color")
    assert all(torch.equal(a[k], again[k]) for k in a)


def test_coarse_false_skips_only_the_coarse_level():
    torch.manual_seed(0)
    pts = torch.rand(500, 3) * 3
    field = NeuralField.from_points(pts, FieldConfig())
    x = torch.rand(300, 3) * 3
    full, lean = field.query(x, "fine"), field.query(x, "fine", coarse=False)
    assert "sdf_coarse" not in lean and set(lean) == set(full) - {"sdf_coarse"}
    for k in lean:
        assert torch.equal(lean[k], full[k])
    # the colour decoder reads the coarse feature: a colour query decodes it anyway
    assert "sdf_coarse" in field.query(x, "color", coarse=False)


def test_without_a_compiler_the_field_falls_back_to_torch(monkeypatch, tmp_path, caplog):
    monkeypatch.setattr(fused, "_LIBS", {})
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("NESLAM_CACHE", str(tmp_path / "cache"))
    assert fused.library(24) is None
    assert "PyTorch ops only" in caplog.text
    mlp = SkipMLP(8, 24, 3, 1, 1)
    ref = copy.deepcopy(mlp)
    ref.kernel = "torch"
    x = torch.randn(9, 8)
    assert torch.equal(mlp(x)[0], ref(x)[0])


def test_a_fresh_cache_compiles_the_kernel_once(monkeypatch, tmp_path):
    monkeypatch.setattr(fused, "_LIBS", {})
    monkeypatch.setenv("NESLAM_CACHE", str(tmp_path))
    assert fused.library(16) is not None
    built = sorted((tmp_path / "kernels").glob("*.so"))
    assert len(built) == 1
    monkeypatch.setattr(fused, "_LIBS", {})  # a new process: the cached file is reused
    stamp = built[0].stat().st_mtime_ns
    assert fused.library(16) is not None
    assert built[0].stat().st_mtime_ns == stamp
    assert not list((tmp_path / "kernels").glob("tmp*"))


def test_hash_grid_matches_torch_values_and_gradients():
    from neslam.field.hashgrid import HashGrid

    torch.manual_seed(0)
    grid = HashGrid(4, 4, 12, 0.16, 0.02, init_std=0.1, kernel="torch")
    x = torch.rand(3000, 3) * 8 - 4
    x[:3] = torch.tensor([[0.0, 0.0, 0.0], [-0.16, 0.32, 1.0], [0.02, 0.04, -0.06]])  # vertices
    x.requires_grad_(True)
    ref = grid(x)
    g_r = _grads([ref], [grid.feat, x])
    grid.kernel = "auto"
    got = grid(x)
    assert "FusedHash" in type(got.grad_fn).__name__
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    for a, b in zip(_grads([got], [grid.feat, x]), g_r):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("skip", [2, -1])
def test_frozen_skip_mlp_keeps_masks_only_and_matches_torch(skip):
    """Frozen decoders (tracking, the geometry decoders in mapping) keep just the units'
    masks for the backward pass, and their backward writes only the input's gradient (with
    and without a skip layer's columns): the input gradient is the same."""
    torch.manual_seed(3)
    ref = SkipMLP(64, 32, 5, skip, 1, kernel="torch").requires_grad_(False)
    fast = copy.deepcopy(ref)
    fast.kernel = "auto"
    x = torch.randn(501, 64, requires_grad=True)
    out = fast(x)
    saved = out[0].grad_fn.saved_tensors
    assert saved[0].dtype == torch.uint8  # the masks, not the float activations
    for a, b in zip(_grads(out, [x]), _grads(ref(x), [x])):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
