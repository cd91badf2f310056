"""The SGPose training loop: L = L_image + L_warp + lambda1 L_geo + lambda2 L_normal, with
densification, opacity resets, synthetic view warping and online floater pruning on a schedule
given as fractions of the run; checkpoints make an interrupted run resume bit for bit."""

from __future__ import annotations

import dataclasses
import hashlib
import io as _io
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sgpose_cli.recon import losses
from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import View
from sgpose_cli.recon.init import carve_box, cuboid_points, outside_masks
from sgpose_cli.recon.model import MIN_KEEP, Surfels
from sgpose_cli.recon.prune import (floater_pixels, interior_clearance, interior_surfels,
                                    surfels_to_prune)
from sgpose_cli.recon.warp import synthetic_views
from sgpose_cli.splat.project import project
from sgpose_cli.splat.rasterize import rasterize_surfels
from sgpose_cli.splat.sh import C0 as SH_C0
from sgpose_cli.steps.atomic import atomic_write_bytes


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


def render(model: Surfels, view: View, degree: int, means2d: torch.Tensor | None = None,
           background: torch.Tensor | None = None, backend: str = "auto"
           ) -> dict[str, torch.Tensor]:
    """Render a crop view of the current model (metres; black background by default)."""
    h, w = view.mask.shape
    return rasterize_surfels(model.p["means"], model.p["quats"], model.scales, model.opacity,
                             model.sh(degree), _t(view.K), _t(view.R), _t(view.t), w, h,
                             sh_degree=degree, means2d=means2d, background=background,
                             backend=backend)


def camera_extent(views: list[View]) -> float:
    """2DGS `getNerfppNorm`: 1.1 x the largest distance of a camera centre from their mean."""
    C = np.stack([-v.R.T @ v.t for v in views])
    return float(1.1 * np.linalg.norm(C - C.mean(0), axis=1).max())


def config_hash(cfg: ReconConfig) -> str:
    return hashlib.sha256(json.dumps(dataclasses.asdict(cfg), sort_keys=True,
                                     default=str).encode()).hexdigest()[:16]


class Trainer:
    """Owns the model, the views and the schedule of one object's reconstruction."""

    def __init__(self, views: list[View], cfg: ReconConfig, ckpt_dir: Path | None = None,
                 on_log: Callable[[dict], None] | None = None):
        self.views = views
        self.cfg = cfg
        self.ckpt_dir = ckpt_dir
        self.on_log = on_log
        self.warp_views: list[View] = []
        self.log: list[dict] = []
        self.events: list[dict] = []
        self.it = 0
        self.elapsed = 0.0
        self.lo, self.hi = carve_box(views, cfg.carve_grid, cfg.carve_margin)
        self.size = float(np.linalg.norm(self.hi - self.lo))      # object scale (m)
        self.extent = camera_extent(views)
        if not self._resume():
            rng = np.random.default_rng(cfg.seed)
            pts = cuboid_points(self.lo, self.hi, cfg.n_init, rng)
            rgb = np.tile(np.mean([v.image[v.mask].mean(0) for v in views], 0), (len(pts), 1))
            gen = torch.Generator().manual_seed(cfg.seed)
            self.model = Surfels.from_points(pts, rgb, cfg, self.extent, gen)

    # -- checkpoints -------------------------------------------------------------------------
    def _ckpt_path(self) -> Path | None:
        return None if self.ckpt_dir is None else self.ckpt_dir / "last.pt"

    def save(self) -> None:
        p = self._ckpt_path()
        if p is None:
            return
        st = {"it": self.it, "elapsed": self.elapsed, "cfg": config_hash(self.cfg),
              "model": self.model.state_dict(), "log": self.log, "events": self.events,
              "warp": [dataclasses.asdict(v) for v in self.warp_views]}
        buf = _io.BytesIO()
        torch.save(st, buf)
        atomic_write_bytes(p, buf.getvalue())

    def _resume(self) -> bool:
        p = self._ckpt_path()
        if p is None or not p.is_file():
            return False
        st = torch.load(p, weights_only=False)
        if st["cfg"] != config_hash(self.cfg):
            return False
        self.model = Surfels.from_state(st["model"], self.cfg)
        self.it, self.elapsed = st["it"], st["elapsed"]
        self.log, self.events = st["log"], st["events"]
        self.warp_views = [View(**d) for d in st["warp"]]
        return True

    # -- schedule ----------------------------------------------------------------------------
    def degree(self, it: int) -> int:
        return min(self.cfg.sh_degree, it // self.cfg.at(self.cfg.sh_every))

    def _in(self, it: int, frac: float) -> bool:
        return it == self.cfg.at(frac)

    def step(self, it: int) -> dict:
        """One iteration: a given view, or (after the warp milestone) a synthetic one."""
        cfg, m = self.cfg, self.model
        rng = np.random.default_rng([cfg.seed, it])
        m.set_means_lr(it)
        use_warp = (bool(self.warp_views) and it <= cfg.at(cfg.warp_until)
                    and rng.random() < cfg.warp_share)
        view = (self.warp_views[rng.integers(len(self.warp_views))] if use_warp
                else self.views[rng.integers(len(self.views))])
        md = torch.zeros(len(m), 2, requires_grad=True)
        # Outside the mask the target shows a random colour each iteration (the render uses the
        # same background): alpha must then follow the mask even where the object is as dark as
        # a black background would be.
        bg = _t(rng.random(3)) if cfg.random_background and not use_warp else _t(np.zeros(3))
        out = render(m, view, self.degree(it), means2d=md, background=bg)
        tgt = _t(view.image) + (1.0 - _t(view.mask))[..., None] * bg
        if use_warp:
            loss = losses.masked_l1(out["rgb"], tgt, _t(view.mask))
        else:
            loss = losses.image_loss(out["rgb"], tgt, 1.0 - _t(view.ignore), cfg.lambda_dssim)
        terms = {"image": float(loss.detach())}
        if cfg.geo and it >= cfg.at(cfg.geo_from):
            geo = out["distortion"].mean()
            loss = loss + cfg.lambda_geo * geo
            terms["geo"] = float(geo.detach())
        if cfg.normal and it >= cfg.at(cfg.normal_from):
            nl = losses.normal_loss(out)
            loss = loss + cfg.lambda_normal * nl
            terms["normal"] = float(nl.detach())
        m.opt.zero_grad(set_to_none=True)
        loss.backward()
        h, w = view.mask.shape
        if not use_warp or cfg.warp_densify:
            m.add_stats(md.grad, out["radii"], w, h)
        m.opt.step()
        rec = {"it": it, "loss": float(loss.detach()), "warp": use_warp, "surfels": len(m), **terms}
        if not use_warp:
            rec["psnr"] = losses.psnr(out["rgb"].detach(), tgt, torch.as_tensor(view.mask))
        self._after(it)
        return rec

    def _after(self, it: int) -> None:
        """Milestones that run after the optimiser step of iteration `it`."""
        cfg, m = self.cfg, self.model
        resets = cfg.opacity_reset_every > 0
        reset = cfg.at(cfg.opacity_reset_every) if resets else 0
        if (cfg.at(cfg.densify_from) < it < cfg.at(cfg.densify_until)
                and it % cfg.densify_every == 0):
            gen = torch.Generator().manual_seed(cfg.seed * 1000003 + it)
            since_reset = it % reset if resets else it
            ev = m.densify_and_prune(self.size, it, gen, max(self.views[0].mask.shape),
                                     prune_transparent=not resets or it < reset
                                     or since_reset == 0 or since_reset > cfg.densify_every)
            self.events.append({"it": it, "event": "densify", **ev, "surfels": len(m)})
        if (resets and it < cfg.at(cfg.densify_until) - 2 * cfg.densify_every
                and it % reset == 0 and reset >= 3 * cfg.densify_every):
            m.reset_opacity()
            self.events.append({"it": it, "event": "opacity_reset"})
        if cfg.warp and self._in(it, cfg.warp_at):
            self.make_warp_views(it)
        if cfg.prune and any(self._in(it, f) for f in cfg.prune_at):
            n = self.prune_floaters()
            self.events.append({"it": it, "event": "floater_prune", "pruned": n,
                                "surfels": len(m)})
        if cfg.interior_prune and any(self._in(it, f) for f in cfg.interior_at):
            n = self.prune_interior()
            self.events.append({"it": it, "event": "interior_prune", "pruned": n,
                                "surfels": len(m)})

    @torch.no_grad()
    def make_warp_views(self, it: int) -> None:
        """Two synthetic views per given view from its rendered alpha-blended depth."""
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, it, 7])
        self.warp_views = []
        for v in self.views:
            out = render(self.model, v, self.degree(it))
            a = out["alpha"].numpy()
            depth = np.where(a > 0.5, out["depth_alpha"].numpy() / np.maximum(a, 1e-6), 0.0)
            if cfg.warp_depth_tol > 0:   # where the two depths disagree the surface is unsure
                far = np.abs(depth - out["depth_peak"].numpy()) > cfg.warp_depth_tol * self.size
                depth[far] = 0.0
            self.warp_views += synthetic_views(v, depth, a, cfg.warp_per_view, rng,
                                               cfg.warp_rot_std_deg, cfg.warp_rot_max_deg,
                                               cfg.warp_t_std_m)
        self.events.append({"it": it, "event": "warp", "views": len(self.warp_views)})

    @torch.no_grad()
    def prune_floaters(self, max_share: float = 0.2) -> int:
        """Remove the surfels that make the d^alpha / d^peak disagreement of the given views."""
        m, cfg = self.model, self.cfg
        deg = self.degree(self.it)
        doomed: set[int] = set()
        for v in self.views:
            h, w = v.mask.shape
            out = render(m, v, deg)
            pix = floater_pixels(out["depth_alpha"].numpy(), out["alpha"].numpy(),
                                 out["depth_peak"].numpy(), cfg.prune_percentile)
            if not pix.any():
                continue
            P = project(m.p["means"], m.p["quats"], m.scales, m.opacity, m.sh(deg), _t(v.K),
                        _t(v.R), _t(v.t), w, h, sh_degree=deg)
            doomed.update(surfels_to_prune(P, out["peak_id"].numpy(), pix, w, h,
                                           cfg.prune_power, cfg.prune_mode).tolist())
        if not doomed or len(doomed) > max_share * len(m):
            return 0 if not doomed else -len(doomed)   # refuse a prune that would gut the model
        keep = torch.ones(len(m), dtype=torch.bool)
        keep[torch.as_tensor(sorted(doomed))] = False
        m.keep(keep)
        return len(doomed)

    @torch.no_grad()
    def prune_interior(self, max_share: float = 0.2, min_keep: int = MIN_KEEP) -> int:
        """Remove the surfels behind the model's own rendered surface in every given view, at
        most max_share of them per round, the deepest first."""
        m, cfg = self.model, self.cfg
        cams = []
        for v in self.views:
            out = render(m, v, self.degree(self.it))
            cams.append((v.K, v.R, v.t, out["alpha"].numpy(), out["depth_median"].numpy()))
        clear = interior_clearance(m.p["means"].detach().numpy().astype(np.float64), cams)
        doomed = interior_surfels(clear, cfg.interior_tol * self.size, max_share)
        n = int(doomed.sum())
        if n and len(m) - n < min_keep:
            return -n   # refused, logged with a negative count as in prune_floaters
        if n:
            m.keep(torch.as_tensor(~doomed))
        return n

    @torch.no_grad()
    def prune_outside_hull(self, min_keep: int = MIN_KEEP) -> int:
        """Remove the surfels whose centre projects more than cfg.hull_margin_px outside the
        full mask of a given view (space that view sees empty)."""
        if not self.cfg.hull_prune:
            return 0
        out = outside_masks(self.views, self.model.p["means"].detach().numpy(),
                            self.cfg.hull_margin_px)
        if int((~out).sum()) < min_keep:
            return 0
        self.model.keep(torch.as_tensor(~out))
        return int(out.sum())

    @torch.no_grad()
    def view_weights(self) -> torch.Tensor:
        """(N, V) blend weight of each surfel summed over each given view's pixels (px)."""
        m = self.model
        cols = []
        for v in self.views:
            h, w = v.mask.shape
            # rgb = sum_i w_i c_i, so d(sum of the red channel)/d(c_i) = sum over pixels of w_i;
            # sh0 = 0.5 / C0 makes every colour 1 (inside the clamp, so the derivative is exact)
            sh0 = torch.full((len(m), 1, 3), 0.5 / SH_C0, requires_grad=True)
            with torch.enable_grad():
                out = rasterize_surfels(m.p["means"], m.p["quats"], m.scales, m.opacity, sh0,
                                        _t(v.K), _t(v.R), _t(v.t), w, h, sh_degree=0)
                out["rgb"][..., 0].sum().backward()
            cols.append(sh0.grad[:, 0, 0] / SH_C0)
        return torch.stack(cols, 1)

    @torch.no_grad()
    def prune_hidden(self, min_keep: int = MIN_KEEP) -> int:
        """Remove the surfels no given view sees (weight < cfg.hidden_weight_px in each)."""
        if self.cfg.hidden_weight_px <= 0:
            return 0
        seen = self.view_weights().max(1).values >= self.cfg.hidden_weight_px
        if int(seen.sum()) < min_keep:
            return 0
        self.model.keep(seen)
        return int((~seen).sum())

    # -- run ---------------------------------------------------------------------------------
    def train(self, progress: Callable[[dict], None] | None = None) -> None:
        """Run (or resume) to cfg.iterations; checkpoints every cfg.checkpoint_every."""
        cfg = self.cfg
        while self.it < cfg.iterations:
            it = self.it + 1
            t0 = time.perf_counter()
            rec = self.step(it)
            self.elapsed += time.perf_counter() - t0
            self.it = it
            rec["time_s"] = self.elapsed
            if it % cfg.log_every == 0 or it == cfg.iterations:
                self.log.append(rec)
            if progress:
                progress(rec)
            if it == cfg.iterations:
                if cfg.hull_prune:
                    n = self.prune_outside_hull()
                    self.events.append({"it": it, "event": "hull_prune", "pruned": n,
                                        "surfels": len(self.model)})
                n = self.prune_hidden()
                self.events.append({"it": it, "event": "hidden_prune", "pruned": n,
                                    "surfels": len(self.model)})
            if it % cfg.checkpoint_every == 0 or it == cfg.iterations:
                self.save()
