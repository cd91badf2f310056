"""Trainable surfel parameters (pre-activation), their Adam optimiser, densify / prune / reset.

Follows 2DGS `scene/gaussian_model.py` (densify_and_clone, densify_and_split, prune_points):
one Adam group per tensor (eps 1e-15); clone small surfels with large screen-space gradient,
split large ones into 2 children sampled on the surfel (scale / 1.6), prune transparent or
oversized surfels; opacity reset to min(o, 0.01) with the Adam moments of opacity zeroed.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.splat.ply import SplatModel
from sgpose_cli.splat.project import quat_to_rotmat
from sgpose_cli.splat.sh import num_sh_bases, rgb_to_sh0

NAMES = ("means", "quats", "log_scales", "logit_opacity", "sh0", "shN")
MIN_KEEP = 256


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


class Surfels:
    """Surfel tensors in metres (object frame) and their optimiser."""

    def __init__(self, params: dict[str, torch.Tensor], cfg: ReconConfig, extent: float):
        self.p = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        self.cfg = cfg
        self.extent = extent
        o = cfg.optim
        lrs = {"means": o.lr_means * extent, "quats": o.lr_quats, "log_scales": o.lr_scales,
               "logit_opacity": o.lr_opacity, "sh0": o.lr_sh0, "shN": o.lr_shN}
        self.opt = torch.optim.Adam([{"params": [self.p[k]], "lr": lrs[k], "name": k}
                                     for k in NAMES], eps=1e-15)
        n = len(self.p["means"])
        self.grad_acc = torch.zeros(n)
        self.grad_cnt = torch.zeros(n)
        self.max_radii = torch.zeros(n)

    @classmethod
    def from_points(cls, pts: np.ndarray, rgb: np.ndarray, cfg: ReconConfig, extent: float,
                    gen: torch.Generator) -> "Surfels":
        """2DGS create_from_pcd: scale from the 3-NN distances, random rotations, o = 0.1."""
        from scipy.spatial import cKDTree

        d, _ = cKDTree(pts).query(pts, k=4)
        rms = np.sqrt(np.mean(d[:, 1:] ** 2, axis=1)).clip(1e-7)
        n = len(pts)
        sh0 = rgb_to_sh0(torch.as_tensor(rgb, dtype=torch.float32)).reshape(n, 1, 3)
        params = {
            "means": torch.as_tensor(pts, dtype=torch.float32),
            "quats": torch.rand(n, 4, generator=gen),
            "log_scales": torch.log(torch.as_tensor(cfg.seeding.init_scale_mult * rms,
                                                    dtype=torch.float32))[:, None].repeat(1, 2),
            "logit_opacity": torch.full((n,), _logit(cfg.seeding.init_opacity)),
            "sh0": sh0,
            "shN": torch.zeros(n, num_sh_bases(cfg.optim.sh_degree) - 1, 3),
        }
        return cls(params, cfg, extent)

    # -- activated views -------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.p["means"])

    @property
    def opacity(self) -> torch.Tensor:
        return torch.sigmoid(self.p["logit_opacity"])

    @property
    def scales(self) -> torch.Tensor:
        return torch.exp(self.p["log_scales"])

    def sh(self, degree: int) -> torch.Tensor:
        """SH coefficients up to the active degree (N, (degree+1)^2, 3)."""
        return torch.cat([self.p["sh0"], self.p["shN"][:, :num_sh_bases(degree) - 1]], 1)

    # -- optimiser bookkeeping ---------------------------------------------------------------
    def set_means_lr(self, it: int) -> None:
        """Log-linear decay of the xyz learning rate over the whole run (2DGS)."""
        f = min(1.0, it / max(1, self.cfg.iterations))
        o = self.cfg.optim
        lr = math.exp((1 - f) * math.log(o.lr_means) + f * math.log(o.lr_means_final))
        for g in self.opt.param_groups:
            if g["name"] == "means":
                g["lr"] = lr * self.extent

    def _replace(self, fn_param, fn_state) -> None:
        """Swap every parameter for fn_param(old) and its Adam moments for fn_state(old)."""
        for g in self.opt.param_groups:
            old = g["params"][0]
            new = fn_param(g["name"], old.detach()).requires_grad_(True)
            st = self.opt.state.pop(old, None)
            if st:
                st["exp_avg"] = fn_state(st["exp_avg"])
                st["exp_avg_sq"] = fn_state(st["exp_avg_sq"])
                self.opt.state[new] = st
            g["params"][0] = new
            self.p[g["name"]] = new

    def keep(self, mask: torch.Tensor) -> None:
        """Drop the surfels where mask is False (parameters, moments, statistics)."""
        self._replace(lambda name, x: x[mask].clone(), lambda s: s[mask].clone())
        self.grad_acc, self.grad_cnt = self.grad_acc[mask], self.grad_cnt[mask]
        self.max_radii = self.max_radii[mask]

    def append(self, new: dict[str, torch.Tensor]) -> None:
        """Add surfels (their moments start at zero)."""
        self._replace(lambda name, x: torch.cat([x, new[name]]),
                      lambda s: torch.cat([s, s.new_zeros((len(new["means"]),) + s.shape[1:])]))
        k = len(new["means"])
        self.grad_acc = torch.cat([self.grad_acc, self.grad_acc.new_zeros(k)])
        self.grad_cnt = torch.cat([self.grad_cnt, self.grad_cnt.new_zeros(k)])
        self.max_radii = torch.cat([self.max_radii, self.max_radii.new_zeros(k)])

    def to(self, device: torch.device | str) -> "Surfels":
        """Move the parameters, their Adam moments and the statistics to device (in place)."""
        dev = torch.device(device)
        if self.p["means"].device == dev:
            return self
        self._replace(lambda name, x: x.to(dev), lambda s: s.to(dev))
        self.grad_acc, self.grad_cnt = self.grad_acc.to(dev), self.grad_cnt.to(dev)
        self.max_radii = self.max_radii.to(dev)
        return self

    # -- adaptive density ------------------------------------------------------------------
    def add_stats(self, means2d_grad: torch.Tensor, radii: torch.Tensor, width: int,
                  height: int) -> None:
        """Accumulate the screen-space gradient norm (in 2DGS's NDC units) of visible surfels."""
        vis = radii > 0
        g = means2d_grad * torch.tensor([width / 2.0, height / 2.0], device=means2d_grad.device)
        self.grad_acc[vis] += g[vis].norm(dim=-1)
        self.grad_cnt[vis] += 1
        self.max_radii[vis] = torch.maximum(self.max_radii[vis], radii[vis].float())

    def _split_children(self, split: torch.Tensor, gen: torch.Generator
                        ) -> list[dict[str, torch.Tensor]]:
        """Two children of each selected surfel, centred at a sample of its Gaussian on the
        surfel plane, sigma / 1.6 (2DGS densify_and_split)."""
        s = self.scales.detach()[split]
        R = quat_to_rotmat(self.p["quats"].detach()[split])
        kids = []
        for _ in range(2):
            off = torch.randn(len(s), 2, generator=gen) * s
            pos = self.p["means"].detach()[split] + (R[:, :, :2] @ off[:, :, None])[..., 0]
            kid = {k: self.p[k].detach()[split] for k in NAMES}
            kid["means"] = pos
            kid["log_scales"] = torch.log(s / 1.6)
            kids.append(kid)
        return kids

    def densify_and_prune(self, size: float, it: int, gen: torch.Generator, crop: int,
                          prune_transparent: bool = True) -> dict[str, int]:
        """Clone / split by gradient, then prune transparent and oversized surfels.

        `prune_transparent` is off right after an opacity reset (a short schedule gives the
        reset surfels too few steps to climb back over the 0.05 cut); at least MIN_KEEP of the
        most opaque surfels always survive.
        """
        cfg, d = self.cfg, self.cfg.densify
        grads = self.grad_acc / self.grad_cnt.clamp(min=1)
        width = self.scales.detach().max(1).values          # largest sigma of each surfel (m)
        big = width > d.percent_dense * size
        room = max(0, d.max_surfels - len(self))
        sel = grads >= d.densify_grad
        if sel.sum() > room // 2:   # keep the strongest within the cap
            thr = torch.topk(grads, max(1, room // 2)).values[-1]
            sel &= grads >= thr
        clone = sel & ~big
        split = sel & big
        if d.split_size_frac > 0:   # also split every surfel wider than this, gradient or
            # not: a finer rendered surface and more completeness (docs/reconstruct.md)
            split |= width > d.split_size_frac * size
            clone &= ~split
            extra = int(split.sum()) + int(clone.sum()) - room
            if extra > 0:             # over the cap: the narrowest of them wait
                idx = torch.nonzero(split).squeeze(1)
                split[idx[torch.argsort(width[idx])[:extra]]] = False
        n_clone, n_split = int(clone.sum()), int(split.sum())
        new = {k: self.p[k].detach()[clone] for k in NAMES}
        if n_split:
            kids = self._split_children(split, gen)
            for k in NAMES:
                new[k] = torch.cat([new[k]] + [kd[k] for kd in kids])
        if len(new["means"]):
            self.append(new)
        if n_split:  # the split parents go
            keep = torch.ones(len(self), dtype=torch.bool)
            keep[torch.nonzero(split).squeeze(1)] = False
            self.keep(keep)
        op = self.opacity.detach()
        keep = op >= d.prune_opacity if prune_transparent else torch.ones_like(op, dtype=bool)
        if it > cfg.at(d.big_prune_from):
            keep &= self.max_radii <= d.max_screen_frac * crop
            keep &= self.scales.detach().max(1).values <= d.max_world_frac * size
        if keep.sum() < MIN_KEEP:
            keep[torch.topk(op, min(MIN_KEEP, len(op))).indices] = True
        n_pruned = int((~keep).sum())
        self.keep(keep)
        self.grad_acc.zero_()
        self.grad_cnt.zero_()
        self.max_radii.zero_()
        return {"cloned": n_clone, "split": n_split, "pruned": n_pruned}

    def reset_opacity(self) -> None:
        """o = min(o, 0.01), and zero that parameter's Adam moments (2DGS)."""
        lo = _logit(0.01)
        for g in self.opt.param_groups:
            if g["name"] == "logit_opacity":
                old = g["params"][0]
                old.data.clamp_(max=lo)
                st = self.opt.state.get(old)
                if st:
                    st["exp_avg"].zero_()
                    st["exp_avg_sq"].zero_()

    def to_splat(self, units: str = "mm") -> SplatModel:
        """Activated surfels for the PLY files (model frame; mm by default)."""
        s = 1000.0 if units == "mm" else 1.0
        q = self.p["quats"].detach()
        q = q / q.norm(dim=-1, keepdim=True)
        np_ = lambda x: x.detach().cpu().numpy()  # noqa: E731
        return SplatModel(means=np_(self.p["means"]) * s, quats=np_(q),
                          scales=np_(self.scales) * s, opacities=np_(self.opacity),
                          sh=np_(self.sh(self.cfg.optim.sh_degree)), units=units)

    def state_dict(self) -> dict:
        return {"p": {k: v.detach().clone() for k, v in self.p.items()},
                "opt": self.opt.state_dict(), "grad_acc": self.grad_acc, "grad_cnt": self.grad_cnt,
                "max_radii": self.max_radii, "extent": self.extent}

    @classmethod
    def from_state(cls, st: dict, cfg: ReconConfig) -> "Surfels":
        m = cls(st["p"], cfg, st["extent"])
        m.opt.load_state_dict(st["opt"])
        m.grad_acc, m.grad_cnt, m.max_radii = st["grad_acc"], st["grad_cnt"], st["max_radii"]
        return m
