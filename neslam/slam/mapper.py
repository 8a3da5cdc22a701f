"""Mapping: optimise the feature grids (and colour decoder) on an active window of keyframes.

One :meth:`Mapper.optimize` call runs NeSLAM's three stages (Sec. III-E):

1. ``mid``   - mid grid only, fine depth loss (the mid SDF alone);
2. ``fine``  - mid + fine grids, fine depth loss;
3. ``color`` - all grids + colour decoder, ``L_D^f + L_D^c + lambda_c L_c + lambda_e L_eik``.

The geometry decoders are frozen. With ``mapping.pose_lr`` > 0 the colour stage also refines
the window's keyframe poses (bundle adjustment, NICE-SLAM's BA option): the rays are built from
the poses being optimised, and the poses descend the tracking loss of the rendered rays while
the map descends the mapping loss. Frame 0 stays fixed, as it anchors the map. Otherwise poses
are fixed.
"""

from __future__ import annotations

import copy
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import torch

from neslam.geometry import pixel_rays
from neslam.render import sample_along_rays
from neslam.render.losses import color_l1, depth_nll_loss, eikonal_loss
from neslam.render.volume import composite, query_samples
from neslam.slam.bundle_adjustment import WindowPoses
from neslam.slam.keyframes import Keyframe
from neslam.slam.pose_losses import pose_loss


@dataclass
class RayBatch:
    """``P`` rays with their targets: origins, dirs ``(P, 3)``, depth / std ``(P,)``,
    colour ``(P, 3)``."""

    origins: torch.Tensor
    dirs: torch.Tensor
    depth: torch.Tensor
    std: torch.Tensor
    color: torch.Tensor

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    def head(self, n: int) -> RayBatch:
        """The first ``n`` rays (the batch is drawn in random order, so any prefix is uniform)."""
        return self.rows(slice(0, n))

    def rows(self, sl: slice) -> RayBatch:
        """The rays of ``sl``."""
        return RayBatch(self.origins[sl], self.dirs[sl], self.depth[sl], self.std[sl],
                        self.color[sl])


def sample_window_rays(window: list[Keyframe], n: int, generator=None,
                       current_ratio: float = 0.0, poses: torch.Tensor | None = None) -> RayBatch:
    """``n`` rays drawn uniformly among all valid-depth pixels of the window (with replacement).

    Uniform over pixels, not over frames: a keyframe that saw more surface gets more rays.
    ``current_ratio`` of them are reserved for the last frame of the window (the current
    one): a camera that turns fast sees much new surface per mapping call, and a uniform
    draw over ten keyframes leaves it a tenth of the rays. ``poses (len(window), 4, 4)``
    replaces the keyframes' poses (bundle adjustment: the rays then carry their gradient).
    """
    counts = torch.tensor([kf.n_valid for kf in window])
    if int(counts.sum()) == 0:
        raise ValueError("mapping window has no pixel with valid depth")
    n_cur = int(round(n * current_ratio)) if counts[-1] > 0 else 0
    which, offset = _draw(counts, n - n_cur, generator)
    if n_cur:
        last = len(window) - 1
        which = torch.cat([which, torch.full((n_cur,), last, dtype=which.dtype)])
        offset = torch.cat([offset, torch.randint(int(counts[-1]), (n_cur,),
                                                  generator=generator)])
    o_all, d_all, dep, std, col = [], [], [], [], []
    for k in torch.unique(which).tolist():
        kf = window[k]
        pix = kf.valid_idx[offset[which == k].to(kf.valid_idx.device)]
        o, d = _pixel_rays_of(kf, pix, kf.pose if poses is None else poses[k])
        o_all.append(o)
        d_all.append(d)
        dep.append(kf.depth.reshape(-1)[pix])
        std.append(kf.std.reshape(-1)[pix])
        col.append(kf.color.reshape(-1, 3)[pix])
    return RayBatch(torch.cat(o_all), torch.cat(d_all), torch.cat(dep), torch.cat(std),
                    torch.cat(col))


def _draw(counts: torch.Tensor, n: int, generator=None) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` draws uniform over all pixels of frames holding ``counts (F,)`` pixels each: the
    frame ``(n,)`` and the pixel's place in that frame's list ``(n,)``."""
    cum = torch.cumsum(counts, 0)
    g = torch.randint(int(cum[-1]), (n,), generator=generator)
    which = torch.searchsorted(cum, g, right=True)
    return which, g - (cum[which] - counts[which])


def _pixel_rays_of(kf: Keyframe, pix: torch.Tensor, pose: torch.Tensor):
    """Origins and directions ``(P, 3)`` of ``kf``'s flat pixel indices ``pix`` at ``pose``."""
    W = kf.intrinsics.width
    uv = torch.stack([pix % W, pix // W], -1).to(pose.dtype)
    K = kf.intrinsics.matrix_tensor(pose.device, pose.dtype)
    o, d = pixel_rays(uv[None], K, pose[None])
    return o[0], d[0]


def sample_window_holes(window: list[Keyframe], n: int, std: float,
                        generator=None) -> RayBatch | None:
    """``n`` rays drawn uniformly among the window's pixels without depth that hold image
    content (:meth:`Keyframe.holes`), their depth the nearest pixel's and their std ``std``;
    None when the window has none."""
    holes = [kf.holes() for kf in window]
    counts = torch.tensor([int(h[0].numel()) for h in holes])
    if int(counts.sum()) == 0 or n <= 0:
        return None
    which, offset = _draw(counts, n, generator)
    o_all, d_all, dep, col = [], [], [], []
    for k in torch.unique(which).tolist():
        kf, (idx, fill) = window[k], holes[k]
        sel = offset[which == k].to(idx.device)
        o, d = _pixel_rays_of(kf, idx[sel], kf.pose)
        o_all.append(o)
        d_all.append(d)
        dep.append(fill[sel])
        col.append(kf.color.reshape(-1, 3)[idx[sel]])
    depth = torch.cat(dep)
    return RayBatch(torch.cat(o_all), torch.cat(d_all), depth, torch.full_like(depth, std),
                    torch.cat(col))


def projective_sdf_target(t: torch.Tensor, depth: torch.Tensor, band: float,
                          truncation: float) -> tuple[torch.Tensor, torch.Tensor]:
    """SDF target and mask ``(P, K)`` at ray samples ``t`` from the observed depth ``(P,)``.

    In front of the surface and within ``band`` behind it, the target is the projective
    distance ``D - t`` truncated at ``truncation`` (the decoders' range); samples further
    behind are unobserved and masked out.
    """
    d = depth[:, None]
    return torch.clamp(d - t, max=truncation), t < d + band


SDF_KEYS = ("sdf_coarse", "sdf_mid", "sdf")
GEOMETRY_GRIDS = ("coarse", "mid", "fine", "detail")


def sdf_l1_sum(q: dict, t: torch.Tensor, depth: torch.Tensor, band: float,
               truncation: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Summed L1 of the coarse, mid and fine SDF of ``q`` (a query at the ``(P, K)`` samples
    ``t``) against :func:`projective_sdf_target`, and the number of supervised samples."""
    target, seen = projective_sdf_target(t, depth, band, truncation)
    target, seen = target.reshape(-1), seen.reshape(-1)
    loss = 0.0
    for key in SDF_KEYS:
        loss = loss + torch.where(seen, (q[key] - target).abs(), torch.zeros_like(target)).sum()
    return loss, seen.sum()


def sdf_supervision(field, origins, dirs, t, depth, band: float) -> torch.Tensor:
    """Mean L1 of the coarse, mid and fine SDF against :func:`projective_sdf_target`.

    Not in the paper, which uses rendering losses only. Its decoders here were pretrained
    with exactly this L1 on all three levels (neslam.field.pretrain), and with rendering
    losses alone a fresh map barely moved (measured on an 80x60 room: 227 -> 195 cm depth
    error after 60 iterations, most seeds never leaving "opaque everywhere"), so this term
    is what lets a few CPU iterations build a usable map, as in Co-SLAM / ESLAM.
    """
    q = query_samples(field, origins, dirs, t, "fine")
    loss, n = sdf_l1_sum(q, t, depth, band, field.cfg.truncation)
    return loss / n.clamp_min(1)


def stage_of(it: int, iters: int, mid_ratio: float, fine_ratio: float) -> str:
    """Stage of iteration ``it`` of ``iters``: ``mid`` -> ``fine`` -> ``color``."""
    if it < int(iters * mid_ratio):
        return "mid"
    if it < int(iters * fine_ratio):
        return "fine"
    return "color"


@dataclass
class MappingStats:
    iters: int = 0
    seconds: float = 0.0
    calls: int = 0
    last_losses: dict = field(default_factory=dict)
    rolled_back: int = 0  # calls whose map went non-finite and was restored
    skipped_nonfinite: int = 0  # iterations whose loss was non-finite

    @property
    def ms_per_iter(self) -> float:
        return 1000.0 * self.seconds / max(self.iters, 1)


class Mapper:
    """Optimises ``field`` on keyframe windows with a run's ``mapping`` and ``render`` config
    sections; ``tracking`` gives bundle adjustment its pose loss. ``mapping_only`` runs map
    at given poses and adjust none."""

    def __init__(self, field, mapping, render, tracking, seed: int = 0,
                 mapping_only: bool = False):
        self.field = field
        self.mapping, self.render, self.tracking = mapping, render, tracking
        # pixel picks are drawn on the CPU, ray samples on the field's device
        self.gen_cpu = torch.Generator().manual_seed(seed)
        device = field.bounds.device
        self.gen_dev = torch.Generator(device=device).manual_seed(seed + 1)
        self.stats = MappingStats()
        self.refined: dict = {}  # {frame index: pose (4, 4)} the last call moved
        # mapping-only runs map at the ground-truth poses: nothing to adjust
        self.ba = (WindowPoses(mapping.pose_lr)
                   if mapping.pose_lr > 0 and not mapping_only else None)

    @classmethod
    def from_config(cls, field, cfg, seed: int = 0) -> Mapper:
        """The mapper of a whole ``SLAMConfig`` (it keeps the sections it reads)."""
        return cls(field, cfg.mapping, cfg.render, cfg.tracking, seed, cfg.mapping_only)

    def _optimizer(self) -> tuple[torch.optim.Adam, dict]:
        f, m = self.field, self.mapping
        # grid_parameters("fine") is mid + fine; the stages need them as separate lr groups
        groups = {lvl: [f.grids[lvl].feat] for lvl in ("coarse", "mid", "fine", "color", "detail")
                  if lvl in f.grids}
        groups["decoder"] = f.color_decoder_parameters()
        groups["beta"] = [f.beta]
        # the fused step updates the map's millions of values in one pass per tensor, not in
        # one pass per elementwise op
        fused = self.field.bounds.device.type in ("cpu", "cuda")
        opt = torch.optim.Adam([{"params": v, "lr": 0.0, "name": k} for k, v in groups.items()],
                               betas=(0.9, 0.999), fused=fused)
        lrs = {
            "mid": {"mid": m.lr_mid},
            "fine": {"mid": m.lr_mid_joint, "fine": m.lr_fine, "detail": m.lr_detail},
            "color": {"coarse": m.lr_coarse, "mid": m.lr_mid_joint, "fine": m.lr_fine,
                      "detail": m.lr_detail, "color": m.lr_color, "decoder": m.lr_decoder,
                      "beta": m.lr_beta},
        }
        return opt, lrs

    def grow_bounds(self, points_w: torch.Tensor) -> bool:
        """Grow the grids to cover new observations (before building an optimiser)."""
        return self.field.ensure_bounds(points_w, self.mapping.bounds_margin)

    def rays_per_iter(self) -> int:
        """Rays drawn per iteration: the rendered ``n_pixels`` and the SDF-supervised
        ``sdf_rays``, which share a prefix (either may be the larger)."""
        m = self.mapping
        return max(m.n_pixels, m.sdf_rays if m.sdf_weight > 0 else 0)

    def loss(self, rays: RayBatch, stage: str) -> tuple[torch.Tensor, dict]:
        """Mapping loss of one ray batch at ``stage`` and its parts (floats).

        The first ``mapping.n_pixels`` rays are volume-rendered; the first ``mapping.sdf_rays``
        get the direct SDF supervision, which costs no colour decoding and no compositing,
        so it can cover more of the window per iteration than rendering does.
        """
        loss, parts, _ = self._loss(rays, stage)
        return loss, parts

    def _depth_nll(self, d_hat, var_hat, d, s) -> torch.Tensor:
        """The depth NLL with the rendered variance floored at ``mapping.min_render_std``^2;
        ``mapping.nll_mask`` picks what the paper's mask compares with S (see the knob)."""
        m = self.mapping
        v_min = m.min_render_std ** 2
        if m.nll_mask == "paper":
            return depth_nll_loss(d_hat, var_hat, d, s, var_floor=v_min)
        return depth_nll_loss(d_hat, var_hat.clamp_min(v_min), d, s,
                              masked=m.nll_mask == "floored")

    def _hole_loss(self, holes: RayBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour L1 and depth NLL of rays from pixels without depth (:func:`sample_window_holes`):
        the colour the sensor saw where it measured no depth, placed near the nearest measured
        depth with a wide S, so the map renders something there instead of empty space."""
        r, m = self.render, self.mapping
        near = torch.full((len(holes),), r.near, device=holes.depth.device)
        t = sample_along_rays(near, torch.full_like(near, r.far), m.hole_strat, m.hole_surface,
                              prior_depth=holes.depth, prior_std=holes.std,
                              generator=self.gen_dev, perturb=True)
        q = query_samples(self.field, holes.origins, holes.dirs, t, "color")
        out = composite(self.field, q, t, holes.dirs, "color")
        l_d = self._depth_nll(out["depth"], out["var"], holes.depth, holes.std)
        return color_l1(out["color"], holes.color), l_d

    def _loss(self, rays: RayBatch, stage: str, with_pose: bool = False,
              holes: RayBatch | None = None, surface: RayBatch | None = None):
        """:meth:`loss`, and with ``with_pose`` (colour stage) the tracking loss of its
        rendered rays (else None). ``holes``: colour-stage rays without depth; ``surface``:
        colour-stage pixels whose colour is checked at their depth (``surface_color_*``)."""
        r, m = self.render, self.mapping
        n_all = len(rays)
        sample_std = torch.clamp(rays.std, min=r.surface_std_min)
        near = torch.full((n_all,), r.near, device=rays.depth.device)
        t_all = sample_along_rays(near, torch.full_like(near, r.far), r.n_strat, r.n_surface,
                                  prior_depth=rays.depth, prior_std=sample_std,
                                  generator=self.gen_dev, perturb=True)
        n = min(m.n_pixels, n_all)
        # the SDF and Eikonal terms only mean something for an SDF: the occupancy field (the
        # "w/o SDF" ablation) maps with the rendering losses alone, as NICE-SLAM does
        sdf = self.field.cfg.sdf
        k = min(m.sdf_rays, n_all) if sdf and m.sdf_weight > 0 and m.sdf_rays > 0 else 0
        rays_r, t = rays.head(n), t_all[:n]
        # One decoding serves the rendering and the SDF supervision of the same samples; the
        # supervision needs the fine SDF even in the mid stage, which renders sdf_mid from it.
        q = query_samples(self.field, rays_r.origins, rays_r.dirs, t,
                          "color" if stage == "color" else ("fine" if k else stage))
        out = composite(self.field, q, t, rays_r.dirs, stage)
        # A ray that stops at its first sample has S_hat^2 ~ 0, and (D_hat - D)^2 / S_hat^2
        # then swamps every other term; the variance floor keeps the NLL a bounded weighted L2.
        l_f = self._depth_nll(out["depth"], out["var"], rays_r.depth, rays_r.std)
        parts = {"depth_fine": l_f}
        loss = l_f
        if k:
            trunc = self.field.cfg.truncation
            d_k = rays.depth[:k]
            # uniform over the whole observed segment: the render samples crowd the surface
            # and leave most of the free-space grid vertices unsupervised
            u = torch.rand(k, m.sdf_samples, generator=self.gen_cpu).to(d_k)
            t_free = r.near + u * (d_k[:, None] + m.sdf_band - r.near)
            j = min(k, n)  # supervised rays whose render samples are already decoded
            # (query, samples, depth) of: the free-space samples, the decoded render samples,
            # and the render samples of supervised rays past the rendered prefix
            groups = [(query_samples(self.field, rays.origins[:k], rays.dirs[:k], t_free,
                                     "fine"), t_free, d_k),
                      ({key: q[key].view(n, -1)[:j].reshape(-1) for key in SDF_KEYS},
                       t[:j], d_k[:j])]
            if k > n:
                groups.append((query_samples(self.field, rays.origins[n:k], rays.dirs[n:k],
                                             t_all[n:k], "fine"), t_all[n:k], d_k[n:]))
            sums = [sdf_l1_sum(q_g, t_g, d_g, m.sdf_band, trunc) for q_g, t_g, d_g in groups]
            l_s = sum(s for s, _ in sums) / sum(c for _, c in sums).clamp_min(1)
            loss = loss + m.sdf_weight * l_s
            parts["sdf"] = l_s
        if stage == "color":
            l_c = self._depth_nll(out["depth_coarse"], out["var_coarse"], rays_r.depth,
                                  rays_r.std)
            l_rgb = color_l1(out["color"], rays_r.color)
            loss = loss + l_c + m.color_weight * l_rgb
            parts.update(depth_coarse=l_c, color=l_rgb)
            if holes is not None:
                l_hc, l_hd = self._hole_loss(holes)
                loss = loss + m.color_weight * l_hc + m.hole_depth_weight * l_hd
                parts.update(hole_color=l_hc, hole_depth=l_hd)
            if surface is not None and len(surface):
                # one decoded point per pixel, not a ray of samples: many more colour
                # samples per iteration, and the geometry is only read
                x = surface.origins + surface.dirs * surface.depth[:, None]
                l_sc = color_l1(self.field.surface_color(x.detach(), m.surface_color_decoder),
                                surface.color)
                loss = loss + m.surface_color_weight * l_sc
                parts["surface_color"] = l_sc
            if sdf and m.eikonal_weight > 0 and m.eikonal_points > 0:
                k = min(m.eikonal_points, n)
                # near-surface points: within the truncation band around the observed depth
                band = self.field.cfg.truncation
                u = torch.rand(k, generator=self.gen_cpu).to(rays.depth) * 2 - 1
                # detached: the Eikonal term shapes the field, it says nothing about poses
                x = (rays_r.origins[:k] + rays_r.dirs[:k]
                     * (rays_r.depth[:k] + band * u)[:, None]).detach()
                l_e = eikonal_loss(self.field, x)
                loss = loss + m.eikonal_weight * l_e
                parts["eikonal"] = l_e
        l_pose = None
        if with_pose and stage == "color":
            t_cfg = self.tracking
            l_pose, _ = pose_loss(out, rays_r.depth, rays_r.color, t_cfg.color_weight,
                                  t_cfg.min_valid_pixels)
        return loss, {k: float(v.detach()) for k, v in parts.items()}, l_pose

    def optimize(self, window: list[Keyframe], iters: int, on_iter=None,
                 final: bool = False, threads: int = 1) -> dict:
        """Run ``iters`` mapping iterations on ``window``; returns the last losses, with
        ``skipped_nonfinite`` (iterations whose loss was NaN / inf, not applied) and
        ``rolled_back`` (True when the map went non-finite anyway and was restored to what
        it was before the call).

        With ``mapping.pose_lr`` > 0 the keyframes' ``pose`` attributes are replaced by their
        refined poses (also in :attr:`refined`, by frame index). ``on_iter(done)``, when
        given, is called between iterations with the number done so far (1 .. iters - 1).
        ``final``: the refinement after the last frame (``mapping.final_*``): every iteration
        in the colour stage, ``mapping.final_pixels`` rays and ``mapping.final_hole_rays`` rays
        without depth each, the geometry grids' lr scaled by ``mapping.final_geometry_lr``, no
        bundle adjustment.
        ``threads`` > 1 (a call nothing runs beside, e.g. the first frame's): each batch is
        split over that many threads (:meth:`_split_grads`), where no bundle adjustment runs.
        """
        if not final:
            moves = self.ba is not None and any(self.ba.movable(window))
            return self._pooled(window, iters, on_iter, False, 1 if moves else threads)
        m = self.mapping
        n = m.final_pixels or m.n_pixels
        # the batch sizes are read from the config in _loss: a scaled copy for this call
        self.mapping = replace(
            m, n_pixels=n, sdf_rays=max(m.sdf_rays * n // m.n_pixels, 1),
            eikonal_points=m.eikonal_points * n // m.n_pixels, hole_rays=m.final_hole_rays,
            surface_color_points=m.surface_color_points * n // m.n_pixels)
        try:
            return self._pooled(window, iters, on_iter, True, m.final_threads)
        finally:
            self.mapping = m

    def _pooled(self, window, iters: int, on_iter, final: bool, threads: int) -> dict:
        """:meth:`_optimize` with each batch split over ``threads`` threads (1: not split)."""
        workers = self._split_workers(threads) if threads > 1 else None
        pool = ThreadPoolExecutor(len(workers)) if workers else None
        try:
            return self._optimize(window, iters, on_iter, final, workers, pool)
        finally:
            if pool is not None:
                pool.shutdown()

    def _split_workers(self, k: int) -> list[Mapper]:
        """``k`` shallow copies of this mapper, each with a ``1 / k`` share of the batch sizes
        and its own generators (seeded from this one's), for :meth:`_split_grads`."""
        m = self.mapping
        share = replace(
            m, n_pixels=max(m.n_pixels // k, 1), sdf_rays=m.sdf_rays // k,
            eikonal_points=m.eikonal_points // k, hole_rays=m.hole_rays // k,
            surface_color_points=m.surface_color_points // k)
        seeds = torch.randint(2**62, (k, 2), generator=self.gen_cpu).tolist()
        workers = []
        for a, b in seeds:
            w = copy.copy(self)
            w.mapping = share
            w.gen_cpu = torch.Generator().manual_seed(a)
            w.gen_dev = torch.Generator(device=self.gen_dev.device).manual_seed(b)
            workers.append(w)
        return workers

    def _split_grads(self, workers: list[Mapper], pool, rays: RayBatch, holes, params: list,
                     surface: RayBatch | None = None, stage: str = "color"):
        """The ``stage`` loss of ``rays`` split in ``len(workers)`` parts, one per thread
        (the C kernels and torch ops release the GIL), and its gradients ``params``: means
        over the parts, summed in a fixed order so a seed gives the same map twice."""
        k = len(workers)
        per, per_h = len(rays) // k, (len(holes) // k if holes is not None else 0)
        per_s = len(surface) // k if surface is not None else 0

        def work(j):
            h = holes.rows(slice(j * per_h, (j + 1) * per_h)) if holes is not None else None
            sc = (surface.rows(slice(j * per_s, (j + 1) * per_s)) if surface is not None
                  else None)
            loss, parts, _ = workers[j]._loss(rays.rows(slice(j * per, (j + 1) * per)),
                                              stage, False, h, sc)
            if not torch.isfinite(loss):
                return loss.detach(), parts, None
            return loss.detach(), parts, torch.autograd.grad(loss, params, allow_unused=True)

        outs = list(pool.map(work, range(k)))
        loss = sum(o[0] for o in outs) / k
        parts = {key: sum(o[1][key] for o in outs) / k for key in outs[0][1]}
        if any(o[2] is None for o in outs):
            return loss, parts, None
        grads = []
        for gs in zip(*(o[2] for o in outs)):
            have = [g for g in gs if g is not None]
            grads.append(sum(have[1:], have[0]) / k if have else None)
        return loss, parts, grads

    def _optimize(self, window, iters, on_iter, final, workers, pool) -> dict:
        m = self.mapping
        opt, lrs = self._optimizer()
        t0 = time.perf_counter()
        parts: dict = {}
        trained = [p for g in opt.param_groups for p in g["params"]]
        # the map before this call: a call that leaves a non-finite value in it is undone
        saved = [p.detach().clone() for p in trained]
        skipped = 0
        ba = self.ba is not None and not final and self.ba.begin(window)
        self.refined = {}
        # every grid gets gradients in every stage, and Adam moves its moments at lr 0: giving
        # a grid gradients only in the stages that train it (fresh moments, sign-sized first
        # steps) doubled the tiny room's tracking error (measured), though it was 15 % faster
        for it in range(iters):
            if on_iter is not None and it > 0:
                on_iter(it)
            stage = "color" if final else stage_of(it, iters, m.mid_ratio, m.fine_ratio)
            for group in opt.param_groups:
                group["lr"] = lrs[stage].get(group["name"], 0.0)
                if final and group["name"] in GEOMETRY_GRIDS:
                    group["lr"] *= m.final_geometry_lr
            # poses move only once the map has its colour stage, as in NICE-SLAM: the mid and
            # fine stages rebuild geometry the poses would otherwise chase
            use_ba = ba and stage == "color"
            rays = sample_window_rays(window, self.rays_per_iter(), self.gen_cpu,
                                      m.current_ratio, self.ba.poses() if use_ba else None)
            holes = (sample_window_holes(window, m.hole_rays, m.hole_std, self.gen_cpu)
                     if stage == "color" and m.hole_rays > 0 else None)
            surface = (sample_window_rays(window, m.surface_color_points, self.gen_cpu,
                                          m.current_ratio)
                       if stage == "color" and m.surface_color_points > 0 else None)
            if workers:
                loss, parts, grads = self._split_grads(workers, pool, rays, holes, trained,
                                                       surface, stage)
                l_pose = None
            else:
                loss, parts, l_pose = self._loss(rays, stage, use_ba, holes, surface)
            opt.zero_grad(set_to_none=True)
            if not torch.isfinite(loss) or (use_ba and not torch.isfinite(l_pose)):
                # A non-finite batch would poison Adam's moments: skip it.
                skipped += 1
                continue
            if use_ba:
                # The poses follow the tracking loss, not the mapping loss: the mapping NLL
                # ignores residuals within the prior's S and floors the rendered variance, so
                # on a map fitted to one view it barely changes with a 2 cm / 0.8 deg error
                # and Adam walks the pose away instead of back (measured on the tiny room)
                (g,) = torch.autograd.grad(l_pose, [self.ba.delta], retain_graph=True)
            if workers:
                for p, g in zip(trained, grads):
                    p.grad = g
            else:
                loss.backward()
            opt.step()
            if use_ba:
                self.ba.step(g)
        parts["skipped_nonfinite"] = skipped
        self.stats.skipped_nonfinite += skipped
        diverged = not all(bool(torch.isfinite(p).all()) for p in trained)
        parts["rolled_back"] = diverged
        if diverged:
            with torch.no_grad():
                for p, v in zip(trained, saved):
                    p.copy_(v)
            self.stats.rolled_back += 1
        if ba:
            self.refined = {} if diverged else self.ba.finish()
        if not final:  # the final pass is timed on its own (timing's final_mapping_s)
            self.stats.seconds += time.perf_counter() - t0
            self.stats.iters += iters
            self.stats.calls += 1
        self.stats.last_losses = parts
        return parts
