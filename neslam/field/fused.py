"""Fused C kernels of the field's hot path (``kernels/field_kernels.c``): the decoders' hidden
layers, the dense grids' trilinear lookup and the hash encoding, first-order differentiable,
with PyTorch as fallback and as the reference they are tested against.

The C source ships with the package and is compiled on first use with the system's C
compiler (``$CC``, else ``cc`` / ``gcc``) into ``$NESLAM_CACHE`` (default
``~/.cache/neslam``), keyed by the source, the flags, the compiler, the CPU and the hidden
width; it is called through ctypes, which releases the GIL, so the tracking and mapping
threads run it side by side. Where no compiler works, :func:`library` returns None once with
a warning and the field keeps the PyTorch path.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import torch

import neslam.field.grids as grids  # the module, not a name: grids imports this one too

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("kernels") / "field_kernels.c"
# the first that compiles: vector code for this CPU, else portable code
_FLAGS = (["-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp-simd"],
          ["-O3", "-march=native", "-fopenmp-simd"], ["-O3"])
_LOCK = threading.Lock()
_LIBS: dict[int, object] = {}  # hidden width -> ctypes library, or None when it cannot build


def cache_dir() -> Path:
    return Path(os.environ.get("NESLAM_CACHE", Path.home() / ".cache" / "neslam")) / "kernels"


def _cpu_id() -> str:
    """The CPU's model and feature flags: -march=native code must not be loaded on another
    CPU from a shared cache (its instructions may not exist there)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    return "|".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags"))}))


def _compile(hidden: int) -> ctypes.CDLL | None:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        log.warning("no C compiler (cc / gcc / $CC): the field runs on PyTorch ops only")
        return None
    src = SOURCE.read_bytes()
    cpu = _cpu_id()
    errors = []
    for flags in _FLAGS:
        args = [*flags, "-shared", "-fPIC", f"-DH={hidden}"]
        key = hashlib.sha1(src + " ".join([cc, platform.machine(), cpu, *args]).encode())
        key = key.hexdigest()
        out = cache_dir() / f"field_kernels_{key[:16]}.so"
        if not out.is_file():
            out.parent.mkdir(parents=True, exist_ok=True)
            # built beside its final name and renamed: another process never loads half a file
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
            os.close(fd)
            res = subprocess.run([cc, *args, str(SOURCE), "-o", tmp, "-lm"],
                                 capture_output=True, text=True)
            if res.returncode != 0:
                os.unlink(tmp)
                errors.append(res.stderr.strip().splitlines()[-1:] or [""])
                continue
            os.replace(tmp, out)
        try:
            lib = ctypes.CDLL(str(out))
        except OSError as e:
            errors.append([str(e)])
            continue
        p, i, l_ = ctypes.c_void_p, ctypes.c_int, ctypes.c_long
        lib.chain_forward.argtypes = [p, l_, i, i, p, p, p, p, i, p, p, p, p]
        lib.chain_backward.argtypes = [p, p, l_, i, p, p, i, p, p, p, i, p]
        lib.tri_forward.argtypes = [p, l_, l_, l_, l_, p, l_, p]
        lib.tri_backward.argtypes = [p, l_, l_, l_, l_, p, l_, p, p, p]
        lib.hash_forward.argtypes = [p, l_, l_, i, p, p, l_, p]
        lib.hash_backward.argtypes = [p, l_, l_, i, p, p, l_, p, p, p]
        for fn in (lib.chain_forward, lib.chain_backward, lib.tri_forward, lib.tri_backward,
                   lib.hash_forward, lib.hash_backward):
            fn.restype = None
        return lib
    log.warning(f"the fused field kernels did not compile ({errors[-1][0]}): the field runs "
                f"on PyTorch ops only")
    return None


def library(hidden: int = 32):
    """The compiled kernels for decoders of width ``hidden``, or None (PyTorch only)."""
    with _LOCK:
        if hidden not in _LIBS:
            try:
                _LIBS[hidden] = _compile(hidden)
            except OSError as e:  # an unwritable cache, a compiler that cannot start
                log.warning(f"the fused field kernels are unavailable ({e}): PyTorch ops only")
                _LIBS[hidden] = None
        return _LIBS[hidden]


def usable(x: torch.Tensor) -> bool:
    """The fused path takes float32 tensors in CPU memory."""
    return x.device.type == "cpu" and x.dtype == torch.float32


def kernels_for(kernel: str, *tensors: torch.Tensor, hidden: int = 32):
    """The library to run an op on ``tensors`` with, or None for PyTorch ops: ``kernel`` is
    "torch", a tensor is not float32 on the CPU, a second derivative is asked for
    (:func:`~neslam.field.grids.twice_differentiable`), or nothing compiled."""
    if kernel != "auto" or grids.second_order() or not all(usable(t) for t in tensors):
        return None
    return library(hidden)


def _ptr(t: torch.Tensor | None):
    """The address of ``t``'s data. The caller keeps ``t`` referenced until the C call returns:
    a temporary (``x.contiguous()`` inline) would be freed, and its memory reused, before."""
    return None if t is None else ctypes.c_void_p(t.data_ptr())


def _stacked(hidden_w, like: torch.Tensor) -> torch.Tensor:
    """The hidden weights as one contiguous ``(L - 1, H, H)`` block (a dummy when L = 1)."""
    if not hidden_w:
        return like.new_zeros(1, 1, 1)
    return torch.stack([v.detach() for v in hidden_w]).contiguous()


def chain_forward(lib, pre: torch.Tensor, skip: int, biases, hidden_w, head_w, head_b,
                  keep: str | None = None):
    """Layers after the first matmul: ``pre`` ``(N, H)`` (``(N, 2H)`` with a skip layer: its
    input columns' product) -> head output ``(N, O)``, last hidden ``(N, H)``, and what a
    backward pass needs: with ``keep="acts"`` the activations ``(L, N, H)``, with
    ``keep="masks"`` which units were active ``(L, N, H)`` (uint8; no weight gradient then),
    else None."""
    n, L, H = pre.shape[0], len(biases), biases[0].shape[0]
    pre = pre.detach().contiguous()
    b = torch.stack([v.detach() for v in biases]).contiguous()
    wt = _stacked(hidden_w, pre).transpose(1, 2).contiguous()
    wh, bh = head_w.detach().contiguous(), head_b.detach().contiguous()
    out = pre.new_empty(n, head_w.shape[0])
    hl = pre.new_empty(n, H)
    acts = pre.new_empty(L, n, H) if keep == "acts" else None
    masks = torch.empty(L, n, H, dtype=torch.uint8) if keep == "masks" else None
    lib.chain_forward(_ptr(pre), n, L, skip, _ptr(b), _ptr(wt), _ptr(wh), _ptr(bh),
                      head_w.shape[0], _ptr(out), _ptr(hl), _ptr(acts), _ptr(masks))
    return out, hl, acts if keep == "acts" else masks


class FusedChain(torch.autograd.Function):
    """Differentiable :func:`chain_forward` (first order): inputs ``pre``, the ``L`` biases,
    the ``L - 1`` hidden ``(H, H)`` weights (the skip layer's hidden columns), the head's
    weight and bias. Without a weight gradient to compute, only the units' masks are kept
    for the backward pass."""

    @staticmethod
    def forward(ctx, lib, skip, L, pre, *params):
        biases, hidden_w = params[:L], params[L:2 * L - 1]
        head_w, head_b = params[2 * L - 1:]
        ctx.weights = any(ctx.needs_input_grad[4:])
        out, hl, kept = chain_forward(lib, pre, skip, biases, hidden_w, head_w, head_b,
                                      "acts" if ctx.weights else "masks")
        ctx.lib, ctx.skip, ctx.L = lib, skip, L
        ctx.save_for_backward(kept, *hidden_w, head_w)
        return out, hl

    @staticmethod
    def backward(ctx, g_out, g_hl):
        kept, *hidden_w, head_w = ctx.saved_tensors
        L, skip, n, H = ctx.L, ctx.skip, kept.shape[1], kept.shape[2]
        acts, masks = (kept, None) if ctx.weights else (None, kept)
        w = _stacked(hidden_w, head_w)
        g_out = None if g_out is None else g_out.contiguous()
        g_hl = None if g_hl is None else g_hl.contiguous()
        need = ctx.needs_input_grad
        head_w = head_w.contiguous()  # named: see _ptr
        # a frozen chain (tracking, the geometry decoders) needs only the input's gradient
        gpre = head_w.new_empty(L, n, H) if any(need[4:]) else None
        g_pre = head_w.new_empty(n, 2 * H if skip > 0 else H) if need[3] else None
        ctx.lib.chain_backward(_ptr(acts), _ptr(masks), n, L, _ptr(w), _ptr(head_w),
                               head_w.shape[0], _ptr(g_out), _ptr(g_hl), _ptr(gpre), skip,
                               _ptr(g_pre))
        if gpre is None:
            return (None, None, None, g_pre, *[None] * (len(need) - 4))
        g_b = [gpre[l].sum(0) if need[4 + l] else None for l in range(L)]
        g_w = [gpre[l].t() @ acts[l - 1] if need[3 + L + l] else None for l in range(1, L)]
        go = g_out if g_out is not None else gpre.new_zeros(n, head_w.shape[0])
        g_hw = go.t() @ acts[L - 1] if need[3 + 2 * L] else None
        g_hb = go.sum(0) if need[4 + 2 * L] else None
        return (None, None, None, g_pre, *g_b, *g_w, g_hw, g_hb)


class FusedTrilinear(torch.autograd.Function):
    """``trilinear_table(table, dims, u)`` in C (first order in ``table`` and ``u``)."""

    @staticmethod
    def forward(ctx, lib, table, dims, u):
        table, u = table.detach().contiguous(), u.detach().contiguous()
        out = table.new_empty(u.shape[0], table.shape[1])
        lib.tri_forward(_ptr(table), table.shape[1], *dims, _ptr(u), u.shape[0], _ptr(out))
        ctx.lib, ctx.dims = lib, dims
        ctx.save_for_backward(table, u)
        return out

    @staticmethod
    def backward(ctx, grad):
        table, u = ctx.saved_tensors
        need_t, need_u = ctx.needs_input_grad[1], ctx.needs_input_grad[3]
        g_table = torch.zeros_like(table) if need_t else None
        g_u = torch.empty_like(u) if need_u else None
        if need_t or need_u:
            grad = grad.contiguous()
            ctx.lib.tri_backward(_ptr(table), table.shape[1], *ctx.dims, _ptr(u), u.shape[0],
                                 _ptr(grad), _ptr(g_table), _ptr(g_u))
        return None, g_table, None, g_u


class FusedHash(torch.autograd.Function):
    """:class:`~neslam.field.hashgrid.HashGrid` lookup in C: ``table`` ``(L * T, F)``,
    ``inv_voxel`` ``(L,)``, world points ``x`` ``(N, 3)`` -> ``(N, L * F)`` (first order in
    ``table`` and ``x``)."""

    @staticmethod
    def forward(ctx, lib, table, inv_voxel, x):
        table, x = table.detach().contiguous(), x.detach().contiguous()
        inv = inv_voxel.detach().float().contiguous()
        L, F = inv.shape[0], table.shape[1]
        out = table.new_empty(x.shape[0], L * F)
        lib.hash_forward(_ptr(table), F, table.shape[0] // L, L, _ptr(inv), _ptr(x), x.shape[0],
                         _ptr(out))
        ctx.lib = lib
        ctx.save_for_backward(table, inv, x)
        return out

    @staticmethod
    def backward(ctx, grad):
        table, inv, x = ctx.saved_tensors
        need_t, need_x = ctx.needs_input_grad[1], ctx.needs_input_grad[3]
        g_table = torch.zeros_like(table) if need_t else None
        g_x = torch.empty_like(x) if need_x else None
        if need_t or need_x:
            grad = grad.contiguous()
            L = inv.shape[0]
            ctx.lib.hash_backward(_ptr(table), table.shape[1], table.shape[0] // L, L, _ptr(inv),
                                  _ptr(x), x.shape[0], _ptr(grad), _ptr(g_table), _ptr(g_x))
        return None, g_table, None, g_x
